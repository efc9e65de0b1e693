"""Row plans over real HTTP, on SQLite and PostgreSQL: a row of real plants planned and stored,
tenancy, and every refusal (422/404 naming what was wrong) storing nothing."""

from __future__ import annotations

import base64
import uuid

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import cloud

NPY = {"Content-Type": "application/x-npy"}
#: A row view space around synthetic plants (0.1 m cubes, 0.3 m apart along x).
ROW_SPACE = {"width": 0.8, "height": [0.0, 0.5], "margin": 0.1, "n": 100}


def inline(points: np.ndarray) -> dict:
    return {"data": base64.b64encode(encode_cloud(points, "npy")).decode(), "format": "npy"}


def put(c, plant_id: str, points: np.ndarray) -> None:
    r = c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(points, "npy"), headers=NPY)
    assert r.status_code == 201, r.text


def synthetic_row(c, n: int = 2) -> tuple[list[str], list[np.ndarray]]:
    """``n`` stored plants: seeded 0.1 m cubes of points 0.3 m apart along x."""
    token = uuid.uuid4().hex[:8]
    ids, priors = [f"row-{token}-{k}" for k in range(n)], []
    for k, plant_id in enumerate(ids):
        priors.append(cloud(300, seed=k) + np.array([0.3 * k, 0.0, 0.0]))
        put(c, plant_id, priors[-1])
    return ids, priors


def count(c) -> int:
    r = c.get("/v1/rows/plans")
    assert r.status_code == 200, r.text
    return r.json()["count"]


@pytest.mark.slow
def test_a_row_of_real_plants_is_planned_stored_and_private(server):
    from tpvp.bench.rows import ROW_CLEARANCE, ROW_HEIGHT, ROW_MARGIN, ROW_WIDTH, row_case
    from tpvp.data.series import bundled_series, series_pairs

    series = {s.name: s for s in bundled_series()}
    pairs = [series_pairs(series[k], last=1, kind=k)[0] for k in ("tomato", "maize")]
    plants, _, _, _, initial, observation = row_case(pairs, 2, n_views=200)
    token = uuid.uuid4().hex[:8]
    ids = [f"real-{token}-{k}" for k in range(2)]
    every = np.vstack([p.prior for p in plants])
    body = {"plants": [{"id": i, "position": p.position.tolist()} for i, p in zip(ids, plants)],
            "observation": inline(observation), "visited": initial,
            "row_view_space": {"width": ROW_WIDTH, "height": list(ROW_HEIGHT), "margin": ROW_MARGIN, "n": 200,
                               "clearance": ROW_CLEARANCE,
                               "aim_z": [float(every[:, 2].min()), float(every[:, 2].max())]},
            "config": {"profile": "paper", "setcover": {"deterministic": True}}, "target_coverage": 1.0}
    with server.client() as c:
        for plant_id, plant in zip(ids, plants):
            put(c, plant_id, plant.prior)
        key = {"Idempotency-Key": f"row-{token}"}
        r = c.post("/v1/rows/plan", json=body, headers=key)
        assert r.status_code == 201, r.text
        plan = r.json()
        again = c.post("/v1/rows/plan", json=body, headers=key)  # a retry replays, plans nothing
        assert again.status_code == 201 and again.headers["idempotent-replayed"] == "true"
        assert again.json() == plan
        # target 1 covers every plant fully, with an optimal cover
        assert [p["plant_id"] for p in plan["plants"]] == ids
        assert [p["prior_version"] for p in plan["plants"]] == [1, 1]
        assert [p["coverage"] for p in plan["plants"]] == [1.0, 1.0]
        assert plan["solver_status"] == "optimal" and plan["views"]
        assert not {v["id"] for v in plan["views"]} & set(initial)
        assert set(plan["stage_seconds"]) == {"split", "registration", "inflation", "visibility", "setcover",
                                              "path", "total"}
        assert c.get(f"/v1/rows/plans/{plan['id']}").json() == plan
        assert plan["id"] in [p["id"] for p in c.get("/v1/rows/plans").json()["data"]]
    with server.client("b") as other:
        r = other.get(f"/v1/rows/plans/{plan['id']}")
    assert r.status_code == 404 and r.json()["code"] == "row_plan_not_found"


def _bodies(ids, priors, other_tenant_id):
    union = np.vstack(priors)
    base = {"plants": [{"id": i} for i in ids], "observation": inline(union), "row_view_space": ROW_SPACE}
    return {
        "repeated": ({**base, "plants": [{"id": ids[0]}, {"id": ids[0]}]}, 422, "invalid_plants", repr(ids[0])),
        "unknown": ({**base, "plants": [{"id": ids[0]}, {"id": "no-such-plant"}]}, 404, "plant_not_found",
                    "'no-such-plant'"),
        "other tenant": ({**base, "plants": [{"id": ids[0]}, {"id": other_tenant_id}]}, 404, "plant_not_found",
                         repr(other_tenant_id)),
        "too many": ({**base, "plants": [{"id": f"p{k}"} for k in range(17)]}, 422, "too_many_plants", "limit of 16"),
        "touches no plant": ({**base, "observation": inline(union + np.array([0.0, 0.0, 1.0]))}, 422,
                             "invalid_input", "observation touches no plant"),
        "wider than the views": ({**{k: v for k, v in base.items() if k != "row_view_space"}, "view_space": {
            "builder": {"kind": "box", "center": [0.05, 0.05, 0.2], "size": [0.1, 0.8, 0.4], "n": 50}}},
            422, "invalid_input", "the row is wider than the view space"),
    }


