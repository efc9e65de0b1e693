# The paper's settings: surface voxels at 0.004 m, every visible surface voxel covered.
# Only the settings that differ from PlannerConfig() (preset "fine").
visibility:
  voxel_size: 0.004
setcover:
  target_coverage: 1.0
