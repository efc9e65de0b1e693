"""The planning cycle: prior + observation -> the ordered views a robot captures (paper Fig. 3).

One cycle of temporal-prior-guided view planning (paper Sec. III):

1. register the previous cycle's model P onto this cycle's observation Q (initial view + one
   next-best view) -> the aligned prior P~ (:mod:`tpvp.registration`);
2. inflate: add the growth candidates I near Q and far from P~ -> P~+ = P~ u Q u I
   (:mod:`tpvp.inflation`);
3. visibility: the surface voxels of P~+ and which candidate view sees which
   (:mod:`tpvp.visibility`);
4. set cover: the fewest views that see every surface voxel the visited views have not
   (:mod:`tpvp.setcover`);
5. global path: the shortest open path from the current view through the chosen views
   (:mod:`tpvp.path`).

One module per job: :mod:`.config` (:class:`PlannerConfig` and the presets),
:mod:`.approximation` (steps 1-2, :func:`approximate`), :mod:`.plan` (steps 3-5,
:func:`plan_on_approximation`, and the whole cycle, :func:`plan_cycle`), :mod:`.closed_loop`
(planning again within a cycle), :mod:`.first_cycle` (a plant with no prior: next-best views by
information gain until the gain falls below a threshold or a view budget is spent; the fused
scans become the first prior).
"""

from .approximation import Approximation, approximate, register_and_inflate, register_prior, restored_registration
from .closed_loop import MAX_CLOSED_LOOP_PLANS, ClosedLoopCycle, closed_loop, closed_loop_cycle
from .config import (PROFILES, FirstCycleConfig, PlannerConfig, config_with_overrides, get_profile, merge_settings,
                     plant_scale_of, scaled)
from .first_cycle import FirstCycleResult, first_cycle
from .plan import Plan, check_sees_plant, plan_cycle, plan_on_approximation, replan_after

__all__ = [
    "Approximation",
    "ClosedLoopCycle",
    "FirstCycleConfig",
    "FirstCycleResult",
    "MAX_CLOSED_LOOP_PLANS",
    "PROFILES",
    "Plan",
    "PlannerConfig",
    "approximate",
    "check_sees_plant",
    "closed_loop",
    "closed_loop_cycle",
    "config_with_overrides",
    "first_cycle",
    "get_profile",
    "merge_settings",
    "plan_cycle",
    "plan_on_approximation",
    "plant_scale_of",
    "register_and_inflate",
    "register_prior",
    "replan_after",
    "restored_registration",
    "scaled",
]
