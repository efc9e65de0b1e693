"""Point-cloud readers and writers: PLY, PCD, XYZ/TXT, NPY and phenotrack3d voxel files.

Every reader returns an ``(N, 3)`` ``float64`` array of x, y, z in the file's own units (the
plant data of this project comes in millimetres or metres; see :mod:`tpvp.data.series` for the
normalisation). Extra per-point columns (normals, colours, labels) are read past and dropped.

A reader never returns a partial cloud: a truncated or malformed file raises
:class:`~tpvp.errors.CloudFormatError` (a :class:`ValueError`) that names the problem, and so do
NaN/Inf coordinates and empty clouds.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import re
from pathlib import Path

import numpy as np

from tpvp.errors import CloudFormatError

#: Formats understood by :func:`parse_cloud` / :func:`encode_cloud`.
FORMATS = ("ply", "pcd", "xyz", "npy", "gz")

_SUFFIX_FORMAT = {
    ".ply": "ply",
    ".pcd": "pcd",
    ".xyz": "xyz",
    ".txt": "xyz",
    ".pts": "xyz",
    ".npy": "npy",
    ".gz": "gz",
}


def validate_points(points, name: str = "points", *, min_points: int = 1) -> np.ndarray:
    """Check a cloud and return it as a C-contiguous ``(N, 3)`` ``float64`` array.

    Raises :class:`ValueError` naming ``name`` when the array is not ``(N, 3)``, has fewer than
    ``min_points`` rows, or holds NaN or Inf.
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


def format_of(path: str | os.PathLike, format: str | None = None) -> str:
    """The format name of ``path``: ``format`` if given, else from its suffix."""
    if format is not None:
        fmt = format.lower().lstrip(".")
        fmt = {"txt": "xyz", "pts": "xyz"}.get(fmt, fmt)
        if fmt not in FORMATS:
            raise CloudFormatError(f"unknown point-cloud format {format!r}; known: {', '.join(FORMATS)}")
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix not in _SUFFIX_FORMAT:
        raise CloudFormatError(
            f"cannot tell the format of {os.fspath(path)!r} from its suffix {suffix!r}; "
            f"known suffixes: {', '.join(sorted(_SUFFIX_FORMAT))}"
        )
    return _SUFFIX_FORMAT[suffix]


def read_cloud(path: str | os.PathLike, *, format: str | None = None) -> np.ndarray:
    """Read a point cloud file; returns ``(N, 3)`` ``float64`` in the file's units."""
    fmt = format_of(path, format)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise CloudFormatError(f"cannot read {os.fspath(path)!r}: {exc.strerror or exc}") from None
    try:
        return parse_cloud(data, fmt)
    except CloudFormatError as exc:
        raise CloudFormatError(f"{os.fspath(path)}: {exc}") from None


def write_cloud(
    path: str | os.PathLike, points, *, format: str | None = None, binary: bool = True
) -> None:
    """Write ``points`` (N, 3) to ``path``; the file is replaced atomically."""
    fmt = format_of(path, format)
    payload = encode_cloud(points, fmt, binary=binary)
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    tmp.write_bytes(payload)
    os.replace(tmp, target)


def parse_cloud(data: bytes, format: str) -> np.ndarray:
    """Parse an in-memory cloud of the given format into ``(N, 3)`` ``float64``."""
    fmt = format_of("", format)
    if not data:
        raise CloudFormatError(f"empty {fmt.upper()} data")
    parser = {"ply": _parse_ply, "pcd": _parse_pcd, "xyz": _parse_xyz, "npy": _parse_npy, "gz": _parse_gz}[fmt]
    points = parser(data)
    try:
        return validate_points(points, f"{fmt.upper()} cloud")
    except ValueError as exc:
        raise CloudFormatError(str(exc)) from None


def encode_cloud(points, format: str, *, binary: bool = True) -> bytes:
    """Serialise ``points`` (N, 3) as PLY, PCD (float32 x y z), XYZ text or NPY (float64)."""
    pts = validate_points(points)
    fmt = format_of("", format)
    if fmt == "npy":
        buffer = io.BytesIO()
        np.save(buffer, pts, allow_pickle=False)
        return buffer.getvalue()
    if fmt == "xyz":
        buffer = io.StringIO()
        np.savetxt(buffer, pts, fmt="%.9g")
        return buffer.getvalue().encode()
    if fmt == "ply":
        kind = "binary_little_endian" if binary else "ascii"
        header = (
            f"ply\nformat {kind} 1.0\nelement vertex {len(pts)}\n"
            "property double x\nproperty double y\nproperty double z\nend_header\n"
        ).encode()
        body = pts.astype("<f8").tobytes() if binary else _ascii_rows(pts)
        return header + body
    if fmt == "pcd":
        kind = "binary" if binary else "ascii"
        header = (
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
            "SIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA {kind}\n"
        ).encode()
        body = pts.astype("<f8").tobytes() if binary else _ascii_rows(pts)
        return header + body
    raise CloudFormatError(f"writing {fmt.upper()} is not supported; use ply, pcd, xyz or npy")


