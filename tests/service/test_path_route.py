"""``POST /v1/path`` over HTTP against the library's exact path (Held-Karp oracle by permutations)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tpvp.path import cost_matrix


def views(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(n, 3))
    pos = 0.4 * pos / np.linalg.norm(pos, axis=1, keepdims=True)
    return [{"id": f"v{i}", "position": p.tolist(), "orientation": [0, 0, 0, 1]} for i, p in enumerate(pos)]


def brute_force(vs: list[dict], start: int) -> float:
    c = cost_matrix(np.array([v["position"] for v in vs]), metric="euclidean")
    rest = [i for i in range(len(vs)) if i != start]
    return min(sum(c[a, b] for a, b in zip((start, *p), p)) for p in itertools.permutations(rest))


def test_path_is_shortest_from_start(server):
    vs = views(7, seed=4)
    with server.client() as c:
        r = c.post("/v1/path", json={"views": vs, "start": "v3", "metric": "euclidean"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["order"][0] == "v3" and sorted(body["order"]) == sorted(v["id"] for v in vs)
    assert body["optimal"] is True and body["method"] == "held_karp"
    assert body["total_cost"] == pytest.approx(brute_force(vs, 3), rel=1e-9)
    assert body["total_cost"] == pytest.approx(sum(leg["cost"] for leg in body["legs"]), rel=1e-12)
    assert [leg["source"] for leg in body["legs"]] == body["order"][:-1]


def test_path_free_start_and_sphere_metric(server):
    vs = views(5, seed=5)
    with server.client() as c:
        free = c.post("/v1/path", json={"views": vs}).json()
        sphere = c.post("/v1/path", json={"views": vs, "start": "v0", "metric": "sphere"}).json()
    best = min(brute_force(vs, s) for s in range(len(vs)))
    assert free["total_cost"] == pytest.approx(best, rel=1e-9)
    assert sphere["metric"] == "sphere" and sphere["total_cost"] >= brute_force(vs, 0) - 1e-12


@pytest.mark.parametrize("patch,code", [
    ({"start": "nope"}, "invalid_views"),
    ({"metric": "manhattan"}, "validation_error"),
    ({"views": []}, "validation_error"),
])
def test_path_bad_requests(server, patch, code):
    body = {"views": views(3), **patch}
    with server.client() as c:
        r = c.post("/v1/path", json=body)
    assert r.status_code == 422 and r.json()["code"] == code


def test_path_duplicate_ids_and_nan(server):
    vs = views(3)
    vs[1]["id"] = "v0"
    with server.client() as c:
        dup = c.post("/v1/path", json={"views": vs})
        nan = c.post("/v1/path", content=b'{"views": [{"id": "a", "position": [NaN, 0, 0], "orientation": [0,0,0,1]}]}',
                     headers={"Content-Type": "application/json"})
    assert dup.status_code == 422 and dup.json()["code"] == "invalid_views" and "unique" in dup.json()["message"]
    assert nan.status_code == 422


def test_path_needs_key(server):
    with server.client(None) as c:
        assert c.post("/v1/path", json={"views": views(3)}).status_code == 401
