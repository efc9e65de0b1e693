"""Point-cloud files and the binary wire form of clouds.

Wire: clouds travel as ``.npy`` bytes (``application/x-npy``), never as JSON lists: a 200k point
cloud is 2.4 MB and decodes in under a millisecond, against 12.6 MB and ~0.3 s as JSON. The wire
form needs numpy only.

Files: :func:`read_cloud` / :func:`write_cloud` return and take ``(N, 3)`` ``float64`` arrays in
the file's units (the SDK works in metres: a file in millimetres must be scaled by the caller,
``points / 1000``). ``.npy`` files need numpy only; PLY, PCD (ascii, binary or binary_compressed)
and XYZ go through :mod:`tpvp.data.readers`, the reader the service uses (plyfile and pypcd4 with
its checks around them), which comes with the ``local`` extra (``pip install "tpvp-client[local]"``):
one reader, so a file the SDK reads is one the service accepts, with the same messages.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["read_cloud", "write_cloud", "encode_points", "decode_points", "as_points", "write_page", "NPY_MEDIA_TYPE"]

NPY_MEDIA_TYPE = "application/x-npy"

#: Media type of each format the service accepts and serves (ASCII PLY/PCD share the type).
MEDIA_TYPES = {
    "npy": NPY_MEDIA_TYPE,
    "ply": "application/x-ply",
    "pcd": "application/x-pcd",
}


def as_points(points: Any, name: str = "points", *, min_points: int = 1) -> np.ndarray:
    """Validate a cloud: ``(N, 3)`` finite numbers -> C-contiguous ``float64``.

    Raises ``ValueError`` naming ``name`` with the service's wording (the in-process backend
    reports the same messages as the server).
    """
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an (N, 3) array of numbers: {exc}") from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {array.shape}")
    if array.shape[0] < min_points:
        if array.shape[0] == 0:
            raise ValueError(f"{name} is empty (0 points)")
        raise ValueError(f"{name} has {array.shape[0]} points, at least {min_points} are needed")
    finite = np.isfinite(array)
    if not finite.all():
        bad = int((~finite.all(axis=1)).sum())
        raise ValueError(f"{name} has {bad} point(s) with NaN or Inf coordinates")
    return np.ascontiguousarray(array)


def encode_points(points: Any, name: str = "points") -> bytes:
    """``.npy`` bytes of a validated (N, 3) float64 cloud: the SDK's upload body."""
    buffer = io.BytesIO()
    np.save(buffer, as_points(points, name), allow_pickle=False)
    return buffer.getvalue()


def decode_points(data: bytes, format: str = "npy") -> np.ndarray:
    """Parse a downloaded ``.npy`` cloud to (N, 3) float64 (ValueError when it is not one)."""
    if format != "npy":
        raise ValueError(f"the SDK downloads clouds as npy, got format {format!r}")
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"NPY data is unreadable or truncated: {exc}") from None
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        raise ValueError("NPY data must hold a numeric (N, 3) array")
    return as_points(array, "NPY cloud")


def _is_npy(path: str | os.PathLike, format: str | None) -> bool:
    if format is not None:
        return format.lower().lstrip(".") == "npy"
    return Path(path).suffix.lower() == ".npy"


def _readers() -> Any:
    try:
        from tpvp.data import readers
    except ModuleNotFoundError as exc:
        if exc.name not in ("tpvp", "tpvp.data"):
            raise
        raise ImportError(
            "reading and writing PLY, PCD and XYZ files needs the tpvp library: "
            'pip install "tpvp-client[local]" (only .npy files work without it)'
        ) from None
    return readers


def read_cloud(path: str | os.PathLike, *, format: str | None = None) -> np.ndarray:
    """Read a point-cloud file (format from ``format`` or the suffix) as ``(N, 3)`` float64."""
    if _is_npy(path, format):
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise ValueError(f"cannot read {os.fspath(path)!r}: {exc.strerror or exc}") from None
        try:
            return decode_points(data)
        except ValueError as exc:
            raise ValueError(f"{os.fspath(path)}: {exc}") from None
    return _readers().read_cloud(path, format=format)


def write_cloud(
    path: str | os.PathLike, points: Any, *, format: str | None = None, binary: bool = True
) -> None:
    """Write ``points`` (N, 3) to ``path`` (format from ``format`` or the suffix), atomically."""
    if not _is_npy(path, format):
        _readers().write_cloud(path, as_points(points), format=format, binary=binary)
        return
    payload = encode_points(points)
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    tmp.write_bytes(payload)
    os.replace(tmp, target)


def write_page(path: str | os.PathLike, html: bytes) -> Path:
    """Write an HTML page to ``path`` whole or not at all (a sibling draft renamed over it)."""
    path = Path(path)
    draft = path.with_name(f".{path.name}.part")
    draft.write_bytes(html)
    os.replace(draft, path)
    return path
