"""The bad-input corpus: each kind of broken, hostile or mistaken request, with its exact status
and error code (the server's limits are those of this folder's ``server`` fixture)."""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import cloud

PLANT = "corpus"
NPY = "application/x-npy"
PLY = "application/x-ply"
PCD = "application/x-pcd"


def npy(points: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, points, allow_pickle=False)
    return buffer.getvalue()


def npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    """A ``.npy`` header claiming ``shape`` (and no data behind it)."""
    text = f"{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape}, }}".encode()
    text += b" " * (63 - (len(text) + 10) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text


def ply_ascii(rows: str, count: int) -> bytes:
    return (f"ply\nformat ascii 1.0\nelement vertex {count}\nproperty float x\nproperty float y\n"
            f"property float z\nend_header\n{rows}").encode()


def pcd_ascii(rows: str, count: int) -> bytes:
    return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {count}\n"
            f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {count}\nDATA ascii\n{rows}").encode()


def nested(depth: int) -> bytes:
    return b'{"points": ' + b"[" * depth + b"]" * depth + b"}"


def views(n: int, *, start: int = 0) -> list[dict[str, Any]]:
    rng = np.random.default_rng(n)
    pos = rng.normal(size=(n, 3))
    pos = 0.4 * pos / np.linalg.norm(pos, axis=1, keepdims=True)
    return [{"id": f"v{i + start}", "position": p.tolist(), "orientation": [0, 0, 0, 1]} for i, p in enumerate(pos)]


GOOD = cloud(300, 0)
OBS = {"points": cloud(60, 1).tolist()}
PLAN = {"view_space": {"preset": "hemisphere", "n": 8}, "observation": OBS}


@dataclass
class Case:
    name: str
    method: str
    path: str
    status: int
    code: str
    kw: dict[str, Any] = field(default_factory=dict)
    key: str | None = "a"  # "a", "b" (the other tenant), "revoked", None or a literal header value


def put(name: str, body: bytes, ctype: str | None, status: int, code: str, **headers: str) -> Case:
    hdrs = {"Content-Type": ctype} if ctype else {}
    return Case(name, "PUT", f"/v1/plants/new-{name}/prior", status, code, {"content": body, "headers": {**hdrs, **headers}})


def post(name: str, path: str, body: Any, status: int, code: str, **kw: Any) -> Case:
    return Case(name, "POST", path, status, code, {"json": body, **kw})


GOOD_PLY = encode_cloud(GOOD, "ply")
GOOD_PCD = encode_cloud(GOOD, "pcd")
GOOD_NPY = npy(GOOD)
TEN_MILLION = 10**7

CORPUS = [
    # PLY
    put("ply-truncated", GOOD_PLY[: len(GOOD_PLY) // 2], PLY, 422, "invalid_cloud"),
    put("ply-garbage", b"\x00\xffnot a ply at all" * 20, PLY, 422, "invalid_cloud"),
    put("ply-header-only", GOOD_PLY[: GOOD_PLY.index(b"end_header") + 11], PLY, 422, "invalid_cloud"),
    put("ply-claims-1e7-points", ply_ascii("0 0 0\n" * 10, TEN_MILLION), PLY, 422, "invalid_cloud"),
    put("ply-nan", ply_ascii("0 0 0\nnan 0 0\n0 1e-3 0\n", 3), PLY, 422, "invalid_cloud"),
    put("ply-inf", ply_ascii("0 0 0\ninf 0 0\n0 1e-3 0\n", 3), PLY, 422, "invalid_cloud"),
    put("ply-no-vertices", b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", PLY, 422, "invalid_cloud"),
    # PCD
    put("pcd-truncated", GOOD_PCD[: len(GOOD_PCD) // 2], PCD, 422, "invalid_cloud"),
    put("pcd-garbage", b"VERSION garbage\n" * 30, PCD, 422, "invalid_cloud"),
    put("pcd-claims-1e7-points", pcd_ascii("0 0 0\n" * 10, TEN_MILLION), PCD, 422, "invalid_cloud"),
    put("pcd-nan", pcd_ascii("0 0 0\nnan 0 0\n", 2), PCD, 422, "invalid_cloud"),
    put("pcd-bad-compressed", GOOD_PCD.replace(b"DATA binary", b"DATA binary_compressed"), PCD, 422, "invalid_cloud"),
    # NPY
    put("npy-truncated", GOOD_NPY[: len(GOOD_NPY) - 100], NPY, 422, "invalid_cloud"),
    put("npy-garbage", b"\x93NUMPX" + b"\x00" * 200, NPY, 422, "invalid_cloud"),
    put("npy-claims-1e7-points", npy_header((TEN_MILLION, 3)) + b"\x00" * 240, NPY, 422, "invalid_cloud"),
    put("npy-shape-n-2", npy(cloud(50)[:, :2].copy()), NPY, 422, "invalid_cloud"),
    put("npy-one-dimensional", npy(np.zeros(9)), NPY, 422, "invalid_cloud"),
    put("npy-zero-points", npy(np.zeros((0, 3))), NPY, 422, "invalid_cloud"),
    put("npy-nan", npy(np.array([[0, 0, 0], [np.nan, 0, 0.0]])), NPY, 422, "invalid_cloud"),
    put("npy-inf", npy(np.array([[0, 0, 0], [np.inf, 0, 0.0]])), NPY, 422, "invalid_cloud"),
    put("npy-object-pickle", npy_header((2,), "|O") + b"\x80\x04N." * 8, NPY, 422, "invalid_cloud"),
    put("npy-over-point-limit", npy(cloud(200_001).astype(np.float32)), NPY, 422, "too_many_points"),
    put("npy-millimetres", npy(cloud(200) * 1000.0), NPY, 422, "implausible_extent"),
    put("npy-kilometres", npy(cloud(200) * 1e6), NPY, 422, "implausible_extent"),
    put("npy-random-bytes", np.random.default_rng(8).bytes(1 << 20), NPY, 422, "invalid_cloud"),
    put("empty-body", b"", NPY, 422, "invalid_cloud"),
    put("body-over-limit", b"\x00" * (4 * 1024 * 1024 + 1), NPY, 413, "body_too_large"),
    put("unsupported-type", GOOD_NPY, "text/plain", 415, "unsupported_media_type"),
    put("no-content-type", GOOD_NPY, None, 415, "unsupported_media_type"),
    # JSON bodies
    put("json-nan", b'{"points": [[0, 0, 0], [NaN, 0, 0]]}', "application/json", 422, "validation_error"),
    put("json-infinity", b'{"points": [[0, 0, 0], [Infinity, 0, 0]]}', "application/json", 422, "validation_error"),
    put("json-pairs", b'{"points": [[0, 0], [1, 1]]}', "application/json", 422, "validation_error"),
    put("json-no-points", b'{"points": []}', "application/json", 422, "validation_error"),
    put("json-malformed", b'{"points": [[0, 0, 0]', "application/json", 400, "bad_request"),
    put("json-extra-field", b'{"points": [[0, 0, 0]], "colour": 1}', "application/json", 422, "validation_error"),
    put("json-too-many-points", ("{\"points\": [" + ",".join(["[0,0,0]"] * 5001) + "]}").encode(),
        "application/json", 422, "too_many_points"),
    put("json-deeply-nested", nested(100_000), "application/json", 400, "bad_request"),
    post("plan-deeply-nested", f"/v1/plants/{PLANT}/plan", None, 400, "bad_request",
         content=b'{"view_space": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
         headers={"Content-Type": "application/json"}),
    Case("label-too-long", "PUT", f"/v1/plants/new-label/prior?label={'x' * 129}", 422, "validation_error",
         {"content": GOOD_NPY, "headers": {"Content-Type": NPY}}),
    Case("label-nul", "PUT", "/v1/plants/new-label/prior?label=a%00b", 422, "validation_error",
         {"content": GOOD_NPY, "headers": {"Content-Type": NPY}}),
    # plant and record ids
    Case("plant-id-dot-dot", "GET", "/v1/plants/%2e%2e", 422, "validation_error"),
    Case("plant-id-dot-dot-slash", "GET", "/v1/plants/..%2F..%2Fetc%2Fpasswd/prior", 404, "not_found"),
    Case("plant-id-unicode", "GET", "/v1/plants/pl%C3%A4nt", 422, "validation_error"),
    Case("plant-id-sql", "GET", "/v1/plants/x%27%20OR%20%271%27%3D%271", 422, "validation_error"),
    Case("plant-id-nul", "GET", "/v1/plants/a%00b", 422, "validation_error"),
    Case("plant-id-too-long", "GET", "/v1/plants/" + "p" * 65, 422, "validation_error"),
    Case("plant-unknown", "GET", "/v1/plants/no-such-plant", 404, "plant_not_found"),
    Case("registration-id-sql", "GET", f"/v1/plants/{PLANT}/registrations/1%3BDROP%20TABLE%20plants", 422, "validation_error"),
    Case("registration-unknown", "GET", f"/v1/plants/{PLANT}/registrations/reg_0000", 404, "registration_not_found"),
    Case("plan-unknown", "GET", f"/v1/plants/{PLANT}/plans/plan_0000", 404, "plan_not_found"),
    # integers
    Case("version-zero", "GET", f"/v1/plants/{PLANT}/prior/versions/0", 422, "validation_error"),
    Case("version-unknown", "GET", f"/v1/plants/{PLANT}/prior/versions/99", 404, "prior_version_not_found"),
    Case("version-2-64", "GET", f"/v1/plants/{PLANT}/prior/versions/{2**64}", 422, "validation_error"),
    Case("offset-2-63", "GET", f"/v1/plants?offset={2**63}", 422, "validation_error"),
    Case("offset-text", "GET", "/v1/plants?offset=abc", 422, "validation_error"),
    Case("limit-negative", "GET", "/v1/plants?limit=-1", 422, "validation_error"),
    Case("limit-201", "GET", "/v1/plants?limit=201", 422, "validation_error"),
    Case("prior-version-query-zero", "POST", f"/v1/plants/{PLANT}/register?prior_version=0", 422, "validation_error",
         {"content": GOOD_NPY, "headers": {"Content-Type": NPY}}),
    Case("format-unknown", "GET", f"/v1/plants/{PLANT}/prior/versions/1/cloud?format=xml", 422, "validation_error"),
    # views, plans, paths
    post("quaternion-zero", "/v1/path", {"views": [{**views(1)[0], "orientation": [0, 0, 0, 0]}]}, 422, "validation_error"),
    post("quaternion-three", "/v1/path", {"views": [{**views(1)[0], "orientation": [0, 0, 1]}]}, 422, "validation_error"),
    post("quaternion-nan", "/v1/path", None, 422, "validation_error", content=b'{"views": [{"id": "a", '
         b'"position": [0.4, 0, 0], "orientation": [0, 0, NaN, 1]}]}', headers={"Content-Type": "application/json"}),
    post("quaternion-not-unit", "/v1/path", {"views": [{**views(1)[0], "orientation": [0, 0, 0, 2]}]}, 422,
         "invalid_orientation"),
    post("plan-quaternion-not-unit", f"/v1/plants/{PLANT}/plan", {**PLAN, "view_space": {"views": [
        *views(2), {**views(1, start=2)[0], "orientation": [0, 0, 0.5, 0.5]}]}}, 422, "invalid_orientation"),
    post("path-no-content-type", "/v1/path", None, 415, "unsupported_media_type",
         content=b'{"views": [{"id": "a", "position": [0.4, 0, 0], "orientation": [0, 0, 0, 1]}]}'),
    post("plan-text-plain", f"/v1/plants/{PLANT}/plan", None, 415, "unsupported_media_type",
         content=b'{"view_space": {"preset": "hemisphere"}}', headers={"Content-Type": "text/plain"}),
    post("views-1e5", "/v1/path", {"views": views(100_000)}, 413, "body_too_large"),
    post("views-5001", "/v1/path", {"views": views(5001)}, 422, "validation_error"),  # the schema's bound
    post("views-over-setting", "/v1/path", {"views": views(2001)}, 422, "too_many_views"),  # TPVP_MAX_VIEWS 2000
    post("views-duplicate", "/v1/path", {"views": views(2) + views(1)}, 422, "invalid_views"),
    post("path-start-unknown", "/v1/path", {"views": views(3), "start": "v9"}, 422, "invalid_views"),
    post("view-id-space", "/v1/path", {"views": [{**views(1)[0], "id": "a b"}]}, 422, "validation_error"),
    post("position-two", "/v1/path", {"views": [{**views(1)[0], "position": [0.1, 0.2]}]}, 422, "validation_error"),
    post("view-space-both", f"/v1/plants/{PLANT}/plan", {**PLAN, "view_space": {"preset": "sphere", "views": views(3)}},
         422, "validation_error"),
    post("view-space-n-huge", f"/v1/plants/{PLANT}/plan", {**PLAN, "view_space": {"preset": "sphere", "n": 10**6}},
         422, "validation_error"),
    post("plan-no-source", f"/v1/plants/{PLANT}/plan", {"view_space": {"preset": "hemisphere"}}, 422, "validation_error"),
    post("plan-unknown-plant", "/v1/plants/no-such-plant/plan", PLAN, 404, "plant_not_found"),
    post("plan-unknown-registration", f"/v1/plants/{PLANT}/plan",
         {"view_space": {"preset": "hemisphere", "n": 8}, "registration_id": "reg_0000"}, 404, "registration_not_found"),
    post("nbv-unknown-plant", "/v1/plants/no-such-plant/nbv", {"view_space": {"preset": "hemisphere", "n": 8},
                                                             "observation": OBS}, 404, "plant_not_found"),
    post("config-unknown-key", f"/v1/plants/{PLANT}/register", {"observation": OBS, "config": {"nope": 1}},
         422, "invalid_input"),
    post("config-iterations-1e6", f"/v1/plants/{PLANT}/register",
         {"observation": OBS, "config": {"registration": {"optimiser": {"iterations": 10**6}}}}, 422, "invalid_input"),
    post("config-total-work", f"/v1/plants/{PLANT}/register", {"observation": {"points": cloud(5000, 3).tolist()},
         "config": {"registration": {"optimiser": {"iterations": 5000, "inner_iterations": 5000},
                                     "loss": {"chamfer_samples": 5000}}}},
         422, "invalid_input"),
    post("config-nan", f"/v1/plants/{PLANT}/register", None, 422, "invalid_input", content=b'{"observation": '
         b'{"points": [[0, 0, 0]]}, "config": {"registration": {"loss": {"w_arap": NaN}}}}', headers={"Content-Type": "application/json"}),
    # conditional requests and idempotency
    put("replace-without-if-match", GOOD_NPY, NPY, 428, "precondition_required"),
    put("replace-stale-if-match", GOOD_NPY, NPY, 412, "precondition_failed", **{"If-Match": '"v1-0000000000000000"'}),
    put("replace-garbage-if-match", GOOD_NPY, NPY, 412, "precondition_failed", **{"If-Match": "garbage"}),
    put("create-only-exists", GOOD_NPY, NPY, 412, "precondition_failed", **{"If-None-Match": "*"}),
    Case("delete-stale-if-match", "DELETE", f"/v1/plants/{PLANT}", 412, "precondition_failed",
         {"headers": {"If-Match": '"v9-0000000000000000"'}}),
    post("idempotency-key-reused", f"/v1/plants/{PLANT}/register", {"observation": {"points": cloud(61, 1).tolist()}},
         422, "idempotency_key_reused", headers={"Idempotency-Key": "corpus-key"}),
    post("idempotency-key-bad", f"/v1/plants/{PLANT}/register", {"observation": OBS}, 422, "validation_error",
         headers={"Idempotency-Key": "not a valid key!"}),
    # keys
    Case("key-missing", "GET", "/v1/plants", 401, "unauthorized", key=None),
    Case("key-wrong", "GET", "/v1/plants", 401, "unauthorized", key="Bearer tpvp_not-a-key"),
    Case("key-revoked", "GET", "/v1/plants", 401, "unauthorized", key="revoked"),
    Case("key-basic-scheme", "GET", "/v1/plants", 401, "unauthorized", key="Basic dXNlcjpwYXNz"),
    Case("key-other-tenant", "GET", f"/v1/plants/{PLANT}", 404, "plant_not_found", key="b"),
    # methods and routes
    Case("method-patch", "PATCH", f"/v1/plants/{PLANT}", 405, "method_not_allowed"),
    Case("route-unknown", "GET", "/v1/gardens", 404, "not_found"),
]
# the replace/create-only cases write to the corpus plant
for case in CORPUS:
    if case.name in ("replace-without-if-match", "replace-stale-if-match", "replace-garbage-if-match",
                     "create-only-exists"):
        case.path = f"/v1/plants/{PLANT}/prior"


def test_the_corpus_has_at_least_60_kinds():
    names = [c.name for c in CORPUS]
    assert len(set(names)) == len(names) >= 60


@pytest.fixture(scope="module")
def corpus_server(server):
    """The server with the corpus plant, a revoked key and a stored idempotent registration."""
    with server.client() as c:
        if c.get(f"/v1/plants/{PLANT}").status_code == 404:
            assert c.put(f"/v1/plants/{PLANT}/prior", content=GOOD_NPY, headers={"Content-Type": NPY}).status_code == 201
        first = c.post(f"/v1/plants/{PLANT}/register", json={"observation": OBS}, headers={"Idempotency-Key": "corpus-key"})
        assert first.status_code == 201, first.text
    record, secret = server.store.create_key("greenhouse-a", "revoked")
    server.store.revoke_key(record.id)
    server.revoked = secret  # type: ignore[attr-defined]
    return server


@pytest.mark.parametrize("case", CORPUS, ids=[c.name for c in CORPUS])
def test_bad_input(corpus_server, case):
    server = corpus_server
    secret = {"a": server.key_a, "b": server.key_b, "revoked": getattr(server, "revoked", None)}.get(case.key or "")
    auth = {} if case.key is None else {"Authorization": f"Bearer {secret}" if secret else case.key}
    kw = dict(case.kw)
    kw["headers"] = {**auth, **kw.get("headers", {})}
    with httpx.Client(base_url=server.url, timeout=120) as c:
        r = c.request(case.method, case.path, **kw)
        body = r.json()
        assert (r.status_code, body.get("code")) == (case.status, case.code), r.text[:400]
        assert body["message"]
        # nothing was written for a refused upload, and the server still answers
        assert c.get("/healthz").status_code == 200
        if case.method == "PUT" and case.path.startswith("/v1/plants/new-"):
            plant = case.path.split("/")[3]
            assert c.get(f"/v1/plants/{plant}", headers={"Authorization": f"Bearer {server.key_a}"}).status_code == 404
