"""How clouds become blobs: the byte format, the per-plant namespace, a registration's layout.

A cloud blob is an ``.npy`` of an ``(N, 3)`` array in metres, ``float32`` when the points are
exactly representable in float32 (every float32 upload is) and ``float64`` otherwise, so storing
never loses a bit and never doubles a float32 upload. It is zlib-compressed when that pays: clouds
on a grid (voxel models, quantised scanners) shrink to a third, but computed clouds (a warped
prior) have noisy mantissas that zlib shrinks by under 10 % at 40 ms per 30k points, so a blob
whose first 32 KiB compress by less than :data:`MIN_SAVING` is stored as plain ``.npy``. Readers
tell the two apart by the ``.npy`` magic and always get ``float64``.

A depth frame of a scan is the ``.npy`` of its ``(H, W)`` float32 depth in metres, zlib level 1
(written on the robot's path; the background's zeros shrink to nothing). A scan's fused mesh is
its binary PLY as served.

A registration is one blob: the approximation P~+ is the warped prior, then the observation,
then the inflation points (``tpvp.inflation``), so the three clouds the service keeps of it are
ranges of one array (``layout``), not three copies. It is kept in the observation's precision: a
float32 scan gives a float32 registration (the warped prior rounded to float32: about 1e-8 m at a
plant's scale, five orders below the 2-4 mm voxels planning uses), a float64 one stays float64.
"""

from __future__ import annotations

import hashlib
import io
import zlib

import numpy as np

from tpvp.fingerprint import points_sha256  # noqa: F401 - the store names blobs by it

#: zlib levels: a prior is written once per cycle and read by every plan, so it gets level 6
#: (about 20 % smaller than level 1 on voxel models); a registration is written on the plan's
#: path, so it gets level 1 (3-5x faster).
PRIOR_LEVEL = 6
REGISTRATION_LEVEL = 1
#: Smallest saving of the compressed sample for a blob to be compressed.
MIN_SAVING = 0.15
_SAMPLE = 32 * 1024
_NPY_MAGIC = b"\x93NUMPY"

Layout = dict[str, tuple[int, int]]


def storage_dtype(points: np.ndarray) -> str:
    """``"<f4"`` when every coordinate survives float32 exactly, else ``"<f8"``."""
    if points.dtype == np.float32:
        return "<f4"
    narrow = points.astype(np.float32)
    return "<f4" if np.array_equal(narrow, points) else "<f8"


def encode_points(points: np.ndarray, *, level: int = REGISTRATION_LEVEL) -> bytes:
    """The blob of an ``(N, 3)`` cloud (lossless; float32 when that is exact; zlib ``level``
    when a sample shows it pays)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(points, dtype=storage_dtype(points)), allow_pickle=False)
    raw = buf.getvalue()
    sample = raw[:_SAMPLE]
    if len(zlib.compress(sample, 1)) > (1.0 - MIN_SAVING) * len(sample):
        return raw
    return zlib.compress(raw, level)


def decode_points(blob: bytes) -> np.ndarray:
    """The ``float64 (N, 3)`` cloud of a blob (also reads the float64 blobs of schema version 1)."""
    raw = blob if blob.startswith(_NPY_MAGIC) else zlib.decompress(blob)
    array = np.load(io.BytesIO(raw), allow_pickle=False)
    return np.ascontiguousarray(array, dtype=np.float64)


def namespace(tenant: str, plant_id: str) -> str:
    """The blob namespace of one plant: its blobs are deleted with it, whatever other plants hold."""
    return hashlib.sha256(f"{tenant}\x00{plant_id}".encode("utf-8")).hexdigest()[:32]


def registration_cloud(observation: np.ndarray, warped: np.ndarray,
                       approximation: np.ndarray) -> tuple[np.ndarray, Layout]:
    """One array holding the three clouds of a registration, and where each one lies in it.

    The approximation normally starts with the warped prior and the observation (inflated) or is
    the warped prior itself (inflation off); then nothing is stored twice. Any other approximation
    is appended whole.
    """
    nw, no = len(warped), len(observation)
    if len(approximation) >= nw + no and np.array_equal(approximation[:nw], warped) \
            and np.array_equal(approximation[nw:nw + no], observation):
        return approximation, {"warped": (0, nw), "observation": (nw, nw + no),
                               "approximation": (0, len(approximation))}
    head = np.vstack([warped, observation])
    if np.array_equal(approximation, warped):
        return head, {"warped": (0, nw), "observation": (nw, nw + no), "approximation": (0, nw)}
    return np.vstack([head, approximation]), {"warped": (0, nw), "observation": (nw, nw + no),
                                              "approximation": (nw + no, nw + no + len(approximation))}


def split_registration(cloud: np.ndarray, layout: Layout) -> dict[str, np.ndarray]:
    """The clouds ``warped``, ``observation``, ``approximation`` of a registration's array."""
    return {name: cloud[start:stop] for name, (start, stop) in layout.items()}


#: zlib level of a scan's depth frames (written on the robot's capture path).
FRAME_LEVEL = 1


def encode_frame_depth(depth: np.ndarray) -> bytes:
    """The blob of a frame's ``(H, W)`` depth: zlib of its float32 ``.npy`` (lossless: a frame's
    depth is float32 metres)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(depth, dtype="<f4"), allow_pickle=False)
    return zlib.compress(buf.getvalue(), FRAME_LEVEL)


def decode_frame_depth(blob: bytes) -> np.ndarray:
    """The ``(H, W)`` float32 depth of a frame's blob."""
    return np.load(io.BytesIO(zlib.decompress(blob)), allow_pickle=False).astype(np.float32, copy=False)
