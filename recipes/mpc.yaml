# Planner settings of recipes/mpc.py, one section per planner (fields of vqace.policies.mpc's config classes:
# PredictiveSamplingConfig for spline, LatentSamplingConfig for the others), and TASK/PLANNER sections that a task
# sets on top of its planner's section. The command line's --samples,
# --horizon, --planning-timestep, --compute-penalty and --tokenizer override these; --set FIELD=VALUE any field.
# Not tuned yet: the issue's grid on seeds 100-104 (docs/results.md) will replace these values.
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
# MJPC's default exploration (sigma 0.1 of half the ctrl range on 10 knots) moves the FR3 arm's joints (ranges
# 1.8-3.0 rad each way) by 0.15-0.30 rad std per knot: at N = 16 the plan wanders off (1.10 of the hold cost on
# seeds 0-2). One trial on the tuning seeds 100-102 (docs/results.md, "Sampling MPC"):
object_picking/spline:
  sigma: 0.03
  num_knots: 4
# the latent planners explore the arm with the same splines as the baseline (not run on object picking yet)
object_picking/latent:
  other_sigma: 0.03
  other_knots: 4
object_picking/latent-unconditional:
  other_sigma: 0.03
  other_knots: 4
object_picking/vae:
  other_sigma: 0.03
  other_knots: 4
