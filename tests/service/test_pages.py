"""The 3D pages of a stored plan and registration over HTTP: auth and tenancy as the JSON
resources, signed page links (expiry, tenant, page, revocation), plotly.js from the service's
static route, the page in chromium with nothing fetched from elsewhere, and pruned clouds named."""

from __future__ import annotations

import re
import time
from urllib.parse import parse_qs, urlsplit

import pytest
from sqlalchemy import delete

from tpvp_service.api.links import LinkClaims, sign
from tpvp_service.api.routes.static import PLOTLY_VERSION
from tpvp_service.core.config import LINK_SECRET_FILE
from tpvp_service.storage import schema
from tpvp.data.readers import encode_cloud

from browser_testlib import chromium_or_skip, distinct_colours, open_page
from service_testlib import ready

pytestmark = pytest.mark.slow

NPY = {"Content-Type": "application/x-npy"}
VISITED = ["17", "8"]
PLOTLY_PATH = f"/static/plotly-{PLOTLY_VERSION}.min.js"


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
            assert r.status_code == 401 and r.json() == {
                "code": "unauthorized", "details": None, "message": "missing API key or page link: send "
                "Authorization: Bearer <key>, or open the page_url of the plan or registration"}
            for key_client in (b,):
                page, resource = key_client.get(url + "/view"), key_client.get(url)
                assert page.status_code == resource.status_code == 404
                assert page.json()["code"] == resource.json()["code"] == f"{what}_not_found"
        missing = a.get(f"/v1/plants/{plant_id}/plans/plan_0000000000000000/view")
        assert missing.status_code == 404 and missing.json()["code"] == "plan_not_found"
        ok = a.get(urls["plan"] + "/view")
        assert ok.status_code == 200 and ok.headers["content-type"] == "text/html; charset=utf-8"
        assert "tpvp-missing" not in ok.text


def _token(url: str) -> str:
    return parse_qs(urlsplit(url).query)["token"][0]


def _path(url: str) -> str:
    return urlsplit(url).path


def _forged(server, *, tenant: str, key: str, path: str, expires: int | None = None) -> str:
    """A link signed with the server's own secret (what only the server can make)."""
    secret = (server.data_dir / LINK_SECRET_FILE).read_text().strip().encode()
    key_id = server.store.key_of({"a": server.key_a, "b": server.key_b}[key])[0]
    claims = LinkClaims(tenant, key_id, path, int(time.time()) + 600 if expires is None else expires)
    return f"{server.url}{path}?token={sign(secret, claims)}"


def test_answers_carry_signed_page_urls_that_open_without_a_key(server, planned):
    plant_id, _, reg, plan = planned
    plan_page = f"/v1/plants/{plant_id}/plans/{plan['id']}/view"
    reg_page = f"/v1/plants/{plant_id}/registrations/{reg['id']}/view"
    assert plan["page_url"].startswith(f"{server.url}{plan_page}?token=")
    assert reg["page_url"].startswith(f"{server.url}{reg_page}?token=")
    with server.client() as a, server.client(None) as anon:
        fresh = a.get(f"/v1/plants/{plant_id}/plans/{plan['id']}").json()["page_url"]
        listed = a.get(f"/v1/plants/{plant_id}/plans").json()["data"][0]["page_url"]
        reg_fresh = a.get(f"/v1/plants/{plant_id}/registrations/{reg['id']}").json()["page_url"]
        for url in (plan["page_url"], fresh, listed, reg["page_url"], reg_fresh):
            page = anon.get(url)
            assert page.status_code == 200, page.text
            assert page.headers["content-type"] == "text/html; charset=utf-8" and "tpvp-plot" in page.text
        assert _path(fresh) == _path(listed) == plan_page and _path(reg_fresh) == reg_page


