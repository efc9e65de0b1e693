"""Point-cloud readers: round trips, real files, and every kind of bad input."""

import gzip
import json

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud, parse_cloud, read_cloud, validate_points, write_cloud
from tpvp.errors import CloudFormatError

RNG = np.random.default_rng(42)
POINTS = RNG.normal(size=(257, 3))


@pytest.mark.parametrize("fmt,binary", [("ply", True), ("ply", False), ("pcd", True), ("pcd", False),
                                        ("xyz", False), ("npy", True)])
def test_round_trip_every_format(tmp_path, fmt, binary):
    path = tmp_path / f"cloud.{fmt}"
    write_cloud(path, POINTS, binary=binary)
    back = read_cloud(path)
    assert back.dtype == np.float64 and back.shape == POINTS.shape
    np.testing.assert_allclose(back, POINTS, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(parse_cloud(encode_cloud(POINTS, fmt, binary=binary), fmt), back)


def test_ply_float32_with_extra_properties_big_endian():
    dtype = np.dtype([("x", ">f4"), ("nx", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", "u1")])
    table = np.zeros(5, dtype=dtype)
    table["x"], table["y"], table["z"] = POINTS[:5].T
    header = (b"ply\nformat binary_big_endian 1.0\ncomment x\nelement vertex 5\nproperty float x\n"
              b"property float nx\nproperty float y\nproperty float z\nproperty uchar red\n"
              b"element face 0\nproperty list uchar int vertex_indices\nend_header\n")
    out = parse_cloud(header + table.tobytes(), "ply")
    np.testing.assert_allclose(out, POINTS[:5], rtol=1e-6)


def test_pcd_with_rgb_and_count_fields():
    header = (b"VERSION 0.7\nFIELDS x y z rgb normal\nSIZE 4 4 4 4 4\nTYPE F F F U F\nCOUNT 1 1 1 1 3\n"
              b"WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n")
    out = parse_cloud(header + b"1 2 3 0 0 0 1\n4 5 6 0 0 0 1\n", "pcd")
    np.testing.assert_array_equal(out, [[1, 2, 3], [4, 5, 6]])


def test_xyz_with_extra_columns_and_comments():
    out = parse_cloud(b"# header\n1 2 3 0.5 7\n4 5 6 0.1 8\n\n", "xyz")
    np.testing.assert_array_equal(out, [[1, 2, 3], [4, 5, 6]])


def test_phenotrack3d_gzip_json():
    doc = {"voxels_size": 4, "voxel_organs": [
        {"label": "stem", "voxel_segments": [{"polyline": [], "voxels_position": [[0, 0, 0], [4, 0, 0]]}]},
        {"label": "leaf", "voxel_segments": [{"polyline": [], "voxels_position": [[0, 4, 8]]}]},
    ]}
    out = parse_cloud(gzip.compress(json.dumps(doc).encode()), "gz")
    np.testing.assert_array_equal(out, [[0, 0, 0], [4, 0, 0], [0, 4, 8]])


def test_real_shared_files_load(shared_plants):
    ply = read_cloud(shared_plants / "prbonn_4d_tomato" / "03-08.ply")
    xyz = read_cloud(shared_plants / "prbonn_4d_tomato" / "03-05.xyz")
    gz = read_cloud(shared_plants / "phenotrack3d_maize_2022" / "1643787738.gz")
    seedling = read_cloud(shared_plants / "tomatopgt" / "BFS_R_05082025.ply")
    assert ply.shape == (179757, 3) and xyz.shape == (24795, 3) and len(gz) > 10 and len(seedling) == 28961


@pytest.mark.parametrize("data,fmt,message", [
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\0" * 40, "ply", "truncated"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 3\n4 5 6\n", "ply", "truncated"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n", "ply", "'y'"),
    (b"ply\nformat binary_little_endian 1.0\n", "ply", "not terminated"),
    (b"hello", "ply", r"^not a PLY file: expected a header starting 'ply', found 5 bytes starting b'hello'$"),
    (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 5\nDATA binary\n" + b"\0" * 12,
     "pcd", "truncated"),
    (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\nDATA binary_compressed\n",
     "pcd", "truncated"),
    (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\nDATA lzma\n",
     "pcd", "not supported"),
    (b"1 2\n3 4\n", "xyz", "at least 3 columns"),
    (b"1 2 nan\n", "xyz", "NaN"),
    (b"1 2 inf\n", "xyz", "NaN or Inf"),
    (b"\x93NUMPY garbage", "npy", "unreadable"),
    (b"not gzip", "gz", "gzip"),
    (b"", "npy", "empty"),
])
def test_bad_input_names_the_problem(data, fmt, message):
    with pytest.raises(CloudFormatError, match=message):
        parse_cloud(data, fmt)


def test_unknown_format_and_missing_file(tmp_path):
    with pytest.raises(CloudFormatError, match="suffix"):
        read_cloud(tmp_path / "cloud.obj")
    with pytest.raises(CloudFormatError, match="unknown point-cloud format"):
        parse_cloud(b"x", "las")
    with pytest.raises(CloudFormatError, match="cannot read"):
        read_cloud(tmp_path / "missing.ply")


def test_npy_wrong_shape_and_empty():
    with pytest.raises(CloudFormatError, match=r"shape \(N, 3\)"):
        parse_cloud(encode_npy(np.zeros((4, 2))), "npy")
    with pytest.raises(CloudFormatError, match="empty"):
        parse_cloud(encode_npy(np.zeros((0, 3))), "npy")


def encode_npy(array):
    import io

    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def test_validate_points_messages():
    with pytest.raises(ValueError, match=r"prior must have shape \(N, 3\)"):
        validate_points(np.zeros((3, 4)), "prior")
    with pytest.raises(ValueError, match="prior has 1 point"):
        validate_points(np.zeros((1, 3)), "prior", min_points=5)
    with pytest.raises(ValueError, match="NaN or Inf"):
        validate_points([[0, 0, np.nan]], "prior")


def test_write_is_atomic_and_leaves_no_temp(tmp_path):
    path = tmp_path / "a.ply"
    write_cloud(path, POINTS)
    with pytest.raises(ValueError):
        write_cloud(path, np.full((2, 3), np.nan))
    np.testing.assert_allclose(read_cloud(path), POINTS)
    assert [p.name for p in tmp_path.iterdir()] == ["a.ply"]


def _lzf_literals(raw: bytes) -> bytes:
    """A valid LZF stream of literal runs only (enough to build test files)."""
    out = bytearray()
    for i in range(0, len(raw), 32):
        chunk = raw[i:i + 32]
        out += bytes([len(chunk) - 1]) + chunk
    return bytes(out)


def test_pcd_binary_compressed():
    pts = POINTS[:20].astype("<f4")
    raw = b"".join(np.ascontiguousarray(pts[:, k]).tobytes() for k in range(3))  # field after field
    comp = _lzf_literals(raw)
    header = (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 20\nHEIGHT 1\n"
              b"POINTS 20\nDATA binary_compressed\n")
    body = np.array([len(comp), len(raw)], dtype="<u4").tobytes() + comp
    np.testing.assert_allclose(parse_cloud(header + body, "pcd"), pts, rtol=1e-7)
    with pytest.raises(CloudFormatError, match="truncated"):
        parse_cloud(header + body[:-5], "pcd")


def test_lzf_back_references():
    from tpvp.data.readers import lzf_decompress

    # "abc" literal, then a back-reference of length 5 at distance 3 -> "abcabcab"
    stream = bytes([2]) + b"abc" + bytes([(3 << 5) | 0, 2])
    assert lzf_decompress(stream, 8) == b"abcabcab"
    with pytest.raises(CloudFormatError, match="before the start"):
        lzf_decompress(bytes([(1 << 5), 9]), 3)


def _npy(array) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=True)
    return buffer.getvalue()


@pytest.mark.parametrize("data, fmt, message", [
    (np.random.default_rng(3).bytes(1 << 20), "npy", r"^not an NPY file: expected the magic bytes b'\\x93NUMPY', "
     r"found 1048576 bytes starting b'"),
    (b'{"points": [[0, 0, 0]]}', "npy", "^not an NPY file: .*, found JSON text$"),
    (np.random.default_rng(4).bytes(4096), "ply", "^not a PLY file: expected a header starting 'ply', found 4096 bytes"),
    (np.random.default_rng(5).bytes(4096), "pcd", "^not a PCD file: expected a header ending in a 'DATA' line, found 4096 bytes"),
    (_npy(np.zeros((4, 3))), "ply", "^not a PLY file: .*, found an NPY file$"),
    (_npy(np.zeros((4, 3))), "pcd", "^not a PCD file: .*, found an NPY file$"),
    (encode_cloud(np.zeros((4, 3)), "ply"), "npy", "^not an NPY file: .*, found a PLY file$"),
    (_npy(np.array([None, 1], dtype=object)), "npy", r"^NPY array of dtype '\|O' is not a cloud: expected numbers"),
    (_npy(np.zeros((100, 3)))[:-8], "npy", r"^NPY data is truncated: its header promises shape \(100, 3\) of <f8 "
     r"\(2400 bytes\), the file holds 2392$"),
])
def test_a_body_that_is_not_its_format_says_what_was_expected_and_what_was_found(data, fmt, message):
    with pytest.raises(CloudFormatError, match=message) as info:
        parse_cloud(data, fmt)
    assert "allow_pickle" not in str(info.value) and "pickle" not in str(info.value)
