# Surface voxels on 4 grids, the others shifted by half a voxel from the first; 99 % of the
# visible surface voxels of all of them covered. Only the settings that differ from
# PlannerConfig() (preset "fine").
visibility:
  grid_shifts: 4
setcover:
  target_coverage: 0.99
