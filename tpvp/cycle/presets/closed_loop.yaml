# The closed loop within a cycle: each plan covers 99 % of its approximation's visible surface
# voxels; half of each plan's views (rounded up) are captured before planning again from every
# scan. Only the settings that differ from PlannerConfig() (preset "fine").
setcover:
  target_coverage: 0.99
replan_fraction: 0.5
