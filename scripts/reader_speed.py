"""Read speed of the PLY and PCD readers (tpvp.data.readers) on one real cloud, each encoding.

The cloud is the bundled 261,379-point tomato scan (prbonn_4d_tomato/03-10.ply of the shared plant
data, a binary little-endian PLY of float32 x, y, z) or ``--ply``. From its points the libraries
write, once, the other encodings: ascii PLY (plyfile), ascii, binary and binary_compressed PCD
(pypcd4); so every run, whatever the readers' code, reads the same bytes. Each input is read
``--repeat`` times from memory (``parse_cloud``, what the service does with an upload) and from a
file (``read_cloud``); the table gives the median and the fastest read in milliseconds.

    python scripts/reader_speed.py
    python scripts/reader_speed.py --ply cloud.ply --repeat 11 --json speed.json

``--markdown F`` writes the run as a report (command, date, machine, load); with ``--before J``
(the ``--json`` of an earlier run, e.g. of another checkout's readers) the report shows the two
runs side by side.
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


def checkout_of(module_file: str) -> str:
    """The commit of the git checkout a module was loaded from ("+ changes" when it has
    uncommitted ones), or "not a git checkout"."""
    import subprocess

    folder = Path(module_file).parent
    try:
        commit = subprocess.run(["git", "-C", str(folder), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(folder), "status", "--porcelain", "--", "."], capture_output=True,
                               text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "not a git checkout"
    return commit + (" + changes" if dirty else "")


def markdown(report: dict, before: dict | None, command: str) -> str:
    """The run as a markdown report; ``before``: an earlier run's figures beside this one's."""
    head = ["# Point-cloud read speed", "", "| | |", "|---|---|", f"| command | `{command}` |",
            f"| date | {report['date']} |", f"| machine | {report['machine']}, load average {report['load']} |",
            "| versions | " + ", ".join(f"{k} {v}" for k, v in report["versions"].items()) + " |",
            f"| input | {Path(report['ply']).name}, {report['repeat']} reads per encoding and path |",
            f"| readers | commit {report['commit']} |", ""]
    if before is None:
        rows = ["| encoding | MB | points | parse_cloud ms median / min | read_cloud ms median / min |",
                "|---|---|---|---|---|"]
        rows += [f"| {r['encoding']} | {r['bytes'] / 1e6:.2f} | {r['points']} | {r['parse_median_ms']:.1f} / "
                 f"{r['parse_min_ms']:.1f} | {r['read_median_ms']:.1f} / {r['read_min_ms']:.1f} |"
                 for r in report["rows"]]
        return "\n".join(head + rows) + "\n"
    earlier = {r["encoding"]: r for r in before["rows"]}
    head.insert(-1, f"| before | readers of commit {before['commit']}, {before['date']}, load average {before['load']}"
                    f"{': `' + before['command'] + '`' if before.get('command') else ''} |")
    rows = ["| encoding | MB | parse_cloud ms median, before -> after | read_cloud ms median, before -> after |",
            "|---|---|---|---|"]
    for r in report["rows"]:
        b = earlier.get(r["encoding"])
        was = (lambda key: "-" if b is None else f"{b[key]:.1f}")
        rows.append(f"| {r['encoding']} | {r['bytes'] / 1e6:.2f} | {was('parse_median_ms')} -> "
                    f"{r['parse_median_ms']:.1f} | {was('read_median_ms')} -> {r['read_median_ms']:.1f} |")
    return "\n".join(head + rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ply", type=Path, help="a binary PLY point cloud (default: the bundled tomato scan)")
    parser.add_argument("--repeat", type=int, default=7, help="reads per input and path (default 7)")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    parser.add_argument("--markdown", type=Path, help="also write the run as a markdown report to this file")
    parser.add_argument("--before", type=Path, help="with --markdown: an earlier run's --json, shown beside this one")
    args = parser.parse_args(argv)
    before = None
    if args.before is not None:
        try:
            before = json.loads(args.before.read_text())
        except (OSError, ValueError) as exc:
            parser.error(f"--before {args.before}: {exc}")
    ply = args.ply or default_ply()
    if ply is None or not ply.is_file():
        parser.error(f"no PLY to read: {ply or '/'.join(BUNDLED) + ' of the shared plant data'} is missing; "
                     "pass --ply or set TPVP_PLANTS_DIR")
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    with tempfile.TemporaryDirectory() as folder:
        rows = measure(encodings(ply.read_bytes()), args.repeat, Path(folder))
    import tpvp.data.readers as readers

    report = {"ply": str(ply), "repeat": args.repeat, "readers": readers.__file__,
              "commit": checkout_of(readers.__file__), "versions": versions(),
              "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "load": " ".join(f"{x:.1f}" for x in os.getloadavg()), "rows": rows}
    print(f"{ply.name}: {args.repeat} reads each; readers {readers.__file__}")
    print(", ".join(f"{k} {v}" for k, v in report["versions"].items()) + f"; {report['machine']}")
    print(table(rows))
    report["command"] = ("python scripts/reader_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])).strip()
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if args.markdown:
        args.markdown.write_text(markdown(report, before, report["command"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
