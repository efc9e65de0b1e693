"""The SDK's 3D page calls: ``page_url`` (a signed link a browser opens without the key) and
``save_page`` (a self-contained file), sync and async, over HTTP and in process."""

from __future__ import annotations

import asyncio
import re

import httpx
import pytest

import tpvp_client as tc

SCRIPT_SRC = re.compile(r"<script[^>]*\bsrc=")


def _trace_names(html: str) -> set[str]:
    return set(re.findall(r'"name":"([^"]+)"', html))


def _cycle(client: tc.Client, plant_id: str, case: dict) -> tuple[str, str]:
    client.put_prior(plant_id, case["prior"])
    reg = client.register(plant_id, case["observation"])
    plan = client.plan(plant_id, case["space"], registration_id=reg.id, visited=case["visited"], include_path=True)
    return reg.id, plan.id


@pytest.fixture(scope="module")
def http_cycle(service, tomato_case):
    with tc.Client(service.base_url, api_key=service.api_key, timeout=300) as c:
        yield c, *_cycle(c, "pages-sdk", tomato_case)


@pytest.fixture(scope="module")
def local_cycle(tomato_case):
    c = tc.Client.in_process()
    return c, *_cycle(c, "pages-sdk", tomato_case)


@pytest.mark.slow
def test_page_url_opens_without_the_key(service, http_cycle):
    client, reg_id, plan_id = http_cycle
    for kw, path in ((dict(plan_id=plan_id), f"/v1/plants/pages-sdk/plans/{plan_id}/view"),
                     (dict(registration_id=reg_id), f"/v1/plants/pages-sdk/registrations/{reg_id}/view")):
        url = client.page_url("pages-sdk", **kw)
        assert url.startswith(f"{service.base_url}{path}?token=")
        page = httpx.get(url, timeout=120)  # no Authorization header
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert httpx.get(url.split("?")[0], timeout=30).status_code == 401


@pytest.mark.slow
def test_saved_pages_are_self_contained(http_cycle, local_cycle, tmp_path):
    from plotly.offline import get_plotlyjs

    names = {}
    for backend, (client, reg_id, plan_id) in (("http", http_cycle), ("local", local_cycle)):
        for what, kw in (("plan", dict(plan_id=plan_id)), ("registration", dict(registration_id=reg_id))):
            out = client.save_page("pages-sdk", tmp_path / f"{backend}-{what}.html", **kw)
            html = out.read_text()
            assert out == tmp_path / f"{backend}-{what}.html"
            assert get_plotlyjs()[:500] in html and SCRIPT_SRC.search(html) is None
            names[backend, what] = _trace_names(html)
    # the in-process backend draws the same layers and views as the service
    assert names["http", "plan"] == names["local", "plan"] and "candidate views" in names["local", "plan"]
    assert names["http", "registration"] == names["local", "registration"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{b}-{w}.html" for b in ("http", "local")
                                                                 for w in ("plan", "registration"))


@pytest.mark.slow
def test_async_client_pages(service, http_cycle, tmp_path):
    _, reg_id, plan_id = http_cycle

    async def run():
        async with tc.AsyncClient(service.base_url, api_key=service.api_key, timeout=300) as c:
            url = await c.page_url("pages-sdk", plan_id=plan_id)
            saved = await c.save_page("pages-sdk", tmp_path / "reg.html", registration_id=reg_id)
            return url, saved

    url, saved = asyncio.run(run())
    assert httpx.get(url, timeout=120).status_code == 200
    assert "approximation P~+" in _trace_names(saved.read_text())


@pytest.mark.slow
def test_a_refused_page_writes_nothing(http_cycle, local_cycle, tmp_path):
    for client, *_ in (http_cycle, local_cycle):
        with pytest.raises(tc.NotFoundError) as info:
            client.save_page("pages-sdk", tmp_path / "x.html", plan_id="plan_0000000000000000")
        assert info.value.code == "plan_not_found"
    assert list(tmp_path.iterdir()) == []


def test_page_calls_need_exactly_one_id(tmp_path):
    sent = []
    transport = httpx.MockTransport(lambda r: sent.append(r) or httpx.Response(500))
    with tc.Client("http://tpvp.test", api_key="k", http_client=httpx.Client(transport=transport)) as http:
        for c in (http, tc.Client.in_process()):
            for kw in ({}, {"plan_id": "plan_1", "registration_id": "reg_1"}):
                with pytest.raises(ValueError, match="give exactly one of plan_id or registration_id"):
                    c.page_url("p", **kw)
                with pytest.raises(ValueError, match="give exactly one of plan_id or registration_id"):
                    c.save_page("p", tmp_path / "x.html", **kw)
    assert sent == [] and list(tmp_path.iterdir()) == []


def test_in_process_backend_has_no_page_url():
    with pytest.raises(NotImplementedError, match=r"in-process backend has no server .*save_page"):
        tc.Client.in_process().page_url("p", plan_id="plan_1")
