"""Point-cloud readers and writers: PLY, PCD, XYZ/TXT, NPY and phenotrack3d voxel files.

Every reader returns an ``(N, 3)`` ``float64`` array of x, y, z in the file's own units (the
plant data of this project comes in millimetres or metres; see :mod:`tpvp.data.series` for the
normalisation). Extra per-point columns (normals, colours, labels) are read past and dropped.

PLY (ascii, binary little- or big-endian) is read with plyfile, PCD (ascii, binary and PCL's
LZF ``binary_compressed``) with pypcd4; around them this module checks what the libraries take on
trust. A reader never returns a partial cloud: a truncated or malformed file raises
:class:`~tpvp.errors.CloudFormatError` (a :class:`ValueError`) that names the problem, and so do
NaN/Inf coordinates and empty clouds; sizes a header declares are checked against the data before
anything of that size is allocated.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import os
import re
import struct
from pathlib import Path
from typing import Mapping

import numpy as np
import plyfile

# pypcd4 is imported where a PCD is read or written: it builds pydantic models as it loads (70 ms),
# and most importers of this module only want validate_points.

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
        return _encode_ply(pts, binary)
    if fmt == "pcd":
        return _encode_pcd(pts, binary)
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


def _encode_ply(points: np.ndarray, binary: bool) -> bytes:
    """PLY of double x, y, z; the ascii rows as :func:`_ascii_rows` writes them (plyfile writes a
    row at a time, 17 times slower)."""
    table = points.view([("x", "f8"), ("y", "f8"), ("z", "f8")]).reshape(-1)
    ply = plyfile.PlyData([plyfile.PlyElement.describe(table, "vertex")], text=not binary, byte_order="<")
    if not binary:
        return (ply.header + "\n").encode() + _ascii_rows(points)
    buffer = io.BytesIO()
    ply.write(buffer)
    return buffer.getvalue()


def _encode_pcd(points: np.ndarray, binary: bool) -> bytes:
    """PCD of double x, y, z; the ascii rows as :func:`_ascii_rows` writes them (pypcd4 writes
    fixed ``%.10f``, ten decimals whatever the magnitude, and twice as slowly)."""
    import pypcd4

    cloud = pypcd4.PointCloud.from_points(points, ("x", "y", "z"), (np.float64,) * 3)
    if not binary:
        return cloud.metadata.compose_header(pypcd4.Encoding.ASCII).encode() + _ascii_rows(points)
    buffer = io.BytesIO()
    cloud.save(buffer, encoding=pypcd4.Encoding.BINARY)
    return buffer.getvalue()


def _ascii_rows(points: np.ndarray) -> bytes:
    """One line per point, nine significant digits (what the readers get back to 1e-9)."""
    buffer = io.StringIO()
    np.savetxt(buffer, points, fmt="%.9g")
    return buffer.getvalue().encode()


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


def _line_count(body: bytes) -> int:
    """Lines in ``body`` at most (LF, CR or CRLF endings): a bound on the rows a text body holds."""
    return max(body.count(b"\n"), body.count(b"\r")) + 1


def _truncated(what: str, count: int, found: int) -> CloudFormatError:
    return CloudFormatError(f"{what} data truncated: header declares {count} points, found {found}")


# --- PLY (plyfile) ----------------------------------------------------------------------------

def _parse_ply(data: bytes) -> np.ndarray:
    if not data.startswith(b"ply"):
        raise CloudFormatError(f"not a PLY file: expected a header starting 'ply', found {found_format(data)}")
    end = re.search(rb"end_header\r?\n", data)
    if end is None:
        raise CloudFormatError("PLY header is not terminated (no 'end_header' line)")
    header = _ply_header(data[: end.end()])
    vertex = _ply_vertex(header)
    body = data[end.end():]
    table = _ply_ascii_rows(header, vertex, body) if header.text else _ply_binary_rows(header, vertex, body)
    return np.column_stack([table["x"], table["y"], table["z"]]).astype(np.float64)


def _ply_binary_rows(header: plyfile.PlyData, vertex: plyfile.PlyElement, body: bytes) -> np.ndarray:
    """The vertex rows of a binary body, as plyfile reads a file it can memory-map: a view of
    the bytes as the element's row type. (Given bytes, PlyData.read reads a value at a time, 190
    times slower.)"""
    dtype = vertex.dtype(header.byte_order)
    if len(body) < (needed := vertex.count * dtype.itemsize):
        raise CloudFormatError(
            f"PLY data truncated: header declares {vertex.count} vertices ({needed} bytes), "
            f"file holds {len(body)} bytes"
        )
    return np.frombuffer(body, dtype=dtype, count=vertex.count)


def _ply_ascii_rows(header: plyfile.PlyData, vertex: plyfile.PlyElement, body: bytes) -> Mapping[str, np.ndarray]:
    """The vertex rows of an ascii body: numpy's text reader (C) for well-formed rows of the
    vertex's scalar properties, else plyfile (a row at a time in Python, three times slower on a
    261k-point scan), which also names what is wrong with a malformed body."""
    # plyfile allocates the declared rows before it reads any: a hostile count stops here.
    if vertex.count > (lines := _line_count(body)):
        raise _truncated("PLY", vertex.count, lines)
    names = [prop.name for prop in vertex.properties]
    try:
        rows = np.loadtxt(io.BytesIO(body), dtype=np.float64, max_rows=vertex.count, ndmin=2, comments=None)
    except ValueError:
        rows = None
    if rows is not None and rows.shape == (vertex.count, len(names)):
        return {axis: rows[:, names.index(axis)] for axis in ("x", "y", "z")}
    return _ply_ascii_rows_plyfile(header, vertex, body)


def _ply_ascii_rows_plyfile(header: plyfile.PlyData, vertex: plyfile.PlyElement, body: bytes) -> np.ndarray:
    """The vertex rows of an ascii body, read by plyfile."""
    # PlyData.read reads every element (faces too, a row at a time); a header naming the
    # vertices alone makes it stop after them.
    header.elements = [vertex]
    try:
        return plyfile.PlyData.read(io.BytesIO(header.header.encode("ascii") + b"\n" + body))["vertex"].data
    except plyfile.PlyElementParseError as exc:
        if exc.message == "early end-of-file":
            raise _truncated("PLY", vertex.count, exc.row or 0) from None
        raise CloudFormatError(f"PLY ascii data is malformed: {exc}") from None
    except UnicodeDecodeError:
        raise CloudFormatError("PLY ascii data is malformed: it is not ASCII text") from None


def _ply_header(head: bytes) -> plyfile.PlyData:
    """The header of a PLY file (``head`` ends with its ``end_header`` line) as a PlyData of
    empty elements. plyfile has no public call that reads only the header; ``_parse_header`` is
    the one PlyData.read uses for it, and what plyfile's author points to for this."""
    try:
        return plyfile.PlyData._parse_header(io.BytesIO(head))
    except plyfile.PlyHeaderParseError as exc:
        raise CloudFormatError(f"bad PLY header: {exc}") from None
    except UnicodeDecodeError:
        raise CloudFormatError("bad PLY header: it is not ASCII text") from None
    except ValueError as exc:  # a repeated element or property name
        raise CloudFormatError(f"bad PLY header: {exc}") from None