def encode_mesh(vertices, triangles) -> bytes:
    """A triangle mesh as binary little-endian PLY: ``element vertex`` (float x, y, z) and
    ``element face`` (``list uchar int vertex_indices``), what open3d, MeshLab and Blender read.

    ``vertices`` (V, 3) metres (written as float32), ``triangles`` (T, 3) indices into them.
    """
    verts = validate_points(np.asarray(vertices, dtype=np.float64).reshape(-1, 3), "mesh vertices", min_points=0)
    tris = np.asarray(triangles)
    if tris.size == 0:
        tris = np.zeros((0, 3), dtype=np.int64)
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.dtype.kind not in "iu":
        raise ValueError(f"mesh triangles must be an (T, 3) integer array, got shape {tris.shape} of {tris.dtype}")
    if len(tris) and (tris.min() < 0 or tris.max() >= len(verts)):
        raise ValueError(f"mesh triangles index vertices outside 0 .. {len(verts) - 1}")
    faces = np.empty(len(tris), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = tris
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(verts)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(tris)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    return header + verts.astype("<f4").tobytes() + faces.tobytes()


def _ascii_rows(points: np.ndarray) -> bytes:
    buffer = io.StringIO()
    np.savetxt(buffer, points, fmt="%.9g")
    return buffer.getvalue().encode()


# --- PLY ------------------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _split_header(data: bytes, terminator: bytes, what: str) -> tuple[list[str], bytes]:
    end = data.find(terminator)
    if end < 0:
        raise CloudFormatError(f"{what} header is not terminated (no {terminator.strip().decode()!r} line)")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[end + len(terminator):]
    return header, body


#: What a body that is not the format it claims looks like, by its first bytes.
_MAGICS = ((b"\x93NUMPY", "an NPY file"), (b"ply", "a PLY file"), (b"\x89PNG", "a PNG image"),
           (b"\x1f\x8b", "gzip data"), (b"PK\x03\x04", "a ZIP archive"))


def found_format(data: bytes) -> str:
    """What ``data`` looks like, for a message saying what was found instead of the format
    expected: a known format by its magic bytes, JSON or PCD text, else its first 16 bytes."""
    for magic, what in _MAGICS:
        if data.startswith(magic):
            return what
    if re.match(rb"\s*[\[{]", data):
        return "JSON text"
    if re.search(rb"^(# \.PCD|VERSION|FIELDS) ", data[:512], flags=re.MULTILINE):
        return "a PCD header"
    return f"{len(data)} bytes starting {data[:16]!r}"


def _parse_ply(data: bytes) -> np.ndarray:
    if not data.startswith(b"ply"):
        raise CloudFormatError(f"not a PLY file: expected a header starting 'ply', found {found_format(data)}")
    match = re.search(rb"end_header\r?\n", data)
    if match is None:
        raise CloudFormatError("PLY header is not terminated (no 'end_header' line)")
    header = data[: match.start()].decode("ascii", errors="replace").splitlines()
    body = data[match.end():]
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str, str | None]]]] = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            fmt = parts[1] if len(parts) > 1 else None
        elif parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise CloudFormatError(f"bad PLY element line {line!r}")
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise CloudFormatError("PLY property before any element")
            if parts[1] == "list":
                if len(parts) != 5:
                    raise CloudFormatError(f"bad PLY list property {line!r}")
                elements[-1][2].append((parts[4], parts[3], parts[2]))
            else:
                if len(parts) != 3 or parts[1] not in _PLY_TYPES:
                    raise CloudFormatError(f"bad PLY property {line!r}")
                elements[-1][2].append((parts[2], parts[1], None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudFormatError(f"unknown PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        # Vertices after other elements would need parsing lists; every writer puts them first.
        raise CloudFormatError("PLY file has no leading 'vertex' element")
    _, count, props = elements[0]
    names = [p[0] for p in props]
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise CloudFormatError(f"PLY vertex element has no '{axis}' property")
    if any(p[2] is not None for p in props):
        raise CloudFormatError("PLY vertex element with list properties is not supported")
    if fmt == "ascii":
        return _parse_ascii_table(body, count, len(props), names, "PLY")
    endian = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(name, endian + _PLY_TYPES[kind]) for name, kind, _ in props])
    needed = dtype.itemsize * count
    if len(body) < needed:
        raise CloudFormatError(
            f"PLY data truncated: header declares {count} vertices ({needed} bytes), "
            f"file holds {len(body)} bytes"
        )
    table = np.frombuffer(body, dtype=dtype, count=count)
    return np.column_stack([table["x"], table["y"], table["z"]]).astype(np.float64)


def _parse_ascii_table(body: bytes, count: int, width: int, names: list[str], what: str) -> np.ndarray:
    lines = body.decode("ascii", errors="replace").splitlines()
    rows = [line for line in lines[: count + 1] if line.strip()][:count]
    if len(rows) < count:
        raise CloudFormatError(f"{what} data truncated: header declares {count} points, found {len(rows)}")
    try:
        table = np.loadtxt(io.StringIO("\n".join(rows)), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise CloudFormatError(f"{what} ascii data is malformed: {exc}") from None
    if table.shape[1] < width:
        raise CloudFormatError(f"{what} ascii rows have {table.shape[1]} values, header declares {width}")
    idx = [names.index(axis) for axis in ("x", "y", "z")]
    return table[:, idx]


# --- PCD ------------------------------------------------------------------------------------

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _parse_pcd(data: bytes) -> np.ndarray:
    match = re.search(rb"^DATA[ \t]+(\w+)[ \t]*\r?\n", data, flags=re.MULTILINE)
    if match is None:
        raise CloudFormatError(f"not a PCD file: expected a header ending in a 'DATA' line, found {found_format(data)}")
    kind = match.group(1).decode()
    header: dict[str, list[str]] = {}
    for line in data[: match.start()].decode("ascii", errors="replace").splitlines():
        parts = line.split()
        if parts and not parts[0].startswith("#"):
            header[parts[0].upper()] = parts[1:]
    body = data[match.end():]
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        npoints = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(
            header.get("HEIGHT", ["1"])[0]
        )
    except (KeyError, ValueError, IndexError) as exc:
        raise CloudFormatError(f"PCD header is missing or has a bad field: {exc}") from None
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise CloudFormatError("PCD header FIELDS, SIZE, TYPE and COUNT differ in length")
    for axis in ("x", "y", "z"):
        if axis not in fields:
            raise CloudFormatError(f"PCD file has no '{axis}' field")
    columns: list[str] = []
    for name, count in zip(fields, counts):
        columns += [name] if count == 1 else [f"{name}_{i}" for i in range(count)]
    if kind == "ascii":
        return _parse_ascii_table(body, npoints, len(columns), columns, "PCD")
    if kind not in ("binary", "binary_compressed"):
        raise CloudFormatError(f"PCD DATA {kind!r} is not supported (use ascii, binary or binary_compressed)")
    try:
        dtype = np.dtype([
            (name, "<" + _PCD_TYPES[(t.upper(), s)], (c,) if c > 1 else ())
            for name, s, t, c in zip(fields, sizes, types, counts)
        ])
    except KeyError as exc:
        raise CloudFormatError(f"PCD field type {exc} is not supported") from None
    needed = dtype.itemsize * npoints
    if kind == "binary_compressed":
        return _pcd_compressed_xyz(body, dtype, npoints)
    if len(body) < needed:
        raise CloudFormatError(
            f"PCD data truncated: header declares {npoints} points ({needed} bytes), file holds {len(body)} bytes"
        )
    table = np.frombuffer(body, dtype=dtype, count=npoints)
    return np.column_stack([table["x"], table["y"], table["z"]]).astype(np.float64)


def _pcd_compressed_xyz(body: bytes, dtype: np.dtype, npoints: int) -> np.ndarray:
    """PCL's ``binary_compressed``: two uint32 sizes, then LZF of the fields stored one after another."""
    if len(body) < 8:
        raise CloudFormatError("PCD binary_compressed data truncated (no size words)")
    compressed, raw = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
    if raw != dtype.itemsize * npoints:
        raise CloudFormatError(
            f"PCD binary_compressed holds {raw} bytes uncompressed, header declares {dtype.itemsize * npoints}"
        )
    if len(body) < 8 + compressed:
        raise CloudFormatError(f"PCD binary_compressed data truncated: {compressed} bytes declared, {len(body) - 8} present")
    data = lzf_decompress(body[8: 8 + compressed], raw)
    columns, offset = {}, 0
    for name in dtype.names:
        field = dtype.fields[name][0]
        size = field.itemsize * npoints
        columns[name] = np.frombuffer(data[offset: offset + size], dtype=field.base, count=npoints * max(1, field.itemsize // field.base.itemsize))
        offset += size
    return np.column_stack([columns["x"], columns["y"], columns["z"]]).astype(np.float64)


def lzf_decompress(data: bytes, expected: int) -> bytes:
    """Decompress LZF (the format of PCL's compressed PCD) to exactly ``expected`` bytes."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            end = i + ctrl + 1
            if end > n:
                raise CloudFormatError("PCD compressed data is corrupt (literal run past the end)")
            out += data[i:end]
            i = end
            continue
        length = ctrl >> 5
        if length == 7:
            if i >= n:
                raise CloudFormatError("PCD compressed data is corrupt (truncated back-reference)")
            length += data[i]
            i += 1
        if i >= n:
            raise CloudFormatError("PCD compressed data is corrupt (truncated back-reference)")
        ref = len(out) - ((ctrl & 0x1F) << 8) - data[i] - 1
        i += 1
        if ref < 0:
            raise CloudFormatError("PCD compressed data is corrupt (back-reference before the start)")
        for k in range(length + 2):  # may overlap itself, so byte by byte
            out.append(out[ref + k])
    if len(out) != expected:
        raise CloudFormatError(f"PCD compressed data decompresses to {len(out)} bytes, {expected} expected")
    return bytes(out)


# --- XYZ / NPY / phenotrack3d -----------------------------------------------------------------

def _parse_xyz(data: bytes) -> np.ndarray:
    text = data.decode("ascii", errors="replace")
    rows = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise CloudFormatError("XYZ data has no point rows")
    try:
        table = np.loadtxt(io.StringIO("\n".join(r.replace(",", " ") for r in rows)), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise CloudFormatError(f"XYZ data is malformed (each row: x y z [extra columns]): {exc}") from None
    if table.shape[1] < 3:
        raise CloudFormatError(f"XYZ rows need at least 3 columns, found {table.shape[1]}")
    return table[:, :3]


def _parse_npy(data: bytes) -> np.ndarray:
    if not data.startswith(b"\x93NUMPY"):
        raise CloudFormatError(f"not an NPY file: expected the magic bytes b'\\x93NUMPY', found {found_format(data)}")
    _check_npy_header(data)
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise CloudFormatError(f"NPY data is unreadable: {exc}") from None
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        raise CloudFormatError("NPY data must hold a numeric (N, 3) array")
    if array.ndim != 2 or array.shape[1] != 3:
        raise CloudFormatError(f"NPY array must have shape (N, 3), got {array.shape}")
    return array.astype(np.float64)


def _check_npy_header(data: bytes) -> None:
    """Refuse an NPY header that is unreadable, holds no numbers (object arrays would need
    pickle) or promises more data than ``data`` holds, before any array is allocated."""
    buffer = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(buffer)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(buffer)
    except (ValueError, OSError, EOFError) as exc:
        raise CloudFormatError(f"NPY header is unreadable: {exc}") from None
    if dtype.kind not in "fiu":
        raise CloudFormatError(f"NPY array of dtype {dtype.str!r} is not a cloud: expected numbers, an (N, 3) "
                               "float or integer array")
    needed = math.prod(shape) * dtype.itemsize  # Python integers: a hostile shape cannot overflow
    have = len(data) - buffer.tell()
    if have < needed:
        raise CloudFormatError(f"NPY data is truncated: its header promises shape {tuple(shape)} of {dtype.str} "
                               f"({needed} bytes), the file holds {have}")


def _parse_gz(data: bytes) -> np.ndarray:
    """phenotrack3d: gzip JSON ``{"voxels_size", "voxel_organs": [{"voxel_segments": [...]}]}``."""
    try:
        document = json.loads(gzip.decompress(data))
    except (OSError, EOFError, ValueError) as exc:
        raise CloudFormatError(f"phenotrack3d file is not valid gzip JSON: {exc}") from None
    try:
        chunks = [
            np.asarray(segment["voxels_position"], dtype=np.float64).reshape(-1, 3)
            for organ in document["voxel_organs"]
            for segment in organ["voxel_segments"]
            if len(segment["voxels_position"])
        ]
    except (KeyError, TypeError, ValueError) as exc:
        raise CloudFormatError(f"phenotrack3d JSON lacks voxel_organs/voxel_segments/voxels_position: {exc}") from None
    if not chunks:
        raise CloudFormatError("phenotrack3d file holds no voxels")
    return np.concatenate(chunks)
