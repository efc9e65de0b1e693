"""The 3D pages of a stored plan and registration over HTTP: auth and tenancy as the JSON
resources, the page in chromium with nothing fetched from elsewhere, and pruned clouds named."""

from __future__ import annotations

import re

import pytest
from sqlalchemy import delete

from tpvp_service.storage import schema
from tpvp.data.readers import encode_cloud

from browser_testlib import chromium_or_skip, distinct_colours, open_page
from service_testlib import ready

pytestmark = pytest.mark.slow

NPY = {"Content-Type": "application/x-npy"}
VISITED = ["17", "8"]


@pytest.fixture(scope="module")
def planned(server):
    """A plant with a prior, a registration and a plan (with its path) of the bundled tomato."""
    from tpvp_service.bench import _case

    pair, space, observation = _case("hemisphere")
    plant_id = "plant-pages"
    ready(server)
    with server.client() as c:
        assert c.put(f"/v1/plants/{plant_id}/prior", content=encode_cloud(pair.prior, "npy"), headers=NPY).status_code == 201
        reg = c.post(f"/v1/plants/{plant_id}/register", content=encode_cloud(observation, "npy"), headers=NPY)
        assert reg.status_code == 201, reg.text
        plan = c.post(f"/v1/plants/{plant_id}/plan", json={
            "view_space": {"preset": "hemisphere"}, "visited": VISITED, "registration_id": reg.json()["id"],
            "include_path": True})
        assert plan.status_code == 201, plan.text
    return plant_id, len(space), reg.json(), plan.json()


@pytest.fixture(scope="module")
def browser():
    b = chromium_or_skip()
    yield b
    b.close()


def test_pages_need_the_key_and_the_tenant(server, planned):
    plant_id, _, reg, plan = planned
    urls = {"plan": f"/v1/plants/{plant_id}/plans/{plan['id']}",
            "registration": f"/v1/plants/{plant_id}/registrations/{reg['id']}"}
    with server.client(None) as anon, server.client("b") as b, server.client() as a:
        for what, url in urls.items():
            r = anon.get(url + "/view")
            assert r.status_code == 401 and r.json()["code"] == "unauthorized"
            for key_client in (b,):
                page, resource = key_client.get(url + "/view"), key_client.get(url)
                assert page.status_code == resource.status_code == 404
                assert page.json()["code"] == resource.json()["code"] == f"{what}_not_found"
        missing = a.get(f"/v1/plants/{plant_id}/plans/plan_0000000000000000/view")
        assert missing.status_code == 404 and missing.json()["code"] == "plan_not_found"
        ok = a.get(urls["plan"] + "/view")
        assert ok.status_code == 200 and ok.headers["content-type"] == "text/html; charset=utf-8"
        assert "tpvp-missing" not in ok.text


def test_plan_page_in_chromium(server, planned, browser):
    plant_id, n_views, _, plan = planned
    url = f"{server.url}/v1/plants/{plant_id}/plans/{plan['id']}/view"
    with open_page(browser, url, headers={"Authorization": f"Bearer {server.key_a}"}) as page:
        assert page.requests == [url]
        before = page.screenshot()
        assert distinct_colours(before) > 50
        traces = page.traces()
        assert len(traces["candidate views"]["text"]) == n_views
        assert traces["planned views (path order): labels"]["text"] == [str(k) for k in range(1, len(plan["views"]) + 1)]
        assert traces["initial + next-best views: labels"]["text"] == ["init", "NBV"]
        for layer in ("prior P (previous cycle)", "warped prior P~", "observation Q"):
            assert traces[layer]["visible"] is True
        # at this pair's plant scale the inflation adds growth candidates, and the page draws them
        assert traces["growth points I"]["visible"] is True
        page.toggle_legend("warped prior P~")
        assert page.traces()["warped prior P~"]["visible"] == "legendonly"
        assert (abs(page.screenshot().astype(int) - before.astype(int)).sum(axis=2) > 30).sum() > 100


def test_registration_page_in_chromium(server, planned, browser):
    plant_id, _, reg, _ = planned
    url = f"{server.url}/v1/plants/{plant_id}/registrations/{reg['id']}/view"
    with open_page(browser, url, headers={"Authorization": f"Bearer {server.key_a}"}) as page:
        assert page.requests == [url]
        assert distinct_colours(page.screenshot()) > 50
        names = set(page.traces())
        assert names == {"prior P (previous cycle)", "warped prior P~", "observation Q", "growth points I",
                         "approximation P~+"}
        assert f"{1000 * reg['chamfer_after']:.3f} mm" in page.page.inner_text("aside")


def test_plan_page_names_the_layers_of_a_pruned_registration(server, planned):
    plant_id, _, reg, plan = planned
    with server.store.engine.begin() as conn:  # what retention does to an old registration
        conn.execute(delete(schema.registrations).where(schema.registrations.c.id == reg["id"]))
    with server.client() as c:
        page = c.get(f"/v1/plants/{plant_id}/plans/{plan['id']}/view")
        gone = c.get(f"/v1/plants/{plant_id}/registrations/{reg['id']}/view")
    assert page.status_code == 200
    items = re.findall(r"<li>(.*?)</li>", re.search(r'<ul id="tpvp-missing"[^>]*>(.*?)</ul>', page.text).group(1))
    why = f"registration {reg['id']} is no longer stored (pruned by retention)"
    assert items == [f"{layer}: {why}" for layer in ("warped prior P~", "growth points I", "observation Q",
                                                    "approximation P~+")]
    assert gone.status_code == 404 and gone.json()["code"] == "registration_not_found"
