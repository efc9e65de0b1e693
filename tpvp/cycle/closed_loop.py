"""The closed loop within a cycle: capture the first part of a plan, plan again from every scan.

A plan made with ``replan_fraction`` says how many of its views to capture before planning
again (its ``replan_after``, :func:`tpvp.cycle.plan.replan_after`); :func:`closed_loop` runs the
loop for any planner, :func:`closed_loop_cycle` for :func:`~tpvp.cycle.plan.plan_cycle`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.sim.camera import Camera
from tpvp.viewspace import View, ViewSpace

from .config import PlannerConfig
from .plan import Plan, plan_cycle

__all__ = ["ClosedLoopCycle", "MAX_CLOSED_LOOP_PLANS", "closed_loop", "closed_loop_cycle"]

#: Default bound on the plans of one closed-loop cycle; the last one allowed is captured whole.
MAX_CLOSED_LOOP_PLANS = 32


@dataclass(frozen=True, eq=False)
class ClosedLoopCycle:
    """One cycle planned in a closed loop (:func:`closed_loop_cycle`).

    Attributes:
        plans: Every plan made, in order (:class:`~tpvp.cycle.plan.Plan`; :func:`closed_loop`
            with a row planner: row plans); the last one was captured whole.
        captured: Ids of the views captured after the visited ones, in capture order.
        observation: (M, 3) the visited views' observation with every captured scan appended.
    """

    plans: tuple[Plan, ...]
    captured: tuple[str, ...]
    observation: np.ndarray


def closed_loop_cycle(prior: np.ndarray | None, observation: np.ndarray, view_space: ViewSpace,
                      capture: Callable[[View], np.ndarray], *, visited: Sequence[str],
                      config: PlannerConfig | None = None, camera: Camera | None = None,
                      max_plans: int = MAX_CLOSED_LOOP_PLANS) -> ClosedLoopCycle:
    """Plan a cycle with :func:`~tpvp.cycle.plan.plan_cycle`, capture the first ``replan_after``
    views of the plan (``capture(view)`` returns the scan's points, metres), plan again from
    every scan with every captured view visited, until a plan is captured whole (no
    ``replan_after``; every plan of a config without ``replan_fraction``). Each plan registers
    the prior onto the whole observation so far and starts its path at the last captured view.
    ``max_plans`` bounds the loop (the last plan allowed is captured whole)."""
    config = config or PlannerConfig()

    def plan(observation: np.ndarray, visited: list[str]) -> Plan:
        return plan_cycle(prior, observation, view_space, visited=visited,
                          current_view=visited[-1] if visited else None, config=config, camera=camera)

    return closed_loop(plan, observation, capture, visited=visited, max_plans=max_plans)


def closed_loop(plan: Callable[[np.ndarray, list[str]], Any], observation: np.ndarray,
                capture: Callable[[View], np.ndarray], *, visited: Sequence[str],
                max_plans: int = MAX_CLOSED_LOOP_PLANS) -> ClosedLoopCycle:
    """The loop of :func:`closed_loop_cycle` for any planner: ``plan(observation, visited)``
    returns a plan with ``views`` (in path order) and ``replan_after`` (a
    :class:`~tpvp.cycle.plan.Plan`, or a crop row's :class:`~tpvp.rows.RowPlan`); its first
    ``replan_after`` views are captured, their scans appended to the observation and their ids
    to ``visited``, and ``plan`` is called again until a plan is captured whole (the
    ``max_plans``-th always is)."""
    observation = validate_points(observation, "observation")
    visited = list(visited)
    plans, captured = [], []
    while True:
        made = plan(observation, list(visited))
        plans.append(made)
        last = made.replan_after is None or len(plans) >= max_plans
        take = made.views if last else made.views[:made.replan_after]
        scans = [np.asarray(capture(v), dtype=np.float64).reshape(-1, 3) for v in take]
        observation = np.vstack([observation, *scans])
        visited += [v.id for v in take]
        captured += [v.id for v in take]
        if last or not take:
            return ClosedLoopCycle(tuple(plans), tuple(captured), observation)
