"""Synthetic depth frames for the scan tests: a ball on a box (a "plant" in its pot) rendered
analytically, pixel by pixel, by a small pinhole camera (160 x 120), and the same scene's surface
as points (a prior). A unique module name: the service and the client tests import it."""

from __future__ import annotations

import base64
import io

import numpy as np

#: A small depth camera (the full model's fields): fusion of a few frames takes about a second.
CAMERA = {"width": 160, "height": 120, "fx": 150.0, "fy": 150.0, "cx": 79.5, "cy": 59.5,
          "min_range": 0.1, "max_range": 1.0}
#: The ball: centre and radius (metres); the box under it: its lower and upper corners.
BALL = (np.array([0.0, 0.0, 0.10]), 0.05)
BOX = (np.array([-0.04, -0.04, 0.0]), np.array([0.04, 0.04, 0.05]))
TARGET = np.array([0.0, 0.0, 0.07])


def look_at(position, target=TARGET) -> np.ndarray:
    """Quaternion (x, y, z, w) of an optical frame at ``position`` looking at ``target``."""
    from tpvp.viewspace import look_at as library_look_at

    return library_look_at(np.asarray(position, dtype=np.float64), np.asarray(target, dtype=np.float64))


def look_away(position, target=TARGET) -> np.ndarray:
    """Quaternion (x, y, z, w) of an optical frame at ``position`` whose axis points away from
    ``target`` (a pose that does not look at the plant)."""
    p = np.asarray(position, dtype=np.float64)
    return look_at(p, 2 * p - np.asarray(target, dtype=np.float64))


def rays(camera=CAMERA) -> np.ndarray:
    """(H * W, 3) optical-frame rays (x, y, 1) of the pixel centres (no distortion)."""
    u, v = np.meshgrid(np.arange(camera["width"]), np.arange(camera["height"]))
    return np.column_stack([((u - camera["cx"]) / camera["fx"]).ravel(), ((v - camera["cy"]) / camera["fy"]).ravel(),
                            np.ones(u.size)])


def render(position, orientation=None, camera=CAMERA, *, ball=BALL) -> np.ndarray:
    """(H, W) float32 depth (metres along the optical axis, 0 = no return) of the ball and the
    box seen from ``position`` with ``orientation`` (default: looking at the scene)."""
    from tpvp.viewspace import quaternion_to_matrix

    q = look_at(position) if orientation is None else np.asarray(orientation, dtype=np.float64)
    origin = np.asarray(position, dtype=np.float64)
    d = rays(camera) @ quaternion_to_matrix(q / np.linalg.norm(q)).T  # depth z along d reaches origin + z d
    depth = np.full(len(d), np.inf)
    centre, radius = ball
    o = origin - centre
    a, b, c = (d * d).sum(1), 2.0 * d @ o, o @ o - radius ** 2
    disc = b * b - 4 * a * c
    hit = disc >= 0
    near = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit])
    depth[np.flatnonzero(hit)[near > 0]] = near[near > 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (BOX[0] - origin) / d, (BOX[1] - origin) / d
    enter, leave = np.nanmax(np.minimum(t1, t2), axis=1), np.nanmin(np.maximum(t1, t2), axis=1)
    box = (enter <= leave) & (enter > 0)
    depth[box] = np.minimum(depth[box], enter[box])
    depth[~np.isfinite(depth) | (depth > camera["max_range"])] = 0.0
    return depth.reshape(camera["height"], camera["width"]).astype(np.float32)


def ring(n: int, *, radius: float = 0.32, height: float = 0.22, start: float = 0.0) -> list[tuple[list, list]]:
    """``n`` poses (position, orientation) on a ring around the scene, looking at it."""
    out = []
    for k in range(n):
        angle = start + 2 * np.pi * k / n
        position = np.array([radius * np.cos(angle), radius * np.sin(angle), height])
        out.append((position.tolist(), look_at(position).tolist()))
    return out


def frames(n: int, **ring_options) -> list[dict]:
    """``n`` frames as the SDK takes them: depth (float32 metres), position, orientation, view id."""
    return [{"depth": render(p, q), "position": p, "orientation": q, "view_id": f"v{k}"}
            for k, (p, q) in enumerate(ring(n, **ring_options))]


def scene_points(n: int = 4000, seed: int = 0, *, ball=BALL) -> np.ndarray:
    """(N, 3) points on the ball's sphere and the box's sides and top (a prior of the scene)."""
    rng = np.random.default_rng(seed)
    centre, radius = ball
    sphere = rng.normal(size=(n // 2, 3))
    sphere = centre + radius * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    lo, hi = BOX
    box = rng.uniform(lo, hi, size=(n - n // 2, 3))
    face = rng.integers(0, 5, len(box))  # four sides and the top
    for k, (axis, value) in enumerate([(0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1]), (2, hi[2])]):
        box[face == k, axis] = value
    return np.vstack([sphere, box])


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def png(depth: np.ndarray, depth_scale: float = 0.001) -> bytes:
    """A 16-bit PNG of a metric depth image (``depth / depth_scale`` units)."""
    from tpvp.frames import encode_depth

    return encode_depth(depth, "png", depth_scale=depth_scale)


def frame_body(depth: np.ndarray, position, orientation, *, encoding: str = "npy", **fields) -> dict:
    """A JSON ``FrameCreate`` of a depth image (an array for npy, metres for png)."""
    data = npy(depth) if encoding == "npy" else png(depth)
    return {"depth": base64.b64encode(data).decode(), "encoding": encoding, "position": list(position),
            "orientation": list(orientation), **fields}
