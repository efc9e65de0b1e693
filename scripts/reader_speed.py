"""Read speed of the PLY and PCD readers (tpvp.data.readers) on one real cloud, each encoding.

The cloud is the bundled 261,379-point tomato scan (prbonn_4d_tomato/03-10.ply of the shared plant
data, a binary little-endian PLY of float32 x, y, z) or ``--ply``. From its points the libraries
write, once, the other encodings: ascii PLY (plyfile), ascii, binary and binary_compressed PCD
(pypcd4); so every run, whatever the readers' code, reads the same bytes. Each input is read
``--repeat`` times from memory (``parse_cloud``, what the service does with an upload) and from a
file (``read_cloud``); the table gives the median and the fastest read in milliseconds.

    python scripts/reader_speed.py
    python scripts/reader_speed.py --ply cloud.ply --repeat 11 --json speed.json
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import plyfile
import pypcd4

from tpvp.data.readers import parse_cloud, read_cloud
from tpvp.data.series import shared_plants_dir

BUNDLED = ("prbonn_4d_tomato", "03-10.ply")


def default_ply() -> Path | None:
    root = shared_plants_dir()
    return None if root is None else root.joinpath(*BUNDLED)


def encodings(ply_bytes: bytes) -> dict[str, tuple[str, bytes]]:
    """Each encoding's name -> (reader format, bytes), all holding the same float32 points."""
    vertex = plyfile.PlyData.read(io.BytesIO(ply_bytes))["vertex"]
    xyz = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float32)
    table = np.empty(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    table["x"], table["y"], table["z"] = xyz.T
    ascii_ply = io.BytesIO()
    plyfile.PlyData([plyfile.PlyElement.describe(table, "vertex")], text=True).write(ascii_ply)
    cloud = pypcd4.PointCloud.from_xyz_points(xyz)
    out = {"ply binary": ("ply", ply_bytes), "ply ascii": ("ply", ascii_ply.getvalue())}
    for encoding in (pypcd4.Encoding.ASCII, pypcd4.Encoding.BINARY, pypcd4.Encoding.BINARY_COMPRESSED):
        buffer = io.BytesIO()
        cloud.save(buffer, encoding=encoding)
        out[f"pcd {encoding.value}"] = ("pcd", buffer.getvalue())
    return out


def timed(read, repeat: int) -> tuple[list[float], int]:
    """Wall times of ``repeat`` calls of ``read`` (seconds) and the points it returned."""
    times, count = [], 0
    for _ in range(repeat):
        start = time.perf_counter()
        count = len(read())
        times.append(time.perf_counter() - start)
    return times, count


def measure(inputs: dict[str, tuple[str, bytes]], repeat: int, folder: Path) -> list[dict]:
    rows = []
    for name, (fmt, data) in inputs.items():
        path = folder / f"{name.replace(' ', '_')}.{fmt}"
        path.write_bytes(data)
        parse_times, count = timed(lambda: parse_cloud(data, fmt), repeat)
        read_times, _ = timed(lambda: read_cloud(path), repeat)
        rows.append({
            "encoding": name, "bytes": len(data), "points": count,
            "parse_median_ms": 1e3 * statistics.median(parse_times), "parse_min_ms": 1e3 * min(parse_times),
            "read_median_ms": 1e3 * statistics.median(read_times), "read_min_ms": 1e3 * min(read_times),
        })
    return rows


def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for dist in ("numpy", "plyfile", "pypcd4", "python-neo-lzf", "python-lzf"):
        try:
            found[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return found


def table(rows: list[dict]) -> str:
    lines = [f"{'encoding':<22}{'MB':>7}{'points':>9}  {'parse_cloud ms (median/min)':>28}"
             f"  {'read_cloud ms (median/min)':>27}"]
    for r in rows:
        lines.append(f"{r['encoding']:<22}{r['bytes'] / 1e6:>7.2f}{r['points']:>9}  "
                     f"{r['parse_median_ms']:>18.1f} / {r['parse_min_ms']:<7.1f}"
                     f"  {r['read_median_ms']:>17.1f} / {r['read_min_ms']:<7.1f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ply", type=Path, help="a binary PLY point cloud (default: the bundled tomato scan)")
    parser.add_argument("--repeat", type=int, default=7, help="reads per input and path (default 7)")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    ply = args.ply or default_ply()
    if ply is None or not ply.is_file():
        parser.error(f"no PLY to read: {ply or '/'.join(BUNDLED) + ' of the shared plant data'} is missing; "
                     "pass --ply or set TPVP_PLANTS_DIR")
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    with tempfile.TemporaryDirectory() as folder:
        rows = measure(encodings(ply.read_bytes()), args.repeat, Path(folder))
    import tpvp.data.readers as readers

    report = {"ply": str(ply), "repeat": args.repeat, "readers": readers.__file__, "versions": versions(),
              "machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "rows": rows}
    print(f"{ply.name}: {args.repeat} reads each; readers {readers.__file__}")
    print(", ".join(f"{k} {v}" for k, v in report["versions"].items()) + f"; {report['machine']}")
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
