"""3D pages (HTML) of a stored plan and of a stored registration (:mod:`tpvp.viewer`).

The routes only gather what the store keeps and hand it to the library's page builder: the plan
record (its views, figures and the candidate views it was planned among), the registration it
was planned from (observation, warped prior, approximation) and the prior version. A cloud the
store no longer holds (a registration pruned by retention, a deleted prior version) is named on
the page as a missing layer instead of failing the page.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter
from fastapi.responses import HTMLResponse

from tpvp.viewer import plan_figures, registration_figures, split_approximation, viewer_page
from tpvp.viewspace import View

from ...errors import responses
from ...storage import NotFound, Store
from ..deps import API_PREFIX, PlantIdPath, StoreDep, TenantDep

router = APIRouter(prefix=f"{API_PREFIX}/plants", tags=["pages"])

_HTML = {200: {"content": {"text/html": {"schema": {"type": "string"}}},
               "description": "A self-contained HTML page (plotly.js inlined; no network access)."}}


@router.get("/{plant_id}/plans/{plan_id}/view", response_class=HTMLResponse, responses={**_HTML, **responses(404)})
def view_plan(plant_id: PlantIdPath, plan_id: str, tenant: TenantDep, store: StoreDep) -> HTMLResponse:
    """The plan in 3D: prior, warped prior, growth points, observation, candidate views, the
    planned views as numbered frusta in path order, the route, and the plan's figures."""
    result = store.get_plan(tenant, plant_id, plan_id).result
    scene = result.get("scene")
    clouds, missing = _registration_clouds(store, tenant, plant_id, result.get("registration_id"))
    _add_prior(clouds, missing, store, tenant, plant_id, result["prior_version"])
    planned = [_view(v) for v in result["views"]]
    path = result.get("path")
    if scene is not None:
        candidates = [_view(v) for v in scene["candidates"]]
        visited, start = scene["visited"], scene["current_view"]
        metric, center, radius = scene["path_metric"], scene["center"], scene["sphere_radius"]
        notes = []
    else:  # a plan stored before the candidate views were kept with it
        candidates, visited, start = planned, [], None
        metric, center, radius = "euclidean", (0.0, 0.0, 0.0), None
        notes = ["candidate and visited views were not stored with this plan: only the planned views are drawn"]
    figures = plan_figures(
        views=len(planned), visited=len(visited), predicted_coverage=result["predicted_coverage"],
        solver_status=result["solver_status"], stage_seconds=result["stage_seconds"],
        path_cost=None if path is None else path["total_cost"], path_metric=None if path is None else path["metric"],
        flags=result.get("flags", ()))
    html = viewer_page(
        title=f"Plan {plan_id} of plant {plant_id}", clouds=clouds, missing=missing, figures=figures, notes=notes,
        candidates=candidates, visited=visited, planned=[v.id for v in planned], current_view=start,
        path_metric=metric, center=center, sphere_radius=radius)
    return HTMLResponse(html)


@router.get("/{plant_id}/registrations/{registration_id}/view", response_class=HTMLResponse,
            responses={**_HTML, **responses(404)})
def view_registration(plant_id: PlantIdPath, registration_id: str, tenant: TenantDep, store: StoreDep) -> HTMLResponse:
    """The registration in 3D: prior, warped prior, observation, growth points and the
    approximation P~+, with the Chamfer distances and timings."""
    record = store.get_registration(tenant, plant_id, registration_id)
    clouds, missing = _registration_clouds(store, tenant, plant_id, registration_id)
    _add_prior(clouds, missing, store, tenant, plant_id, record.prior_version)
    r = record.result
    figures = registration_figures(
        chamfer_before=r["chamfer_before"], chamfer_after=r["chamfer_after"], seconds=r.get("seconds", {}),
        observation_points=r["observation_points"], approximation_points=r["approximation_points"],
        low_confidence=bool(r.get("low_confidence")))
    html = viewer_page(title=f"Registration {registration_id} of plant {plant_id}", clouds=clouds,
                       missing=missing, figures=figures)
    return HTMLResponse(html)


def _registration_clouds(store: Store, tenant: str, plant_id: str,
                         registration_id: str | None) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    layers = ("warped", "growth", "observation", "approximation")
    if registration_id is None:
        return {}, dict.fromkeys(layers, "the plan has no registration")
    try:
        _, arrays = store.load_registration(tenant, plant_id, registration_id)
    except NotFound:
        return {}, dict.fromkeys(layers, f"registration {registration_id} is no longer stored (pruned by retention)")
    clouds = {k: arrays[k] for k in ("warped", "observation", "approximation")}
    parts = split_approximation(arrays["approximation"], arrays["observation"], len(arrays["warped"]))
    if parts is None:
        return clouds, {"growth": "the stored approximation is not warped prior + observation + growth"}
    clouds["growth"] = parts[1]
    return clouds, {}


def _add_prior(clouds: dict, missing: dict, store: Store, tenant: str, plant_id: str, version: int) -> None:
    try:
        clouds["prior"] = store.load_prior(tenant, plant_id, version)[1]
    except NotFound:
        missing["prior"] = f"prior version {version} is no longer stored"


def _view(v: dict[str, Any]) -> View:
    return View(v["id"], np.asarray(v["position"], dtype=np.float64), np.asarray(v["orientation"], dtype=np.float64))
