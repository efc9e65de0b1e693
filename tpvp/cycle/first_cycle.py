"""The first cycle of a plant, which has no prior yet: next-best views by information gain.

The fused scans of :func:`first_cycle` become the prior of the plant's next cycle.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tpvp import nbv
from tpvp.data.readers import validate_points
from tpvp.scale import resolve_plant_scale
from tpvp.sim.camera import Camera, camera_from
from tpvp.viewspace import View, ViewSpace

from .config import FirstCycleConfig

__all__ = ["FirstCycleResult", "first_cycle"]


@dataclass(frozen=True, eq=False)
class FirstCycleResult:
    """The first cycle of a plant: the views captured by next-best view and the fused scan.

    Attributes:
        views: Captured views in capture order (initial view first).
        gains: Information gain of each view when it was chosen (the initial view: nan).
        observation: (K, 3) fused scans, metres: the prior of the next cycle.
        stop_reason: "gain_threshold", "max_views" or "all_visited".
        seconds: Planner time (NBV choices only, captures excluded).
    """

    views: tuple[View, ...]
    gains: tuple[float, ...]
    observation: np.ndarray
    stop_reason: str
    seconds: float


def first_cycle(
    capture: Callable[[View], np.ndarray],
    view_space: ViewSpace,
    *,
    initial_view: str,
    config: FirstCycleConfig | None = None,
    camera: Camera | None = None,
) -> FirstCycleResult:
    """Reconstruct a plant with no prior by next-best views (information gain).

    Strategy: capture ``initial_view``; then repeatedly choose the unvisited view whose rays
    would reach the most unknown voxels (:func:`tpvp.nbv.information_gain` on the fused scans)
    and capture it, until the best gain drops below ``gain_threshold`` times the first NBV's
    gain, ``max_views`` views are captured, or every view is visited.

    Args:
        capture: Function returning the (K, 3) points (metres) a scan at a view yields.
        view_space: Candidate views.
        initial_view: Id of the first view.
        config: Stopping rule; default :class:`~tpvp.cycle.config.FirstCycleConfig`.
        camera: Camera for the gain (a camera, preset name or mapping); default ``paper``.
    """
    config = config or FirstCycleConfig()
    camera = camera_from(camera)
    view = view_space.get(initial_view)
    views, gains, clouds = [view], [math.nan], [validate_points(capture(view), "capture()")]
    reason, first_gain, planner_s = "max_views", None, 0.0
    # one scale for the whole cycle (from the initial scan), so the occupancy grid stays put
    scale = resolve_plant_scale(config.plant_scale, None, clouds[0])
    while len(views) < config.max_views:
        if len(views) == len(view_space):
            reason = "all_visited"
            break
        t = time.perf_counter()
        choice = nbv.information_gain(np.vstack(clouds), view_space, [v.id for v in views], camera=camera,
                                      voxel_size=config.voxel_size, margin=config.margin, plant_scale=scale)
        planner_s += time.perf_counter() - t
        first_gain = choice.gain if first_gain is None else first_gain
        if choice.gain <= config.gain_threshold * max(first_gain, 1e-12) or choice.gain <= 0:
            reason = "gain_threshold"
            break
        view = view_space.get(choice.view_id)
        views.append(view)
        gains.append(float(choice.gain))
        clouds.append(validate_points(capture(view), "capture()"))
    return FirstCycleResult(tuple(views), tuple(gains), np.vstack(clouds), reason, planner_s)
