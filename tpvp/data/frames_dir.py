"""A directory of depth frames: a robot's frames saved to be inspected, planned on or sent later.

The directory holds ``frames.json`` and one 16-bit grayscale PNG per frame::

    {"format": "tpvp-frames", "version": 1,
     "frames": [{"file": "frame_0000.png", "id": "image_0000", "view_id": null,
                 "camera": {"width": 64, "height": 48, "fx": ..., "fy": ..., "cx": ..., "cy": ...,
                            "distortion": [k1, k2, p1, p2, k3], "min_range": 0.0, "max_range": 10.0},
                 "position": [x, y, z], "orientation": [x, y, z, w], "depth_scale": 0.0001}, ...]}

- ``id`` is the pose's name, ``view_id`` the view of the view space the frame was taken from (or
  null); ``position`` (metres) and ``orientation`` (x, y, z, w) are the optical frame's pose in the
  world (see :mod:`tpvp.frames`).
- A pixel of the PNG holds ``depth / depth_scale`` rounded, 0 for no return. ``depth_scale`` is
  chosen per frame: 0.0001 m (0.1 mm, so sub-millimetre depths survive) when the frame's
  farthest depth fits 16 bits at it (6.5535 m), else 0.001 m (65.535 m); a frame deeper than that
  is refused. Reading multiplies back, so a depth comes back within half a ``depth_scale``.
- Numbers are written as JSON's shortest exact decimals, so cameras and positions read back as
  the same float64 values, orientations within a rounding step (a pose's quaternion is
  normalised again when it is read).

:func:`write_frames` writes into a new or empty directory, the manifest last, so a directory with a
``frames.json`` is complete. :func:`read_frames` checks everything and raises ValueError naming the
file, the frame and the field that is wrong.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from tpvp.frames import DepthFrame, check_depth_image, decode_depth, encode_depth, frame_pose
from tpvp.sim.camera import camera_from

__all__ = ["DEPTH_SCALES", "FORMAT", "MANIFEST", "VERSION", "depth_scale_for", "read_frames", "write_frames"]

FORMAT = "tpvp-frames"
VERSION = 1
MANIFEST = "frames.json"
#: Metres per PNG unit, finest first; a frame gets the first at which its depths fit 16 bits.
DEPTH_SCALES = (0.0001, 0.001)

_FRAME_KEYS = ("file", "id", "view_id", "camera", "position", "orientation", "depth_scale")


def depth_scale_for(depth: np.ndarray, *, name: str = "frame") -> float:
    """The finest of :data:`DEPTH_SCALES` at which every depth of ``depth`` fits 16 bits."""
    depth = np.asarray(depth, dtype=np.float32)
    deepest = float(depth[np.isfinite(depth)].max(initial=0.0))
    for scale in DEPTH_SCALES:
        if np.rint(np.float32(deepest) / scale) <= 65535:
            return scale
    raise ValueError(f"{name}: depth {deepest:.3f} m does not fit a 16-bit PNG even at "
                     f"{DEPTH_SCALES[-1]:g} m per unit ({65535 * DEPTH_SCALES[-1]:g} m at most)")


def write_frames(frames: Sequence[DepthFrame], directory: str | os.PathLike) -> Path:
    """Write ``frames`` as a frames directory (module docstring); returns the manifest's path.

    ``directory`` is created when missing; one that already holds files is refused (a stale
    frame of an earlier recording would otherwise sit beside the new ones).
    """
    frames = list(frames)
    if not frames:
        raise ValueError("no frames to write")
    for i, frame in enumerate(frames):
        if not isinstance(frame, DepthFrame):
            raise ValueError(f"frame {i} is a {type(frame).__name__}, not a DepthFrame")
    directory = Path(directory)
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise ValueError(f"{directory}: not an empty directory; write the frames to a new one")
    directory.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, frame in enumerate(frames):
        scale = depth_scale_for(frame.depth, name=f"frame {frame.pose.id!r}")
        file = f"frame_{i:04d}.png"
        (directory / file).write_bytes(encode_depth(frame.depth, "png", depth_scale=scale))
        entries.append({"file": file, "id": frame.pose.id, "view_id": frame.view_id,
                        "camera": _camera_fields(frame), "position": [float(x) for x in frame.pose.position],
                        "orientation": [float(x) for x in frame.pose.orientation], "depth_scale": scale})
    manifest = directory / MANIFEST
    tmp = directory / f".{MANIFEST}.tmp{os.getpid()}"
    tmp.write_text(json.dumps({"format": FORMAT, "version": VERSION, "frames": entries}, indent=1) + "\n")
    os.replace(tmp, manifest)
    return manifest


def _camera_fields(frame: DepthFrame) -> dict[str, Any]:
    fields = asdict(frame.camera)
    fields["distortion"] = list(fields["distortion"])
    return fields


def read_frames(directory: str | os.PathLike) -> list[DepthFrame]:
    """The frames of a frames directory, in the manifest's order.

    Raises ValueError naming the directory, the frame and what is wrong: a missing directory,
    manifest or PNG, a manifest that is not this format's JSON, a field of the wrong type, a
    depth image whose size is not its camera's, a pose that is not a unit quaternion.
    """
    directory = Path(directory)
    manifest = _read_manifest(directory)
    return [_read_frame(directory, i, entry) for i, entry in enumerate(manifest["frames"])]


def _read_manifest(directory: Path) -> dict[str, Any]:
    path = directory / MANIFEST
    if not directory.is_dir():
        raise ValueError(f"{directory}: no such directory")
    if not path.is_file():
        raise ValueError(f"{directory}: no {MANIFEST}; not a frames directory")
    try:
        manifest = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} manifest (its 'format' must be {FORMAT!r})")
    if manifest.get("version") != VERSION:
        raise ValueError(f"{path}: version {manifest.get('version')!r} is not supported (this reader reads {VERSION})")
    frames = manifest.get("frames")
    if not isinstance(frames, list) or not frames:
        raise ValueError(f"{path}: 'frames' must be a non-empty list")
    return manifest


def _read_frame(directory: Path, index: int, entry: Any) -> DepthFrame:
    where = f"{directory / MANIFEST}: frame {index}"
    if not isinstance(entry, dict):
        raise ValueError(f"{where} must be an object")
    missing = [key for key in _FRAME_KEYS if key not in entry]
    if missing:
        raise ValueError(f"{where} lacks {', '.join(missing)}")
    file, name, view_id, scale = entry["file"], entry["id"], entry["view_id"], entry["depth_scale"]
    if not isinstance(file, str) or not file or Path(file).name != file or file.startswith("."):
        raise ValueError(f"{where}: file must be a plain file name in the directory, got {file!r}")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: id must be a non-empty string, got {name!r}")
    if view_id is not None and not (isinstance(view_id, str) and view_id):
        raise ValueError(f"{where}: view_id must be a non-empty string or null, got {view_id!r}")
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
        raise ValueError(f"{where}: depth_scale must be a positive number of metres per unit, got {scale!r}")
    if not isinstance(entry["camera"], dict):
        raise ValueError(f"{where}: camera must be an object of the camera's fields")
    try:
        camera = camera_from(entry["camera"])
        data = (directory / file).read_bytes()
        pose = frame_pose(entry["position"], entry["orientation"], name=name)
        depth = check_depth_image(decode_depth(data, "png", name=file), camera, depth_scale=float(scale), name=name)
        return DepthFrame(depth, camera, pose, view_id)
    except FileNotFoundError:
        raise ValueError(f"{where}: its depth image {file} is missing") from None
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where} ({file}): {exc}") from None
