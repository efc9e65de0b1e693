"""Point-cloud readers: round trips, real files, and every kind of bad input."""

import gzip
import io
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


def _compressed_pcd(points: int, stream: bytes, raw: int | None = None) -> bytes:
    """A float32 x y z binary_compressed PCD of ``points`` points whose LZF data is ``stream``."""
    header = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {points}\nHEIGHT 1\n"
              f"POINTS {points}\nDATA binary_compressed\n").encode()
    return header + np.array([len(stream), 12 * points if raw is None else raw], dtype="<u4").tobytes() + stream


def test_pcd_lzf_back_references():
    # x as a literal run, then a back-reference of 8 bytes at distance 4 copies it into y and z
    x = np.float32(1.5).tobytes()
    np.testing.assert_array_equal(parse_cloud(_compressed_pcd(1, bytes([3]) + x + bytes([6 << 5, 3])), "pcd"),
                                  [[1.5, 1.5, 1.5]])
    with pytest.raises(CloudFormatError, match="^PCD binary_compressed data is malformed: "):
        parse_cloud(_compressed_pcd(1, bytes([1 << 5, 9])), "pcd")  # a back-reference before the start


def _pypcd4(points, encoding) -> bytes:
    import pypcd4

    buffer = io.BytesIO()
    pypcd4.PointCloud.from_xyz_points(np.asarray(points, dtype=np.float32)).save(buffer, encoding=encoding)
    return buffer.getvalue()


def test_pcd_written_by_pypcd4_every_encoding():
    import pypcd4

    pts = np.repeat(POINTS[:40], 5, axis=0).astype(np.float32)  # repeats: LZF back-references
    for encoding in (pypcd4.Encoding.ASCII, pypcd4.Encoding.BINARY, pypcd4.Encoding.BINARY_COMPRESSED):
        np.testing.assert_allclose(parse_cloud(_pypcd4(pts, encoding), "pcd"), pts, rtol=1e-6, atol=1e-9)


def test_truncated_or_corrupt_binary_compressed_pcd_is_refused_with_what_is_wrong():
    import pypcd4

    data = _pypcd4(np.repeat(POINTS[:40], 5, axis=0), pypcd4.Encoding.BINARY_COMPRESSED)
    with pytest.raises(CloudFormatError, match=r"^PCD binary_compressed data truncated: \d+ bytes declared, "):
        parse_cloud(data[:-10], "pcd")
    with pytest.raises(CloudFormatError, match=r"^PCD binary_compressed data truncated \(no size words\)$"):
        parse_cloud(data[: data.index(b"DATA binary_compressed\n") + 27], "pcd")
    with pytest.raises(CloudFormatError, match="^PCD binary_compressed holds 2400 bytes uncompressed, header "
                                               "declares 12000$"):
        parse_cloud(data.replace(b"POINTS 200", b"POINTS 1000"), "pcd")
    # sizes no LZF stream reaches are refused before anything of that size is allocated
    with pytest.raises(CloudFormatError, match="^PCD binary_compressed data is corrupt: 10 bytes of LZF cannot "
                                               "hold 1200000000 bytes$"):
        parse_cloud(_compressed_pcd(100_000_000, b"\0" * 10), "pcd")


