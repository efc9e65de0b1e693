# The authors' released code: Adam with sampled Chamfer correspondences, 300 steps, no relative
# stopping test, the Laplacian term evaluated without gradient, no coarse stage. Only the
# settings that differ from RegistrationConfig() (profile "default").
loss:
  correspondences: sampled
  chamfer_samples: 1000
  laplacian_acts: false
  max_prior_points: null
optimiser:
  method: adam
  iterations: 300
  relative_tolerance: 0.0
  coarse_iterations: 0