def _ply_vertex(header: plyfile.PlyData) -> plyfile.PlyElement:
    """The leading ``vertex`` element, with x, y and z and no list property."""
    if not header.elements or header.elements[0].name != "vertex":
        # Vertices after other elements would mean reading those first; every writer puts them first.
        raise CloudFormatError("PLY file has no leading 'vertex' element")
    vertex = header.elements[0]
    names = [prop.name for prop in vertex.properties]
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise CloudFormatError(f"PLY vertex element has no '{axis}' property")
    if any(isinstance(prop, plyfile.PlyListProperty) for prop in vertex.properties):
        raise CloudFormatError("PLY vertex element with list properties is not supported")
    return vertex


# --- PCD (pypcd4) -----------------------------------------------------------------------------

#: The DATA encodings PCL writes.
_PCD_KINDS = ("ascii", "binary", "binary_compressed")
#: The most output bytes one input byte of LZF yields: a 3-byte back-reference copies 264 bytes.
_LZF_MAX_RATIO = 88


def _parse_pcd(data: bytes) -> np.ndarray:
    match = re.search(rb"^DATA[ \t]+(\w+)[ \t]*\r?\n", data, flags=re.MULTILINE)
    if match is None:
        raise CloudFormatError(f"not a PCD file: expected a header ending in a 'DATA' line, found {found_format(data)}")
    kind = match.group(1).decode()
    if kind not in _PCD_KINDS:
        raise CloudFormatError(f"PCD DATA {kind!r} is not supported (use ascii, binary or binary_compressed)")
    metadata = _pcd_metadata(data[: match.end()])
    body = data[match.end():]
    dtype = _pcd_dtype(metadata)
    if kind == "binary_compressed":
        _check_pcd_compressed(body, dtype.itemsize * metadata.points)
    elif kind == "binary" and len(body) < (needed := dtype.itemsize * metadata.points):
        raise CloudFormatError(
            f"PCD data truncated: header declares {metadata.points} points ({needed} bytes), "
            f"file holds {len(body)} bytes"
        )
    import pypcd4

    # pypcd4 reads the header again from the stream: the one it writes holds what was checked.
    stream = io.BytesIO(metadata.compose_header().encode() + body)
    try:
        table = np.atleast_1d(pypcd4.PointCloud.from_fileobj(stream).pc_data)
    except (ValueError, TypeError, RuntimeError) as exc:  # numpy's and lzf's refusals of the rows
        raise CloudFormatError(f"PCD {kind} data is malformed: {exc}") from None
    if len(table) < metadata.points:
        raise _truncated("PCD", metadata.points, len(table))
    table = table[: metadata.points]
    return np.column_stack([table["x"], table["y"], table["z"]]).astype(np.float64)


