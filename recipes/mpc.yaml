# Planner settings of recipes/mpc.py, one section per planner (fields of vqace.policies.mpc's config classes:
# PredictiveSamplingConfig for spline, LatentSamplingConfig for the others), and TASK/PLANNER sections that a task
# sets on top of its planner's section. The command line's --samples,
# --horizon, --planning-timestep, --compute-penalty and --tokenizer override these; --set FIELD=VALUE any field.
# TASK/PLANNER sections hold the choices of the tuning grid on seeds 100-104 (recipes/mpc_experiments.py
# --experiment tune: N = 16, 2-s episodes, 10 ms planning model; rows in docs/results_data/mpc/tune/results.jsonl,
# table in docs/results.md, "Sampling MPC experiments"); the planner sections are MJPC's / the paper's defaults.
spline:
  horizon: 1.0
  num_knots: 10        # MJPC's sampling_spline_points
  interpolation: cubic
  sigma: 0.1           # MJPC's sampling_exploration
latent:
  horizon: 1.0
  flip_prob: 0.1
  sigma: 0.05
  num_knots: 4
  other_sigma: 0.1
  other_knots: 10
  time_shift: slide
latent-unconditional:
  horizon: 1.0
  flip_prob: 0.1
  sigma: 0.05
  num_knots: 4
  other_sigma: 0.1
  other_knots: 10
  time_shift: slide
vae:
  horizon: 1.0
  latent_sigma: 0.3
  sigma: 0.05
  num_knots: 4
  other_sigma: 0.1
  other_knots: 10
  time_shift: slide
# ball rolling, spline grid sigma {0.05, 0.1, 0.2} x knots {4, 10}, 5 seeds: sigma 0.2 on 4 knots is lowest
# (0.30 of the hold cost; MJPC's 0.1 on 10 knots 0.44). 0.2 is the grid's edge: a larger sigma was not tried.
ball_rolling/spline:
  sigma: 0.2
  num_knots: 4
# the latent planners plan the wrist with the baseline's chosen splines. Latent grid p {0.05, 0.1, 0.2} x sigma
# {0.02, 0.05, 0.1, 0.2}, seeds 100-104: p 0.05 with sigma 0.1 is lowest (0.36 of hold; the 12 settings span
# 0.36-0.45, within about two seed std of each other; chosen on seeds 100-102, unchanged by 103-104); the ablations
# run with the same settings (they change the tokenizer only).
ball_rolling/latent:
  flip_prob: 0.05
  sigma: 0.1
  other_sigma: 0.2
  other_knots: 4
ball_rolling/latent-unconditional:
  flip_prob: 0.05
  sigma: 0.1
  other_sigma: 0.2
  other_knots: 4
ball_rolling/vae:
  sigma: 0.1
  other_sigma: 0.2
  other_knots: 4
# MJPC's default exploration (sigma 0.1 of half the ctrl range on 10 knots) moves the FR3 arm's joints (ranges
# 1.8-3.0 rad each way) by 0.15-0.30 rad std per knot and wanders off (1.01 of the hold cost on the tuning seeds).
# Grid sigma {0.03, 0.1} x knots {4, 10}, 5 seeds: sigma 0.03 on 4 knots is lowest (0.67 of hold; 0.1/4: 0.70).
object_picking/spline:
  sigma: 0.03
  num_knots: 4
# the latent planners explore the arm with the same splines as the baseline. Latent grid p {0.05, 0.1, 0.2} x
# sigma {0.02, 0.05, 0.1, 0.2}, seeds 100-104: p 0.1 with sigma 0.1 is lowest (0.62 of hold; the 12 settings span
# 0.62-0.73, within one seed std of each other; the latent section's p 0.1 / sigma 0.05: 0.70); the ablations run
# with the same settings.
object_picking/latent:
  flip_prob: 0.1
  sigma: 0.1
  other_sigma: 0.03
  other_knots: 4
object_picking/latent-unconditional:
  flip_prob: 0.1
  sigma: 0.1
  other_sigma: 0.03
  other_knots: 4
object_picking/vae:
  sigma: 0.1
  other_sigma: 0.03
  other_knots: 4