def test_altered_expired_and_misused_links_are_refused(server, planned):
    plant_id, _, reg, plan = planned
    plan_page = f"/v1/plants/{plant_id}/plans/{plan['id']}/view"
    reg_page = f"/v1/plants/{plant_id}/registrations/{reg['id']}/view"
    token = _token(plan["page_url"])
    payload, signature = token.split(".")
    flipped = ("A" if signature[0] != "A" else "B") + signature[1:]
    with server.client(None) as anon:
        def refused(url: str) -> tuple[int, str, str]:
            r = anon.get(url)
            return r.status_code, r.json()["code"], r.json()["message"]

        status, code, message = refused(f"{plan_page}?token={payload}.{flipped}")
        assert (status, code) == (401, "invalid_link") and "altered" in message
        assert refused(f"{plan_page}?token={_token(reg['page_url'])}")[:2] == (403, "link_not_for_this_page")
        assert refused(f"{reg_page}?token={token}") == (403, "link_not_for_this_page",
                                                       f"this page link opens {plan_page}, not this page")
        other_plan = f"/v1/plants/{plant_id}/plans/plan_0000000000000000/view"
        assert refused(f"{other_plan}?token={token}")[:2] == (403, "link_not_for_this_page")
        status, code, message = refused(_forged(server, tenant="greenhouse-a", key="a", path=plan_page,
                                                expires=int(time.time()) - 5))
        assert (status, code) == (401, "link_expired") and message.startswith("the page link expired at ")
        # a link is read in its own tenant: tenant b's (valid) link to tenant a's page finds nothing
        assert refused(_forged(server, tenant="greenhouse-b", key="b", path=plan_page))[:2] == (404, "plan_not_found")
        # and a key signs only for its own tenant
        assert refused(_forged(server, tenant="greenhouse-a", key="b", path=plan_page))[:2] == (401, "link_revoked")
        assert anon.get(_forged(server, tenant="greenhouse-a", key="a", path=plan_page)).status_code == 200


def test_revoking_the_signing_key_ends_its_links(server, planned):
    plant_id, _, reg, plan = planned
    record, secret = server.store.create_key("greenhouse-a", "page-links")
    with server.client(secret) as c, server.client(None) as anon:
        url = c.get(f"/v1/plants/{plant_id}/plans/{plan['id']}").json()["page_url"]
        reg_url = c.get(f"/v1/plants/{plant_id}/registrations/{reg['id']}").json()["page_url"]
        assert anon.get(url).status_code == anon.get(reg_url).status_code == 200
        assert server.store.revoke_key(record.id)
        for link in (url, reg_url):
            r = anon.get(link)
            assert r.status_code == 401 and r.json()["code"] == "link_revoked"
            assert r.json()["message"] == ("the API key that signed this page link was revoked; ask for a new "
                                           "page_url with an active key")
        assert anon.get(plan["page_url"]).status_code == 200  # key a's links stay valid


def test_pages_load_plotly_from_the_static_route(server, planned):
    from plotly.offline import get_plotlyjs

    plant_id, _, _, plan = planned
    with server.client(None) as anon:
        page = anon.get(plan["page_url"])
        inline = anon.get(plan["page_url"] + "&plotly=inline")
        js = anon.get(PLOTLY_PATH)
        other = anon.get("/static/plotly-0.0.1.min.js")
    assert re.findall(r"<script[^>]*\bsrc=\"([^\"]+)\"", page.text) == [PLOTLY_PATH]
    assert get_plotlyjs()[:500] not in page.text and get_plotlyjs()[:500] in inline.text
    assert len(page.content) < 1_500_000 < 4_000_000 < len(inline.content)
    assert re.search(r"<script[^>]*\bsrc=", inline.text) is None
    assert js.status_code == 200 and js.text == get_plotlyjs()
    assert js.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert js.headers["content-type"].startswith("text/javascript")
    assert other.status_code == 404


def test_signed_link_opens_in_chromium_without_a_header(server, planned, browser):
    plant_id, n_views, _, plan = planned
    with open_page(browser, plan["page_url"]) as page:
        assert page.requests == [plan["page_url"], server.url + PLOTLY_PATH]
        assert distinct_colours(page.screenshot()) > 50
        traces = page.traces()
        assert len(traces["candidate views"]["text"]) == n_views
        assert traces["planned views (path order): labels"]["text"] == [str(k) for k in range(1, len(plan["views"]) + 1)]


def test_plan_page_in_chromium(server, planned, browser):
    plant_id, n_views, _, plan = planned
    url = f"{server.url}/v1/plants/{plant_id}/plans/{plan['id']}/view"
    with open_page(browser, url, headers={"Authorization": f"Bearer {server.key_a}"}) as page:
        assert page.requests == [url, server.url + PLOTLY_PATH]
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
        assert page.requests == [url, server.url + PLOTLY_PATH]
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
