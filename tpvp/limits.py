"""Bounds on one request's input, and whether a cloud's extent looks like metres.

The service's default limits (``TPVP_MAX_POINTS``, ``TPVP_MAX_JSON_POINTS``, ``TPVP_MAX_VIEWS``,
``TPVP_MAX_EXTENT_M``, ``TPVP_MAX_SCAN_FRAMES``, ``TPVP_MAX_FRAME_SIDE``) and the SDK's in-process
backend both come from here, as do the checks, which raise :class:`~tpvp.errors.InputError` with
the code a caller reports.
"""

from __future__ import annotations

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.errors import InputError

#: Most points of one cloud.
MAX_POINTS = 500_000
#: Most points of a cloud sent as a JSON list of numbers.
MAX_JSON_POINTS = 100_000
#: Most views of one view space or path.
MAX_VIEWS = 2000
#: The largest view limit a service may be configured with (and the wire schema's bound).
MAX_VIEWS_CEILING = 5000
#: Most plants of one row plan (the service's default ``TPVP_MAX_ROW_PLANTS``).
MAX_ROW_PLANTS = 16
#: The largest row-plant limit a service may be configured with (and the wire schema's bound).
MAX_ROW_PLANTS_CEILING = 64
#: Largest plausible bounding-box diagonal of a plant's cloud, metres (bigger looks like millimetres).
MAX_EXTENT_M = 5.0
#: Most depth frames of one scan (one cycle's captures of one plant).
MAX_SCAN_FRAMES = 256
#: Most frames of one batch upload.
MAX_BATCH_FRAMES = 64
#: Largest side of a depth image, pixels (a 4K depth camera is 3840 wide).
MAX_FRAME_SIDE = 4096


def check_cloud(points, name: str, *, max_points: int = MAX_POINTS, max_extent_m: float = MAX_EXTENT_M) -> np.ndarray:
    """``points`` as finite (N, 3) float64 metres, within ``max_points`` (``too_many_points``) and
    a bounding-box diagonal of ``max_extent_m`` (``implausible_extent``, with a hint when the
    cloud looks like millimetres)."""
    points = validate_points(points, name)
    if len(points) > max_points:
        raise InputError(f"{name}: {len(points)} points exceed the limit of {max_points}", "too_many_points")
    extent = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    if extent > max_extent_m:
        hint = (" - it looks like millimetres sent as metres: divide the coordinates by 1000"
                if extent / 1000.0 <= max_extent_m else "")
        raise InputError(f"{name}: bounding-box diagonal {extent:.3g} m exceeds {max_extent_m:g} m{hint}",
                         "implausible_extent", {"extent_m": extent})
    return points


def check_view_count(count: int, max_views: int = MAX_VIEWS) -> None:
    """``too_many_views`` when ``count`` exceeds ``max_views``."""
    if count > max_views:
        raise InputError(f"{count} views exceed the limit of {max_views}", "too_many_views")


def check_row_plants(ids, max_plants: int = MAX_ROW_PLANTS) -> None:
    """``invalid_plants`` when a plant id of a row repeats, ``too_many_plants`` above ``max_plants``."""
    from tpvp.viewspace import repeated_ids

    repeated = repeated_ids(ids)
    if repeated:
        raise InputError(f"plants: repeated plant id(s) {', '.join(map(repr, repeated[:5]))}; "
                         "each plant of a row appears once", "invalid_plants")
    if len(ids) > max_plants:
        raise InputError(f"{len(ids)} plants exceed the limit of {max_plants} of one row plan "
                         "(TPVP_MAX_ROW_PLANTS); plan the row in shorter segments", "too_many_plants")


def check_frame_count(current: int, adding: int, max_frames: int = MAX_SCAN_FRAMES) -> None:
    """``too_many_frames`` when a scan holding ``current`` frames would exceed ``max_frames`` with
    ``adding`` more."""
    if current + adding > max_frames:
        raise InputError(f"the scan holds {current} frames; {adding} more exceed the limit of {max_frames} frames "
                         "per scan (TPVP_MAX_SCAN_FRAMES): start a new scan", "too_many_frames")