def _pcd_metadata(head: bytes):
    """pypcd4's reading of a PCD header (``head`` ends with its DATA line), checked."""
    import pypcd4

    try:
        lines = [line.strip() for line in head.decode("utf-8").split("\n")]
    except UnicodeDecodeError:
        raise CloudFormatError("PCD header is not UTF-8 text") from None
    # pypcd4 takes VERSION 0.7 alone; the other versions lay the data out alike, so it is left out.
    lines = [line for line in lines if line and not line.startswith("#") and line.split()[0].upper() != "VERSION"]
    try:
        metadata = pypcd4.MetaData.parse_header(_pcd_defaults(lines) + lines)
    except ValueError as exc:
        errors = getattr(exc, "errors", None)  # pydantic's ValidationError, a ValueError
        bad = "; ".join(f"{_pcd_line(e['loc'])}: {e['msg']}" for e in errors()) if errors else exc
        raise CloudFormatError(f"PCD header is missing or has a bad field: {bad}") from None
    if not (len(metadata.fields) == len(metadata.size) == len(metadata.type) == len(metadata.count)):
        raise CloudFormatError("PCD header FIELDS, SIZE, TYPE and COUNT differ in length")
    for axis in ("x", "y", "z"):
        if axis not in metadata.fields:
            raise CloudFormatError(f"PCD file has no '{axis}' field")
    return metadata


def _pcd_line(loc: tuple) -> str:
    """The header line (and value) of a pydantic error location: ``('type', 0)`` -> ``TYPE[0]``."""
    return str(loc[0]).upper() + "".join(f"[{part}]" for part in loc[1:])


def _pcd_defaults(lines: list[str]) -> list[str]:
    """Header lines for what a header may leave out and pypcd4 requires: COUNT (1 per field),
    WIDTH (the POINTS) and POINTS (WIDTH x HEIGHT). They go before the file's own lines, which
    pypcd4 reads later and so keeps."""
    words = {parts[0].upper(): parts[1:] for parts in map(str.split, lines)}
    defaults = [f"COUNT {' '.join(['1'] * len(words['FIELDS']))}"] if words.get("FIELDS") else []
    if words.get("POINTS"):
        defaults.append(f"WIDTH {words['POINTS'][0]}")
    width, height = (words.get("WIDTH") or ["?"])[0], (words.get("HEIGHT") or ["1"])[0]
    if width.isdigit() and height.isdigit():
        defaults.append(f"POINTS {int(width) * int(height)}")
    return defaults


def _pcd_dtype(metadata) -> np.dtype:
    try:
        return metadata.build_dtype()
    except KeyError as exc:
        raise CloudFormatError(f"PCD field type {exc} is not supported") from None


def _check_pcd_compressed(body: bytes, expected: int) -> None:
    """PCL's ``binary_compressed``: two uint32 sizes, then LZF of the fields one after another.
    The sizes are checked before lzf allocates the uncompressed size."""
    if len(body) < 8:
        raise CloudFormatError("PCD binary_compressed data truncated (no size words)")
    compressed, raw = struct.unpack("<II", body[:8])
    if raw != expected:
        raise CloudFormatError(f"PCD binary_compressed holds {raw} bytes uncompressed, header declares {expected}")
    if len(body) < 8 + compressed:
        raise CloudFormatError(f"PCD binary_compressed data truncated: {compressed} bytes declared, {len(body) - 8} present")
    if raw > _LZF_MAX_RATIO * compressed:
        raise CloudFormatError(f"PCD binary_compressed data is corrupt: {compressed} bytes of LZF cannot "
                               f"hold {raw} bytes")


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
