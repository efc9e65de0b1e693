"""3D pages (HTML) of a stored plan and of a stored registration (:mod:`tpvp.viewer`).

A page opens with the API key, or without it through the signed link (``?token=``) that the plan's
and the registration's answers carry as ``page_url`` (:mod:`tpvp_service.api.links`). It loads
plotly.js from the service's own versioned static path (:mod:`.static`); ``?plotly=inline``
gives a self-contained page to save instead.

The routes only gather what the store keeps and hand it to the library's page builder: the plan
record (its views, figures and the candidate views it was planned among), the registration it
was planned from (observation, warped prior, approximation) and the prior version. A cloud the
store no longer holds (a registration pruned by retention, a deleted prior version) is named on
the page as a missing layer instead of failing the page.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse

from tpvp.viewer import REGISTRATION_LAYERS, approximation_layers, stored_plan_page, stored_registration_page

from ...errors import responses
from ...storage import NotFound, Store
from ..deps import API_PREFIX, PlantIdPath, StoreDep
from ..links import PageTenantDep
from .static import plotly_js_path

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["pages"])

_HTML = {200: {"content": {"text/html": {"schema": {"type": "string"}}},
               "description": "An HTML page; it loads plotly.js from this service's `/static/` path "
                              "(`plotly=inline`: plotly.js inlined, nothing fetched)."}}
# Errors stay JSON: declared by their schema (with ``model`` the route's text/html would be used).
_ERRORS = {status: {"description": r["description"], "content": {"application/json": {
    "schema": {"$ref": f"#/components/schemas/{r['model'].__name__}"}}}} for status, r in responses(404).items()}
_ERRORS[401] = {**_ERRORS[401], "description": "Missing or invalid API key, or an altered (`invalid_link`), "
                "expired (`link_expired`) or revoked (`link_revoked`) page link"}
_ERRORS[403] = {**_ERRORS[401], "description": "A signed page link made for another page (`link_not_for_this_page`)"}

PlotlyQuery = Annotated[Literal["static", "inline"], Query(
    description="`static`: load plotly.js from the service (small page); `inline`: a self-contained page.")]


def _plotly(request: Request, plotly: str) -> str:
    return "inline" if plotly == "inline" else plotly_js_path(request)


@router.get("/{plant_id}/plans/{plan_id}/view", response_class=HTMLResponse, responses={**_HTML, **_ERRORS})
def view_plan(plant_id: PlantIdPath, plan_id: str, tenant: PageTenantDep, store: StoreDep, request: Request,
              plotly: PlotlyQuery = "static") -> HTMLResponse:
    """The plan in 3D: prior, warped prior, growth points, observation, candidate views, the
    planned views as numbered frusta in path order, the route, and the plan's figures."""
    result = store.get_plan(tenant, plant_id, plan_id).result
    clouds, missing = _registration_clouds(store, tenant, plant_id, result.get("registration_id"))
    _add_prior(clouds, missing, store, tenant, plant_id, result["prior_version"])
    return HTMLResponse(stored_plan_page(result, result.get("scene"), title=f"Plan {plan_id} of plant {plant_id}",
                                         clouds=clouds, missing=missing, plotly_js=_plotly(request, plotly)))


@router.get("/{plant_id}/registrations/{registration_id}/view", response_class=HTMLResponse,
            responses={**_HTML, **_ERRORS})
def view_registration(plant_id: PlantIdPath, registration_id: str, tenant: PageTenantDep, store: StoreDep,
                      request: Request, plotly: PlotlyQuery = "static") -> HTMLResponse:
    """The registration in 3D: prior, warped prior, observation, growth points and the
    approximation P~+, with the Chamfer distances and timings."""
    record = store.get_registration(tenant, plant_id, registration_id)
    clouds, missing = _registration_clouds(store, tenant, plant_id, registration_id)
    _add_prior(clouds, missing, store, tenant, plant_id, record.prior_version)
    return HTMLResponse(stored_registration_page(
        record.result, title=f"Registration {registration_id} of plant {plant_id}", clouds=clouds, missing=missing,
        plotly_js=_plotly(request, plotly)))


def _registration_clouds(store: Store, tenant: str, plant_id: str,
                         registration_id: str | None) -> tuple[dict, dict[str, str]]:
    if registration_id is None:
        return {}, dict.fromkeys(REGISTRATION_LAYERS, "the plan has no registration")
    try:
        _, arrays = store.load_registration(tenant, plant_id, registration_id)
    except NotFound:
        return {}, dict.fromkeys(REGISTRATION_LAYERS, f"registration {registration_id} is no longer stored (pruned by retention)")
    return approximation_layers(arrays["approximation"], arrays["observation"], warped=arrays["warped"])


def _add_prior(clouds: dict, missing: dict, store: Store, tenant: str, plant_id: str, version: int) -> None:
    try:
        clouds["prior"] = store.load_prior(tenant, plant_id, version)[1]
    except NotFound:
        missing["prior"] = f"prior version {version} is no longer stored"

