# Planner settings of recipes/mpc.py, one section per planner (fields of vqace.policies.mpc's config classes:
# PredictiveSamplingConfig for spline, LatentSamplingConfig for the others). The command line's --samples,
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
