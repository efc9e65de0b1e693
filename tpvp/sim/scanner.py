"""The simulated depth scanner: what a camera at a view sees of a ground-truth plant.

Ground truth is the plant as 0.002 m voxels (docs/method.md#the-simulator-behind-the-published-numbers). :meth:`Scanner.capture` returns the
centres of the voxels the camera sees (inside the frustum, within range, with a line of sight:
the first voxel along the ray to it is that voxel), optionally with Gaussian depth noise along
the ray and random dropout. In the hemisphere setting a 0.4 m x 0.4 m table plane under the plant
occludes (it is never itself reported, and table voxels never count for coverage).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from tpvp.raycast import VoxelScene, rows_to_matrix, table_under, voxelize
from tpvp.sim.camera import Camera
from tpvp.viewspace import View, ViewSpace

#: Ground-truth voxel size of the simulator, metres (docs/method.md#the-simulator-behind-the-published-numbers).
GROUND_TRUTH_VOXEL = 0.002
#: Edge of the hemisphere setting's table plane, metres.
TABLE_SIZE = 0.4


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """A plant as occupied voxel centres ``(M, 3)`` (metres) of edge ``voxel_size``."""

    centers: np.ndarray
    voxel_size: float = GROUND_TRUTH_VOXEL

    @classmethod
    def from_points(cls, points: np.ndarray, voxel_size: float = GROUND_TRUTH_VOXEL) -> "GroundTruth":
        """Voxelise a normalised plant cloud ``(N, 3)`` (metres) at ``voxel_size``."""
        return cls(voxelize(points, voxel_size), voxel_size)

    def __len__(self) -> int:
        return len(self.centers)

    @property
    def fingerprint(self) -> str:
        """A short content hash (cache key)."""
        h = hashlib.sha256(np.ascontiguousarray(self.centers).tobytes())
        h.update(repr(self.voxel_size).encode())
        return h.hexdigest()[:16]


def table_triangles(ground_truth: GroundTruth, size: float = TABLE_SIZE) -> np.ndarray:
    """Two triangles ``(2, 3, 3)``: a ``size`` square just under the plant, centred below it."""
    return table_under(ground_truth.centers, ground_truth.voxel_size, size)


@dataclass(frozen=True)
class Scan:
    """One simulated capture: ``points`` (K, 3) metres and the ground-truth ``voxel_ids`` (K,)."""

    view_id: str
    points: np.ndarray
    voxel_ids: np.ndarray


@dataclass
class Scanner:
    """A simulated depth camera looking at one ground-truth plant.

    Parameters (keyword-only after ``ground_truth``)
    ------------------------------------------------
    camera: intrinsics and range (default the ``paper`` camera).
    table: add the hemisphere setting's occluding table plane.
    table_size: edge of that plane, metres (default the simulator's 0.4 m).
    noise_std: Gaussian depth noise along each ray, metres (0 = exact voxel centres).
    dropout: probability in [0, 1) that a seen point is lost.
    seed: seed of the noise and dropout generator.
    """

    ground_truth: GroundTruth
    camera: Camera = field(default_factory=Camera)
    table: bool = False
    table_size: float = TABLE_SIZE
    noise_std: float = 0.0
    dropout: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not self.table_size > 0:
            raise ValueError(f"table_size must be positive, got {self.table_size}")
        occluders = table_triangles(self.ground_truth, self.table_size) if self.table else None
        self._scene = VoxelScene(self.ground_truth.centers, self.ground_truth.voxel_size, occluders=occluders)
        self._rng = np.random.default_rng(self.seed)
        self._cache: dict[tuple, sp.csr_matrix] = {}
        self._seen: dict[tuple, np.ndarray] = {}

    def seen_voxels(self, view: View) -> np.ndarray:
        """Sorted ground-truth voxel indices ``view`` sees (noise-free, no dropout)."""
        key = _pose_key(view)
        if key not in self._seen:
            self._seen[key] = self._scene.visible(view, self.camera)
        return self._seen[key]

    def capture(self, view: View) -> Scan:
        """The points a depth camera at ``view`` returns."""
        ids = self.seen_voxels(view)
        if self.dropout > 0 and len(ids):
            ids = ids[self._rng.random(len(ids)) >= self.dropout]
        points = self.ground_truth.centers[ids]
        if self.noise_std > 0 and len(ids):
            rays = points - view.position
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            points = points + rays * self._rng.normal(0.0, self.noise_std, size=(len(ids), 1))
        return Scan(view.id, points, ids)

    def capture_many(self, views) -> tuple[np.ndarray, np.ndarray]:
        """Fused capture of several views: ``(points (K, 3), unique voxel ids (U,))``."""
        scans = [self.capture(v) for v in views]
        if not scans:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        return np.vstack([s.points for s in scans]), np.unique(np.concatenate([s.voxel_ids for s in scans]))

    def visibility(self, view_space: ViewSpace) -> sp.csr_matrix:
        """Boolean ``(V, M)`` matrix of the ground-truth voxels each view of the space sees.

        Cached per view space (by its poses), so coverage and oracles reuse one ray cast.
        """
        key = (view_space.positions.tobytes(), np.array([v.orientation for v in view_space]).tobytes())
        if key not in self._cache:
            missing = [v for v in view_space if _pose_key(v) not in self._seen]
            # One batched cast for the views not seen yet (VoxelScene.visible_rows).
            for view, row in zip(missing, self._scene.visible_rows(missing, self.camera)):
                self._seen[_pose_key(view)] = row
            rows = [self.seen_voxels(v) for v in view_space]
            self._cache[key] = rows_to_matrix(rows, len(self.ground_truth))
        return self._cache[key]


def _pose_key(view: View) -> tuple:
    return (view.id, view.position.tobytes(), view.orientation.tobytes())


def capture(ground_truth: GroundTruth, view: View, **options) -> Scan:
    """One capture of ``ground_truth`` from ``view``; ``options`` as :class:`Scanner`'s."""
    return Scanner(ground_truth, **options).capture(view)
