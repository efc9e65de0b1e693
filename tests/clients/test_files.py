"""PLY/PCD file helpers of the SDK (round trips through tpvp.data.readers) and the wire form."""

import numpy as np
import pytest

import tpvp_client as tc
from tpvp_client.files import decode_points, encode_points


@pytest.mark.parametrize("name,binary", [("c.ply", True), ("c.ply", False), ("c.pcd", True), ("c.pcd", False),
                                         ("c.npy", True), ("c.xyz", False)])
def test_round_trip(tmp_path, name, binary):
    pts = np.random.default_rng(3).uniform(-0.1, 0.1, size=(257, 3))
    tc.write_cloud(tmp_path / name, pts, binary=binary)
    back = tc.read_cloud(tmp_path / name)
    # ascii files keep 9 significant digits
    np.testing.assert_allclose(back, pts, rtol=0, atol=0 if binary and not name.endswith("xyz") else 1e-9)


def test_wire_form_is_exact_npy():
    pts = np.random.default_rng(4).normal(size=(1000, 3))
    data = encode_points(pts)
    assert data[:6] == b"\x93NUMPY"
    np.testing.assert_array_equal(decode_points(data), pts)


def test_bad_clouds_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="shape"):
        encode_points(np.zeros((4, 2)))
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")
    with pytest.raises(ValueError):
        tc.read_cloud(tmp_path / "bad.ply")
