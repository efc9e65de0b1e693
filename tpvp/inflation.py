"""Growth inflation of the warped prior (paper Sec. III-B).

Candidates lie on a regular grid (``grid``, 0.004 m) over the observation's bounding box grown by
``margin``. A candidate joins the inflation set ``I`` when its nearest observation point is
closer than ``near`` (gamma_near, 0.003 m) and its nearest warped-prior point is farther than
``far`` (gamma_far, 0.005 m): places the scan shows but the bent prior does not explain, i.e.
growth. The approximation used for view planning is ``P~+ = P~ u Q u I``; the observation ``Q``
is always part of it (the released code adds it only when ``I`` is non-empty).

Sizes: all four lengths are for a plant of 0.12 m radius (plant scale 1) and are multiplied by
``scale``, which the planner sets from its ``plant_scale`` (:mod:`tpvp.scale`). The grid box
never uses ground truth: only the observation decides where growth can be.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tpvp.bounds import MAX_MAGNITUDE, MIN_GRID_M
from tpvp.data.readers import validate_points
from tpvp.neighbours import Neighbours

__all__ = ["InflationConfig", "Inflation", "inflate", "candidate_grid"]


class InflationConfig(BaseModel):
    """Inflation lengths (paper Sec. III-B), metres at the 0.12 m plant scale, times ``scale``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    grid: float = Field(0.004, ge=MIN_GRID_M, le=MAX_MAGNITUDE,
                        description="Candidate grid resolution, metres (Sec. III-B).")
    near: float = Field(0.003, gt=0, le=MAX_MAGNITUDE, description="gamma_near: keep if NN distance to Q < near.")
    far: float = Field(0.005, ge=0, le=MAX_MAGNITUDE, description="gamma_far: keep if NN distance to P~ > far.")
    margin: float = Field(
        0.004, ge=0, le=MAX_MAGNITUDE, description="The candidate box is the observation's bounding box grown by "
        "this much on every side, metres."
    )
    scale: float = Field(
        1.0, gt=0, le=MAX_MAGNITUDE, description="Plant scale s: multiplies grid, near, far and margin. The "
        "planner sets it from its plant_scale; set it here only when calling inflate() on its own."
    )

    def length(self, value: float) -> float:
        """A configured length in metres after ``scale``."""
        return value * self.scale


@dataclass(frozen=True)
class Inflation:
    """``points (K, 3)``: the inflation set I; ``approximation``: P~ u Q u I, float64 metres."""

    points: np.ndarray
    approximation: np.ndarray


def candidate_grid(observation: np.ndarray, grid: float, margin: float) -> np.ndarray:
    """Grid points ``(G, 3)`` at spacing ``grid`` covering the box of ``observation`` + ``margin``.

    The grid is anchored at the world origin (points at integer multiples of ``grid``), so the
    candidates do not move when the observation's extent changes slightly.
    """
    low = np.floor((observation.min(axis=0) - margin) / grid)
    high = np.ceil((observation.max(axis=0) + margin) / grid)
    axes = [np.arange(lo, hi + 1) * grid for lo, hi in zip(low, high)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def inflate(
    warped: np.ndarray,
    observation: np.ndarray,
    *,
    config: InflationConfig | None = None,
) -> Inflation:
    """Inflation set of ``warped (N, 3)`` (the registered prior) against ``observation (M, 3)``.

    Only candidates within ``near`` of the observation can pass, so the grid is first reduced to
    the cells near observed points before the two KD-tree queries.
    """
    config = config or InflationConfig()
    warped = validate_points(warped, "warped")
    observation = validate_points(observation, "observation")
    grid, near, far = config.length(config.grid), config.length(config.near), config.length(config.far)
    margin = config.length(config.margin)
    candidates = _near_candidates(observation, grid, margin, near)
    if len(candidates):
        d_obs = Neighbours(observation).query(candidates, distance_upper_bound=near)[0]
        candidates = candidates[d_obs < near]
    if len(candidates):
        d_prior = Neighbours(warped).query(candidates, distance_upper_bound=far + grid)[0]
        candidates = candidates[d_prior > far]
    points = np.ascontiguousarray(candidates, dtype=np.float64).reshape(-1, 3)
    return Inflation(points=points, approximation=np.vstack([warped, observation, points]))


def _near_candidates(observation: np.ndarray, grid: float, margin: float, near: float) -> np.ndarray:
    """The grid points of :func:`candidate_grid` that can be within ``near`` of an observation point.

    Equivalent to filtering the full box grid, without materialising it: every grid point
    within ``near`` of a point ``q`` has integer coordinates in ``[(q - near)/grid, (q + near)/grid]``.
    """
    low = np.floor((observation.min(axis=0) - margin) / grid).astype(np.int64)
    high = np.ceil((observation.max(axis=0) + margin) / grid).astype(np.int64)
    reach = int(np.ceil(near / grid))
    base = np.rint(observation / grid).astype(np.int64)
    offsets = np.arange(-reach, reach + 1)
    shifts = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), -1).reshape(-1, 3)
    cells = (base[:, None, :] + shifts[None, :, :]).reshape(-1, 3)
    cells = cells[np.all((cells >= low) & (cells <= high), axis=1)]
    # unique cells through one int64 key per cell (much cheaper than np.unique(axis=0))
    rel = cells - low
    dims = high - low + 1
    keys = np.unique((rel[:, 0] * dims[1] + rel[:, 1]) * dims[2] + rel[:, 2])
    unique = np.stack([keys // (dims[1] * dims[2]), (keys // dims[2]) % dims[1], keys % dims[2]], 1) + low
    return unique.astype(np.float64) * grid
