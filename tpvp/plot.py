"""Pictures of a plan as standalone SVG (no plotting library needed).

:func:`plan_svg` draws the plant cloud, every candidate view, the views already taken (black),
the planned views (numbered in path order) and the path between them, in an oblique projection
(azimuth / elevation of the observer chosen by the caller). Depth is shown by drawing far points
first and fainter.
"""

from __future__ import annotations

from html import escape
from typing import Sequence

import numpy as np


def _projector(azimuth_deg: float, elevation_deg: float):
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    right = np.array([-np.sin(az), np.cos(az), 0.0])
    toward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = np.cross(toward, right)

    def project(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.column_stack([pts @ right, -(pts @ up)]), pts @ toward

    return project


def plan_svg(
    points: np.ndarray,
    view_positions: np.ndarray,
    *,
    visited: Sequence[int] = (),
    planned: Sequence[int] = (),
    path: np.ndarray | None = None,
    title: str = "",
    size: int = 640,
    azimuth_deg: float = -60.0,
    elevation_deg: float = 25.0,
    max_points: int = 6000,
) -> str:
    """An SVG document of one plan.

    Parameters
    ----------
    points: ``(N, 3)`` plant cloud, metres (sub-sampled to ``max_points`` for drawing).
    view_positions: ``(V, 3)`` positions of every candidate view, metres.
    visited: indices of the views already taken (initial view, NBV), drawn black.
    planned: indices of the planned views in path order, numbered 1, 2, ...
    path: optional ``(K, 3)`` polyline of the robot's route (e.g. sampled detour arcs); by
        default straight segments from the last visited view through the planned ones.
    """
    project = _projector(azimuth_deg, elevation_deg)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    views = np.asarray(view_positions, dtype=np.float64).reshape(-1, 3)
    xy_all, _ = project(np.vstack([pts, views]))
    lo, hi = xy_all.min(axis=0), xy_all.max(axis=0)
    margin = 36.0
    scale = (size - 2 * margin) / max(float((hi - lo).max()), 1e-9)

    def to_px(xy: np.ndarray) -> np.ndarray:
        return (xy - lo) * scale + margin + 0.5 * ((size - 2 * margin) - (hi - lo) * scale)

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size + 24}" '
           f'viewBox="0 0 {size} {size + 24}" font-family="sans-serif">',
           '<rect width="100%" height="100%" fill="white"/>']
    if title:
        out.append(f'<text x="{size / 2}" y="18" text-anchor="middle" font-size="14">{escape(title)}</text>')
    out.append('<g transform="translate(0,24)">')
    # Plant: far points first, fainter.
    xy, depth = project(pts)
    order = np.argsort(depth)
    px = to_px(xy[order])
    shade = (depth[order] - depth.min()) / max(float(np.ptp(depth)), 1e-9)
    for (x, y), s in zip(px, shade):
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="1.1" fill="#2e7d32" fill-opacity="{0.25 + 0.6 * s:.2f}"/>')
    vxy = to_px(project(views)[0])
    # Route.
    visited = list(visited)
    planned = list(planned)
    if path is None and planned:
        chain = ([visited[-1]] if visited else []) + planned
        route = vxy[chain]
    elif path is not None:
        route = to_px(project(path)[0])
    else:
        route = np.zeros((0, 2))
    if len(route) > 1:
        d = " ".join(f"{x:.1f},{y:.1f}" for x, y in route)
        out.append(f'<polyline points="{d}" fill="none" stroke="#7b1fa2" stroke-width="2"/>')
    for i, (x, y) in enumerate(vxy):
        if i in visited or i in planned:
            continue
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3" fill="none" stroke="#9e9e9e"/>')
    for i in visited:
        x, y = vxy[i]
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="6" fill="black"/>')
    for k, i in enumerate(planned, start=1):
        x, y = vxy[i]
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="8" fill="#d32f2f"/>'
                   f'<text x="{x:.1f}" y="{y + 3.5:.1f}" text-anchor="middle" font-size="10" fill="white">{k}</text>')
    out.append("</g></svg>")
    return "\n".join(out)


def route_polyline(positions: np.ndarray, *, metric: str = "sphere", center=(0.0, 0.0, 0.0),
                   radius: float | None = None, samples: int = 24) -> np.ndarray:
    """Points ``(K, 3)`` along a route through ``positions`` (P, 3) as the robot would move.

    For the ``"sphere"`` metric a leg that would cut the ball of ``radius`` around ``center``
    becomes tangent + great-circle arc + tangent (see :func:`tpvp.metrics.segment_cost`).
    """
    from tpvp.metrics import PAPER_DETOUR_RADIUS, _segment_hits_ball

    r = PAPER_DETOUR_RADIUS if radius is None else float(radius)
    c = np.asarray(center, dtype=np.float64)
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    out = [pts[0]] if len(pts) else []
    for a, b in zip(pts[:-1], pts[1:]):
        pa, pb = a - c, b - c
        if metric == "sphere" and _segment_hits_ball(pa, pb, r):
            da, db = np.linalg.norm(pa), np.linalg.norm(pb)
            e1 = pa / da
            e2 = pb / db - (pb / db @ e1) * e1
            if np.linalg.norm(e2) < 1e-9:  # antipodal: any great circle; pick one through z
                e2 = np.cross(e1, [0.0, 0.0, 1.0])
                e2 = e2 if np.linalg.norm(e2) > 1e-9 else np.cross(e1, [0.0, 1.0, 0.0])
            e2 /= np.linalg.norm(e2)
            theta = np.arccos(np.clip(pa @ pb / (da * db), -1.0, 1.0))
            start, end = np.arccos(r / da), theta - np.arccos(r / db)
            for t in np.linspace(start, max(start, end), samples):
                out.append(c + r * (np.cos(t) * e1 + np.sin(t) * e2))
        out.append(b)
    return np.array(out).reshape(-1, 3)