def test_pcd_header_may_leave_out_count_width_points_and_any_version():
    rows = b"DATA ascii\n1 2 3\n4 5 6\n"
    for header in (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\n",
                   b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 2\n",
                   b"VERSION 0.6\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nPOINTS 2\n"):
        np.testing.assert_array_equal(parse_cloud(header + rows, "pcd"), [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize("header, message", [
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F Q F\nCOUNT 1 1 1\nPOINTS 1\n",
     r"^PCD header is missing or has a bad field: TYPE\[1\]: Input should be 'F', 'U' or 'I'$"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n",
     "^PCD header is missing or has a bad field: POINTS: Field required; WIDTH: Field required$"),
    (b"FIELDS x y z\nSIZE 4 2 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\n", r"^PCD field type \('F', 2\) is not supported$"),
    (b"FIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\n", "^PCD file has no 'z' field$"),
    (b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\n",
     "^PCD header FIELDS, SIZE, TYPE and COUNT differ in length$"),
])
def test_pcd_header_problems_are_named(header, message):
    with pytest.raises(CloudFormatError, match=message):
        parse_cloud(header + b"DATA ascii\n1 2 3\n", "pcd")


def test_ascii_rows_fewer_than_declared_are_refused_without_allocating_the_declared_count():
    ply = (b"ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\n"
           b"property float z\nend_header\n0 0 0\n")
    with pytest.raises(CloudFormatError, match="^PLY data truncated: header declares 1000000000000 points, found 2$"):
        parse_cloud(ply, "ply")
    pcd = (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10000000\nPOINTS 10000000\n"
           b"DATA ascii\n" + b"0 0 0\n" * 10)
    with pytest.raises(CloudFormatError, match="^PCD data truncated: header declares 10000000 points, found 10$"):
        parse_cloud(pcd, "pcd")


def _ply_ascii(rows: bytes, count: int) -> bytes:
    return (f"ply\nformat ascii 1.0\nelement vertex {count}\nproperty float x\nproperty float y\n"
            f"property float z\nend_header\n").encode() + rows


def test_ply_with_nan_or_inf_is_refused():
    with pytest.raises(CloudFormatError, match=r"^PLY cloud has 1 point\(s\) with NaN or Inf coordinates$"):
        parse_cloud(_ply_ascii(b"0 0 0\nnan 0 0\n0 1e-3 0\n", 3), "ply")
    binary = bytearray(encode_cloud(np.zeros((3, 3)), "ply"))
    binary[-8:] = np.array([np.inf]).tobytes()
    with pytest.raises(CloudFormatError, match=r"^PLY cloud has 1 point\(s\) with NaN or Inf coordinates$"):
        parse_cloud(bytes(binary), "ply")


@pytest.mark.parametrize("data, message", [
    (_ply_ascii(b"1 2 3 4\n", 1), "^PLY ascii data is malformed: element 'vertex': row 0: expected end-of-line$"),
    (_ply_ascii(b"1 2 x\n", 1), "^PLY ascii data is malformed: element 'vertex': row 0: property 'z': malformed input$"),
    (_ply_ascii(b"1 2 \xff\n", 1), "^PLY ascii data is malformed: it is not ASCII text$"),
    (b"ply\nformat ascii 2.0\nelement vertex 1\nproperty float x\nend_header\n", "^bad PLY header: line 2: "),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n",
     "^bad PLY header: two properties with same name$"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     b"property list uchar int n\nend_header\n1 2 3 0\n", "^PLY vertex element with list properties is not supported$"),
    (b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nelement vertex 1\n"
     b"property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n", "^PLY file has no leading 'vertex' element$"),
])
def test_ply_problems_are_named(data, message):
    with pytest.raises(CloudFormatError, match=message):
        parse_cloud(data, "ply")


def test_mesh_ply_reads_as_its_vertices_whatever_follows_them():
    from tpvp.data.readers import encode_mesh

    mesh = encode_mesh(POINTS[:10], [[0, 1, 2], [2, 3, 4]])
    np.testing.assert_allclose(parse_cloud(mesh, "ply"), POINTS[:10], rtol=1e-6)
    np.testing.assert_allclose(parse_cloud(mesh[:-5], "ply"), POINTS[:10], rtol=1e-6)  # faces are not read


def test_crlf_headers():
    ply = (b"ply\r\nformat binary_little_endian 1.0\r\nelement vertex 1\r\nproperty float x\r\nproperty float y\r\n"
           b"property float z\r\nend_header\r\n" + np.arange(3, dtype="<f4").tobytes())
    np.testing.assert_array_equal(parse_cloud(ply, "ply"), [[0, 1, 2]])
    pcd = b"VERSION 0.7\r\nFIELDS x y z\r\nSIZE 4 4 4\r\nTYPE F F F\r\nCOUNT 1 1 1\r\nPOINTS 1\r\nDATA ascii\r\n1 2 3\r\n"
    np.testing.assert_array_equal(parse_cloud(pcd, "pcd"), [[1, 2, 3]])


@pytest.mark.parametrize("binary", [True, False])
def test_written_files_are_what_plyfile_and_pypcd4_read(binary):
    import plyfile
    import pypcd4

    vertex = plyfile.PlyData.read(io.BytesIO(encode_cloud(POINTS, "ply", binary=binary)))["vertex"]
    np.testing.assert_allclose(np.column_stack([vertex["x"], vertex["y"], vertex["z"]]), POINTS, rtol=1e-8)
    cloud = pypcd4.PointCloud.from_fileobj(io.BytesIO(encode_cloud(POINTS, "pcd", binary=binary)))
    np.testing.assert_allclose(cloud.numpy(("x", "y", "z")), POINTS, rtol=1e-8)


def _npy(array) -> bytes:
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


def test_ascii_ply_rows_keep_every_written_digit_and_malformed_rows_are_named():
    head = (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
            b"property uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    rows = b"0.1234567891 2 3 255\n4 5 6.000000001 0\n3 0 1 1\n"
    np.testing.assert_array_equal(parse_cloud(head + rows, "ply"), [[0.1234567891, 2, 3], [4, 5, 6.000000001]])
    with pytest.raises(CloudFormatError, match="PLY ascii data is malformed"):
        parse_cloud(head + b"0.1 2 three 255\n4 5 6 0\n3 0 1 1\n", "ply")
