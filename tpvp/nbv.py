"""Next-best view: the second scan of a cycle (paper Sec. III, step 2).

The paper uses PC-NBV, a learned network whose weights are not available. Two replacements:

* :func:`prior_guided`: with last cycle's model at hand, pick the unvisited view that sees the
  most of the prior's surface that the observation does not cover yet.
* :func:`information_gain`: with no prior (a plant's first cycle), pick the unvisited view whose
  rays would reach the most unknown space of an occupancy map built from the observation.

Both return an :class:`NBVChoice` and never propose a visited view.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.errors import PlanningError
from tpvp.neighbours import Neighbours
from tpvp.raycast import VoxelScene, voxelize
from tpvp.scale import resolve_plant_scale
from tpvp.sim.camera import Camera, camera_from, check_reach
from tpvp.viewspace import View, ViewSpace, view_indices

__all__ = ["NBVChoice", "prior_guided", "information_gain", "next_best_view", "occupancy_map", "OccupancyMap"]


@dataclass(frozen=True)
class NBVChoice:
    """The chosen ``view_id``, its ``gain`` and the gain of every unvisited view (``gains``)."""

    view_id: str
    gain: float
    gains: dict[str, float]


def _unvisited(view_space: ViewSpace, visited: Iterable[str], forbidden: Iterable[str] = ()) -> list[View]:
    """The views of ``view_space`` neither visited nor forbidden (unreachable), in its order.

    Raises:
        ValueError: On a visited or forbidden id that is not in the view space.
        PlanningError: When no view is left.
    """
    blocked = {view_space[i].id for i in view_indices(view_space, [str(v) for v in visited], "visited")}
    blocked |= {view_space[i].id for i in view_indices(view_space, [str(v) for v in forbidden], "forbidden")}
    views = [v for v in view_space if v.id not in blocked]
    if not views:
        raise PlanningError("every view of the view space is visited or forbidden; no next-best view")
    return views


def _choose(views: list[View], gains: np.ndarray) -> NBVChoice:
    """Largest gain; ties go to the first view in view-space order."""
    best = int(np.argmax(gains))
    return NBVChoice(views[best].id, float(gains[best]), {v.id: float(g) for v, g in zip(views, gains)})


def _check_voxel(voxel_size: float) -> float:
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    return float(voxel_size)


#: The NBV voxel edge and the occupancy-map margin, metres at plant scale 1 (0.12 m radius).
VOXEL_SIZE = 0.004
MARGIN = 0.02


def prior_guided(
    prior: np.ndarray,
    observation: np.ndarray,
    view_space: ViewSpace,
    visited: Iterable[str],
    *,
    forbidden: Iterable[str] = (),
    camera: Camera | str | None = None,
    voxel_size: float = VOXEL_SIZE,
    plant_scale: float | str = "auto",
) -> NBVChoice:
    """The unvisited view that sees the most not-yet-observed surface of the prior.

    ``prior (N, 3)`` is last cycle's model in the same frame, not aligned (no registration
    needed: the choice only has to be roughly right); ``observation (M, 3)`` the fused scans so
    far, metres. Both are voxelised at ``voxel_size`` into one ray-casting scene (the observed
    voxels occlude as well). A prior voxel counts as *unobserved* when no observation point lies
    within ``voxel_size`` of its centre. The gain of a view is the number of unobserved prior
    voxels it sees (:meth:`tpvp.raycast.VoxelScene.visible`: in the frustum and first along its
    ray). ``voxel_size`` is metres at plant scale 1, multiplied by ``plant_scale`` (``"auto"``:
    the prior's radius / 0.12 m, :mod:`tpvp.scale`). ``camera``: a camera or preset name
    (default ``paper``). ``forbidden`` views (unreachable poses) are never chosen. Raises
    :class:`PlanningError` when every view is visited or forbidden and ValueError when the camera
    cannot see the prior from any view.
    """
    prior = validate_points(prior, "prior")
    observation = validate_points(observation, "observation")
    voxel_size = _check_voxel(voxel_size) * resolve_plant_scale(plant_scale, prior)
    camera = camera_from(camera)
    views = _unvisited(view_space, visited, forbidden)
    check_reach(camera, np.array([v.position for v in views]), prior)
    prior_vox = voxelize(prior, voxel_size)
    obs_vox = voxelize(observation, voxel_size)
    # one scene of prior and observed voxels (same grid, so equal centres are one voxel)
    centers, inverse = np.unique(np.vstack([prior_vox, obs_vox]), axis=0, return_inverse=True)
    unobserved = Neighbours(observation).query(prior_vox, distance_upper_bound=voxel_size)[0] > voxel_size
    target = np.zeros(len(centers), dtype=bool)
    target[inverse.reshape(-1)[: len(prior_vox)][unobserved]] = True
    scene = VoxelScene(centers, voxel_size)
    seen = scene.visibility_matrix(views, camera)
    gains = np.asarray(seen[:, np.flatnonzero(target)].sum(axis=1), dtype=np.float64).ravel()
    return _choose(views, gains)


@dataclass(frozen=True)
class OccupancyMap:
    """A three-state voxel map of the object region (voxel centres, metres).

    ``occupied (O, 3)``: voxels of the observation; ``unknown (U, 3)``: voxels of the region no
    visited view's ray has traversed; ``free`` is everything else (not stored).
    """

    occupied: np.ndarray
    unknown: np.ndarray
    voxel_size: float


def _reached(scene: VoxelScene, view: View, targets: np.ndarray, camera: Camera, voxel_size: float) -> np.ndarray:
    """Mask over ``targets (K, 3)``: in the frustum and reached by the ray before any occupied voxel."""
    mask = camera.in_frustum(targets, view)
    idx = np.flatnonzero(mask)
    if idx.size:
        _, t_hit = scene.first_hits(view.position, targets[idx])
        length = np.linalg.norm(targets[idx] - view.position, axis=1)
        mask[idx] = t_hit >= length - 0.5 * voxel_size
    return mask


def occupancy_map(
    observation: np.ndarray,
    view_space: ViewSpace,
    visited: Iterable[str],
    *,
    camera: Camera | str | None = None,
    voxel_size: float = VOXEL_SIZE,
    margin: float = MARGIN,
    plant_scale: float | str = 1.0,
) -> OccupancyMap:
    """Occupancy of the object region from ``observation (M, 3)`` seen from the ``visited`` views.

    Region: the observation's bounding box grown by ``margin`` on every side, on a
    ``voxel_size`` grid; both are metres at plant scale 1, times ``plant_scale`` (``"auto"``:
    the observation's radius x 1.25 / 0.12 m, :mod:`tpvp.scale`). Occupied: voxels holding observation points. Free: empty voxels that a
    visited view's ray reaches before an occupied voxel (what a depth camera carves). Unknown:
    the remaining empty voxels.
    """
    observation = validate_points(observation, "observation")
    scale = resolve_plant_scale(plant_scale, None, observation)
    voxel_size = _check_voxel(voxel_size) * scale
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    margin = margin * scale
    camera = camera_from(camera)
    occupied = voxelize(observation, voxel_size)
    low = np.floor((observation.min(axis=0) - margin) / voxel_size)
    high = np.floor((observation.max(axis=0) + margin) / voxel_size)
    axes = [(np.arange(lo, hi + 1) + 0.5) * voxel_size for lo, hi in zip(low, high)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    dims = (high - low + 1).astype(np.int64)
    code = lambda c: (np.floor(c / voxel_size).astype(np.int64) - low.astype(np.int64)) @ np.array(  # noqa: E731
        [dims[1] * dims[2], dims[2], 1]
    )
    empty = grid[~np.isin(code(grid), code(occupied))]
    scene = VoxelScene(occupied, voxel_size)
    unknown = np.ones(len(empty), dtype=bool)
    for view_id in visited:
        view = view_space.get(str(view_id))
        unknown &= ~_reached(scene, view, empty, camera, voxel_size)
    return OccupancyMap(occupied, empty[unknown], voxel_size)


def information_gain(
    observation: np.ndarray,
    view_space: ViewSpace,
    visited: Iterable[str],
    *,
    forbidden: Iterable[str] = (),
    camera: Camera | str | None = None,
    voxel_size: float = VOXEL_SIZE,
    margin: float = MARGIN,
    plant_scale: float | str = "auto",
) -> NBVChoice:
    """The unvisited view whose rays would reach the most unknown voxels (no prior needed).

    Builds :func:`occupancy_map` (occupied = observation voxels, free = carved by the rays of
    the visited views, unknown = the rest of the observation's bounding box grown by
    ``margin``), then counts, for every unvisited view, the unknown voxels in its frustum whose
    ray from the camera reaches them before an occupied voxel. Unknown voxels do not block
    (optimistic about unexplored space). Lengths as in :func:`occupancy_map`. ``forbidden``
    views are never chosen. Raises :class:`PlanningError` when every view is visited or
    forbidden and ValueError when the camera cannot see the observation from any view.
    """
    observation = validate_points(observation, "observation")
    visited = [str(v) for v in visited]
    views = _unvisited(view_space, visited, forbidden)
    camera = camera_from(camera)
    check_reach(camera, np.array([v.position for v in views]), observation)
    scale = resolve_plant_scale(plant_scale, None, observation)
    occupancy = occupancy_map(observation, view_space, visited, camera=camera, voxel_size=voxel_size,
                              margin=margin, plant_scale=scale)
    scene = VoxelScene(occupancy.occupied, occupancy.voxel_size)
    gains = np.array(
        [_reached(scene, v, occupancy.unknown, camera, occupancy.voxel_size).sum() for v in views],
        dtype=np.float64,
    )
    return _choose(views, gains)


#: The NBV strategies :func:`next_best_view` dispatches to.
METHODS = ("prior_guided", "information_gain")


def next_best_view(method: str, prior: np.ndarray | None, observation: np.ndarray, view_space: ViewSpace,
                   visited: Iterable[str], *, forbidden: Iterable[str] = (), camera: Camera | str | None = None,
                   plant_scale: float | str = "auto") -> NBVChoice:
    """:func:`prior_guided` (needs ``prior``; a prior in other units than the observation is
    :func:`tpvp.scale.check_units`' ``unit_mismatch``) or :func:`information_gain` (ignores it) by
    name."""
    if method == "prior_guided":
        if prior is None:
            raise ValueError("method 'prior_guided' needs a prior")
        from tpvp.scale import check_units

        check_units(prior, observation)
        return prior_guided(prior, observation, view_space, visited, forbidden=forbidden, camera=camera,
                            plant_scale=plant_scale)
    if method == "information_gain":
        return information_gain(observation, view_space, visited, forbidden=forbidden, camera=camera,
                                plant_scale=plant_scale)
    raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