def test_refused_rows_name_the_problem_and_store_nothing(server):
    with server.client() as c, server.client("b") as b:
        ids, priors = synthetic_row(c)
        other = f"theirs-{uuid.uuid4().hex[:8]}"
        put(b, other, cloud(300, seed=5))
        before = count(c)
        for name, (body, status, code, needle) in _bodies(ids, priors, other).items():
            r = c.post("/v1/rows/plan", json=body)
            assert (r.status_code, r.json()["code"]) == (status, code), (name, r.text)
            assert needle in r.json()["message"], (name, r.text)
        assert count(c) == before


def test_a_rows_target_is_the_requests_else_the_planner_overrides(server):
    with server.client() as c:
        ids, priors = synthetic_row(c)
        base = {"plants": [{"id": i} for i in ids], "observation": inline(np.vstack(priors)),
                "row_view_space": {**ROW_SPACE, "clearance": 0.05}}
        low = {"setcover": {"target_coverage": 0.3}}
        plans = {}
        for name, extra in {"override": {"config": low}, "request": {"config": low, "target_coverage": 1.0},
                            "field": {"target_coverage": 0.3}}.items():
            r = c.post("/v1/rows/plan", json={**base, **extra})
            assert r.status_code == 201, (name, r.text)
            plans[name] = [p["coverage"] for p in r.json()["plants"]]
        assert all(0.3 <= x < 1.0 for x in plans["override"]), plans
        assert plans["request"] == [1.0, 1.0], plans
        assert plans["field"] == plans["override"], plans
        r = c.post("/v1/rows/plan", json={**base, "target_coverage": 1.5})
        assert r.status_code == 422 and "target_coverage" in r.text


def test_overlapping_priors_are_refused(server):
    with server.client() as c:
        ids, priors = synthetic_row(c)
        twin = f"{ids[0]}-twin"
        put(c, twin, priors[0] + np.array([0.001, 0.0, 0.0]))  # 1 mm beside the first plant
        body = {"plants": [{"id": ids[0]}, {"id": twin}, {"id": ids[1]}], "observation": inline(np.vstack(priors)),
                "row_view_space": ROW_SPACE}
        before = count(c)
        r = c.post("/v1/rows/plan", json=body)
        assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text
        assert f"the priors of plants {ids[0]!r} and {twin!r} overlap" in r.json()["message"]
        assert count(c) == before


def test_an_unknown_row_plan_is_404(server):
    with server.client() as c:
        r = c.get("/v1/rows/plans/rowplan_0000")
    assert r.status_code == 404 and r.json() == {"code": "row_plan_not_found",
                                                 "message": "row plan 'rowplan_0000' not found", "details": None}


def test_the_rows_next_best_view_looks_at_the_plant_least_observed(server):
    with server.client() as c:
        ids, priors = synthetic_row(c, 3)
        observed = np.vstack(priors[:2])  # the first two plants seen whole, the third not at all
        base = {"plants": [{"id": i} for i in ids], "observation": inline(observed), "row_view_space": ROW_SPACE}
        before = count(c)
        r = c.post("/v1/rows/nbv", json=base)
        assert r.status_code == 200, r.text
        nbv = r.json()
        assert nbv["plant_ids"] == ids and nbv["prior_versions"] == dict.fromkeys(ids, 1)
        assert nbv["view"]["position"][0] > 0.45  # in front of the third plant (x 0.6 to 0.7)
        assert nbv["gain"] == max(nbv["gains"].values()) and len(nbv["gains"]) == ROW_SPACE["n"]
        # visited and forbidden views are never chosen and get no gain
        barred = c.post("/v1/rows/nbv", json={**base, "forbidden": [nbv["view"]["id"]], "visited": ["0"]})
        assert barred.status_code == 200, barred.text
        assert nbv["view"]["id"] not in barred.json()["gains"] and "0" not in barred.json()["gains"]
        assert len(barred.json()["gains"]) == ROW_SPACE["n"] - 2
        assert count(c) == before  # nothing stored


@pytest.mark.parametrize("name", ["repeated", "unknown", "other tenant", "too many", "wider than the views"])
def test_a_refused_rows_next_best_view_names_the_problem(server, name):
    with server.client() as c, server.client("b") as b:
        ids, priors = synthetic_row(c)
        other = f"theirs-{uuid.uuid4().hex[:8]}"
        put(b, other, cloud(300, seed=5))
        body, status, code, needle = _bodies(ids, priors, other)[name]
        r = c.post("/v1/rows/nbv", json=body)
    assert (r.status_code, r.json()["code"]) == (status, code), r.text
    assert needle in r.json()["message"], r.text


def test_a_rows_next_best_view_with_every_view_used_or_an_unknown_view_is_refused(server):
    with server.client() as c:
        ids, priors = synthetic_row(c)
        base = {"plants": [{"id": i} for i in ids], "observation": inline(np.vstack(priors)), "row_view_space": ROW_SPACE}
        r = c.post("/v1/rows/nbv", json={**base, "forbidden": ["no-such-view"]})
        assert r.status_code == 422 and "forbidden: view id 'no-such-view' is not in view space" in r.json()["message"]
        views = [str(k) for k in range(ROW_SPACE["n"])]
        r = c.post("/v1/rows/nbv", json={**base, "visited": views[:50], "forbidden": views[50:]})
        assert r.status_code == 422, r.text
        assert "every view of the view space is visited or forbidden" in r.json()["message"], r.text
