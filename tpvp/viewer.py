"""Interactive 3D pages of a plan or a registration: one self-contained HTML file each.

:func:`viewer_page` draws point layers (the prior, the warped prior P~, the growth points I, the
observation Q, the approximation P~+), every candidate view as a small marker, the views already
captured (initial view, next-best view) and the planned views as camera frusta numbered in path
order, and the robot's route along the path metric; the plan's figures stand beside the plot.
Each layer is one legend entry; a click on it hides or shows the layer. Layers with more than
``max_points`` points are randomly down-sampled (seed 0) for display and the page says so;
layers the caller could not supply (never stored, or pruned) are listed as missing.

The JavaScript is plotly's own bundle from the installed ``plotly`` package: inlined in the page
(``plotly_js="inline"``, the default: the file opens anywhere, offline), referenced as
``plotly.min.js`` beside the page (``plotly_js="directory"``, for many pages in one folder; write
it with :func:`write_plotly_js`), or loaded from a URL path the caller serves it at (any value
starting with ``/``, e.g. the service's ``/static/plotly-<version>.min.js``). A page written to a
file never loads anything from the network.

:func:`plan_page` builds the page of a :class:`tpvp.cycle.Plan` computed in this process;
:func:`stored_plan_page` that of a plan in its JSON form (the service's record, or the SDK's
plan) with its :func:`plan_scene` (the candidate and visited views, kept beside the plan).
"""

from __future__ import annotations

from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Mapping, Sequence

import numpy as np

from tpvp.plot import route_polyline
from tpvp.sim.camera import Camera
from tpvp.viewspace import View

if TYPE_CHECKING:
    from tpvp.cycle import Plan
    from tpvp.viewspace import ViewSpace

__all__ = ["LAYERS", "PLOTLY_JS_NAME", "REGISTRATION_LAYERS", "approximation_layers", "index_page", "plan_figures",
           "plan_page", "plan_scene", "registration_figures", "split_approximation", "stored_plan_page",
           "stored_registration_page", "viewer_page", "write_plotly_js"]

#: Point layers a page can show: name -> (legend label, colour, shown at first).
LAYERS: dict[str, tuple[str, str, bool]] = {
    "prior": ("prior P (previous cycle)", "#90a4ae", True),
    "warped": ("warped prior P~", "#2e7d32", True),
    "growth": ("growth points I", "#ef6c00", True),
    "observation": ("observation Q", "#1565c0", True),
    "approximation": ("approximation P~+", "#8e24aa", False),
}

#: File name of plotly's bundle next to pages written with ``plotly_js="directory"``.
PLOTLY_JS_NAME = "plotly.min.js"

#: The plot element's id (the page's tests find it by this id).
PLOT_ID = "tpvp-plot"

_PLANNED = "#d32f2f"
_VISITED = "#000000"
_ROUTE = "#7b1fa2"
_CANDIDATE = "#9e9e9e"


@dataclass(frozen=True)
class _Views:
    candidates: tuple[View, ...]
    visited: tuple[View, ...]
    planned: tuple[View, ...]
    start: View | None


def viewer_page(
    *,
    title: str,
    clouds: Mapping[str, np.ndarray],
    missing: Mapping[str, str] | None = None,
    figures: Mapping[str, str] | None = None,
    notes: Sequence[str] = (),
    candidates: Sequence[View] = (),
    visited: Sequence[str] = (),
    planned: Sequence[str] = (),
    current_view: str | None = None,
    path_metric: str = "euclidean",
    center: Sequence[float] = (0.0, 0.0, 0.0),
    sphere_radius: float | None = None,
    camera: Camera | None = None,
    max_points: int = 20000,
    plotly_js: Literal["inline", "directory"] | str = "inline",
) -> str:
    """The HTML page (a ``str``) of one plan or registration.

    Parameters
    ----------
    title: heading of the page (escaped).
    clouds: layer name (a key of :data:`LAYERS`) -> ``(N, 3)`` cloud, metres, world frame.
    missing: layer name -> why it is not shown (e.g. "pruned by retention"); listed on the page.
    figures: label -> value, shown in a table beside the plot (in the given order).
    notes: further remarks listed beside the plot.
    candidates: every candidate view of the view space (small markers).
    visited: ids of the views captured before planning, in capture order: the first is the
        initial view, the next ones the next-best views.
    planned: ids of the planned views in path order, numbered 1, 2, ... on their frusta.
    current_view: start of the route (default the last visited view).
    path_metric: ``"euclidean"`` or ``"sphere"``: the route is drawn as the robot moves, with
        detour arcs around the ball of ``sphere_radius`` about ``center`` for ``"sphere"``.
    camera: intrinsics giving the frusta their aspect (default the simulated scanner's).
    max_points: layers with more points are randomly down-sampled for display.
    plotly_js: ``"inline"`` (self-contained), ``"directory"`` (``plotly.min.js`` beside it) or
        an absolute URL path (``"/static/plotly-6.0.0.min.js"``) the page loads plotly.js from.
    """
    unknown = (set(clouds) | set(missing or {})) - set(LAYERS)
    if unknown:
        raise ValueError(f"clouds: unknown layers {sorted(unknown)}; choose from {list(LAYERS)}")
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    if path_metric not in ("euclidean", "sphere"):
        raise ValueError(f"path_metric must be 'euclidean' or 'sphere', got {path_metric!r}")
    if plotly_js not in ("inline", "directory") and not _is_url_path(plotly_js):
        raise ValueError(f"plotly_js must be 'inline', 'directory' or a URL path starting with '/', got {plotly_js!r}")
    views = _resolve_views(candidates, visited, planned, current_view)
    import plotly.graph_objects as go

    fig = go.Figure()
    notes, sampled = list(notes), []
    for name, (label, colour, shown) in LAYERS.items():
        if name not in clouds:
            continue
        pts = _checked_cloud(clouds[name], name)
        if not len(pts):
            notes.append(f"{label}: 0 points (nothing to draw)")
            continue
        drawn = _downsample(pts, max_points)
        if len(drawn) < len(pts):
            sampled.append(f"{label}: {len(pts):,} points, {len(drawn):,} drawn (random sample)")
        fig.add_trace(go.Scatter3d(
            x=drawn[:, 0], y=drawn[:, 1], z=drawn[:, 2], mode="markers", name=label,
            marker={"size": 2, "color": colour}, hoverinfo="skip", visible=True if shown else "legendonly"))
    _add_views(fig, views, path_metric, np.asarray(center, dtype=np.float64), sphere_radius, camera or Camera())
    fig.update_layout(
        margin={"l": 0, "r": 0, "t": 0, "b": 0}, paper_bgcolor="white",
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.85)", "itemsizing": "constant"},
        scene={"aspectmode": "data", "xaxis_title": "x (m)", "yaxis_title": "y (m)", "zaxis_title": "z (m)",
               "camera": {"eye": {"x": 1.05, "y": -1.05, "z": 0.7}}},
    )
    plot = fig.to_html(full_html=False, include_plotlyjs=False, div_id=PLOT_ID,
                       default_width="100%", default_height="100%", config={"displaylogo": False})
    return _document(title, plot, figures or {}, notes, sampled, missing or {}, plotly_js)


def plan_figures(*, views: int, visited: int, predicted_coverage: float, solver_status: str,
                 stage_seconds: Mapping[str, float], path_cost: float | None = None,
                 path_metric: str | None = None, flags: Sequence[str] = ()) -> dict[str, str]:
    """The figures table of a plan page (labels -> formatted values).

    ``predicted_coverage`` is a fraction in [0, 1]; ``stage_seconds`` as in
    :attr:`tpvp.cycle.Plan.stage_seconds`.
    """
    out = {"planned views": str(views), "visited views": str(visited),
           "predicted coverage": f"{100.0 * predicted_coverage:.2f} %", "solver status": solver_status}
    if path_cost is not None:
        out["route length"] = f"{path_cost:.2f} m" + (f" ({path_metric})" if path_metric else "")
    for stage, secs in stage_seconds.items():
        out[f"{stage} s"] = f"{secs:.3f}"
    if flags:
        out["flags"] = ", ".join(flags)
    return out


def registration_figures(*, chamfer_before: float, chamfer_after: float, seconds: Mapping[str, float],
                         observation_points: int, approximation_points: int,
                         low_confidence: bool = False) -> dict[str, str]:
    """The figures table of a registration page (Chamfer distances in metres, shown in mm)."""
    out = {"Chamfer before": f"{1000.0 * chamfer_before:.3f} mm", "Chamfer after": f"{1000.0 * chamfer_after:.3f} mm",
           "observation points": f"{observation_points:,}", "approximation points": f"{approximation_points:,}"}
    if low_confidence:
        out["flags"] = "registration_low_confidence"
    for stage, secs in seconds.items():
        out[f"{stage} s"] = f"{secs:.3f}"
    return out


#: The layers of a page drawn from its registration (each named as missing when that is gone).
REGISTRATION_LAYERS = ("warped", "growth", "observation", "approximation")


def stored_registration_page(registration: Mapping, *, title: str, clouds: Mapping[str, np.ndarray],
                             missing: Mapping[str, str] | None = None,
                             plotly_js: Literal["inline", "directory"] | str = "inline") -> str:
    """The page of a registration in its JSON form (the service's ``RegistrationPublic``:
    ``chamfer_before``, ``chamfer_after``, ``observation_points``, ``approximation_points``,
    optional ``seconds`` and ``low_confidence``) with its ``clouds``."""
    figures = registration_figures(
        chamfer_before=registration["chamfer_before"], chamfer_after=registration["chamfer_after"],
        seconds=registration.get("seconds") or {}, observation_points=registration["observation_points"],
        approximation_points=registration["approximation_points"],
        low_confidence=bool(registration.get("low_confidence")))
    return viewer_page(title=title, clouds=clouds, missing=missing, figures=figures, plotly_js=plotly_js)


def split_approximation(approximation: np.ndarray, observation: np.ndarray,
                        warped_points: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The warped prior P~ and the growth points I of ``approximation = P~ u Q u I``.

    The approximation's rows are P~ (``warped_points`` rows: one per prior point), then the
    observation Q, then I. Returns ``(P~ (W, 3), I (K, 3))`` (I empty without inflation: then the
    approximation is P~ alone), or None when the rows are not laid out so.
    """
    a = np.asarray(approximation, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(observation, dtype=np.float64).reshape(-1, 3)
    if warped_points < 0:
        raise ValueError(f"warped_points must be >= 0, got {warped_points}")
    if len(a) == warped_points:
        return a, a[:0]
    head = warped_points + len(o)
    if len(a) < head or not np.array_equal(a[warped_points:head], o):
        return None
    return a[:warped_points], a[head:]


def approximation_layers(approximation: np.ndarray, observation: np.ndarray, *, warped: np.ndarray | None = None,
                         warped_points: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The page layers of an approximation P~+ = P~ u Q u I and its observation Q.

    Give the warped prior P~ itself (``warped``) or only its number of points (``warped_points``,
    the prior's). Returns ``(clouds, missing)`` for :func:`viewer_page`: ``warped``,
    ``observation``, ``approximation`` and ``growth``; a layer that cannot be told apart (the rows
    are not laid out as :func:`split_approximation` expects) is in ``missing`` with the reason.
    """
    if (warped is None) == (warped_points is None):
        raise ValueError("give exactly one of warped and warped_points")
    count = len(warped) if warped is not None else int(warped_points)
    clouds = {"observation": observation, "approximation": approximation}
    parts = split_approximation(approximation, observation, count)
    why = "the approximation is not P~ u Q u I"
    if warped is not None:
        clouds["warped"] = warped
    if parts is None:
        return clouds, ({} if warped is not None else {"warped": why}) | {"growth": why}
    clouds.setdefault("warped", parts[0])
    clouds["growth"] = parts[1]
    return clouds, {}


def plan_scene(view_space: "ViewSpace", *, visited: Sequence[str], current_view: str | None,
               path_metric: str, sphere_radius: float) -> dict:
    """What a plan's page draws besides the plan itself, as JSON-ready data: the candidate views
    (``id``, ``position``, ``orientation`` (x, y, z, w)), the visited ids, the route's start, its
    metric, the view space's centre and the detour radius (metres). Stored beside a plan."""
    return {"candidates": [v.summary() for v in view_space],
            "visited": list(visited), "current_view": current_view or (visited[-1] if visited else None),
            "path_metric": path_metric, "sphere_radius": float(sphere_radius),
            "center": [float(x) for x in view_space.center]}


def stored_plan_page(plan: Mapping, scene: Mapping | None, *, title: str, clouds: Mapping[str, np.ndarray],
                     missing: Mapping[str, str] | None = None,
                     plotly_js: Literal["inline", "directory"] | str = "inline") -> str:
    """The page of a plan in its JSON form (the service's ``PlanPublic``: ``views`` with ``id``,
    ``position``, ``orientation``; ``predicted_coverage``, ``solver_status``, ``stage_seconds``,
    optional ``path`` and ``flags``) and its :func:`plan_scene` (None when it was not kept: then
    only the planned views are drawn, and the page says so)."""
    planned = [_view_of(v) for v in plan["views"]]
    path = plan.get("path")
    if scene is not None:
        candidates = [_view_of(v) for v in scene["candidates"]]
        visited, start = list(scene["visited"]), scene["current_view"]
        metric, center, radius = scene["path_metric"], scene["center"], scene["sphere_radius"]
        notes = []
    else:
        candidates, visited, start = planned, [], None
        metric, center, radius = "euclidean", (0.0, 0.0, 0.0), None
        notes = ["candidate and visited views were not stored with this plan: only the planned views are drawn"]
    figures = plan_figures(
        views=len(planned), visited=len(visited), predicted_coverage=plan["predicted_coverage"],
        solver_status=plan["solver_status"], stage_seconds=plan["stage_seconds"],
        path_cost=None if path is None else path["total_cost"], path_metric=None if path is None else path["metric"],
        flags=plan.get("flags", ()))
    return viewer_page(title=title, clouds=clouds, missing=missing, figures=figures, notes=notes,
                       candidates=candidates, visited=visited, planned=[v.id for v in planned], current_view=start,
                       path_metric=metric, center=center, sphere_radius=radius, plotly_js=plotly_js)


def plan_page(plan: "Plan", view_space: "ViewSpace", *, title: str, prior: np.ndarray | None,
              observation: np.ndarray, visited: Sequence[str], current_view: str | None = None,
              sphere_radius: float | None = None, camera: Camera | None = None, max_points: int = 20000,
              plotly_js: Literal["inline", "directory"] | str = "inline") -> str:
    """The page of a plan computed in this process (:func:`tpvp.cycle.plan_cycle`'s result).

    ``prior`` and ``observation`` are the clouds the plan was computed from; ``visited`` the ids
    passed to :func:`~tpvp.cycle.plan_cycle`; ``sphere_radius`` that of its path settings
    (default the paper's detour radius).
    """
    if plan.registration is not None:
        clouds, missing = approximation_layers(plan.approximation, observation, warped=plan.registration.warped)
    else:
        clouds, missing = {"observation": observation, "approximation": plan.approximation}, {"warped": "no registration"}
    if prior is not None:
        clouds["prior"] = prior
    else:
        missing["prior"] = "no prior (first cycle)"
    figures = plan_figures(views=len(plan.views), visited=len(visited),
                           predicted_coverage=plan.predicted_coverage, solver_status=plan.solver_status,
                           stage_seconds=plan.stage_seconds, path_cost=plan.path_cost,
                           path_metric=plan.path_metric, flags=plan.flags)
    return viewer_page(title=title, clouds=clouds, missing=missing, figures=figures, candidates=list(view_space),
                       visited=visited, planned=plan.view_ids, current_view=current_view,
                       path_metric=plan.path_metric, center=view_space.center,
                       sphere_radius=sphere_radius,
                       camera=camera, max_points=max_points, plotly_js=plotly_js)


def index_page(*, title: str, columns: Sequence[str], rows: Sequence[Sequence[str]],
               links: Sequence[str | None] = (), images: Sequence[str] = (), notes: Sequence[str] = ()) -> str:
    """A plain HTML page: ``images`` (relative paths), then a table of ``rows`` under ``columns``;
    ``links[i]`` (a relative path, or None) makes row ``i``'s first cell a link to that page."""
    if any(len(r) != len(columns) for r in rows):
        raise ValueError(f"rows: every row needs {len(columns)} cells (one per column)")
    head = "".join(f"<th>{escape(c)}</th>" for c in columns)
    body = []
    for i, row in enumerate(rows):
        link = links[i] if i < len(links) else None
        cells = [escape(c) for c in row]
        if link:
            cells[0] = f'<a href="{escape(link)}">{cells[0]}</a>'
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    pictures = "".join(f'<p><img src="{escape(src)}" alt="{escape(src)}" style="max-width:100%"></p>' for src in images)
    remarks = "".join(f"<p>{escape(n)}</p>" for n in notes)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{escape(title)}</title><style>{_CSS}</style></head><body>"
            f"<header><h1>{escape(title)}</h1></header><div style=\"padding: 10px 14px\">{pictures}{remarks}"
            f"<table class=\"index\"><tr>{head}</tr>{''.join(body)}</table></div></body></html>\n")


def write_plotly_js(directory: Path) -> Path:
    """Write plotly's bundle as ``directory/plotly.min.js`` (for ``plotly_js="directory"`` pages)."""
    from plotly.offline import get_plotlyjs

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / PLOTLY_JS_NAME
    path.write_text(get_plotlyjs(), encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# Pieces


def _resolve_views(candidates, visited, planned, current_view) -> _Views:
    by_id = {v.id: v for v in candidates}

    def get(ids: Sequence[str], name: str) -> tuple[View, ...]:
        absent = [i for i in ids if i not in by_id]
        if absent:
            raise ValueError(f"{name}: ids {absent} are not among the candidate views")
        return tuple(by_id[i] for i in ids)

    visited_v, planned_v = get(list(visited), "visited"), get(list(planned), "planned")
    start = get([current_view], "current_view")[0] if current_view else (visited_v[-1] if visited_v else None)
    return _Views(tuple(candidates), visited_v, planned_v, start)


def _view_of(v: Mapping) -> View:
    return View(v["id"], np.asarray(v["position"], dtype=np.float64), np.asarray(v["orientation"], dtype=np.float64))


def _checked_cloud(points, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"clouds[{name!r}] must have shape (N, 3), got {pts.shape}")
    return pts


def _downsample(points: np.ndarray, max_points: int) -> np.ndarray:
    if len(points) > max_points:
        points = points[np.sort(np.random.default_rng(0).choice(len(points), max_points, replace=False))]
    return points.astype(np.float32)


def _frustum_lines(views: Sequence[View], depth: float, camera: Camera) -> np.ndarray:
    """Polylines ``(5 * 9, 3)`` per view, NaN-separated: apex to the 4 corners and the image rectangle."""
    hw, hh = 0.5 * camera.width / camera.fx * depth, 0.5 * camera.height / camera.fy * depth
    corners_cam = np.array([[-hw, -hh, depth], [hw, -hh, depth], [hw, hh, depth], [-hw, hh, depth]])
    out = []
    gap = np.full((1, 3), np.nan)
    for v in views:
        apex = np.asarray(v.position, dtype=np.float64)
        c = corners_cam @ v.rotation.T + apex
        out += [np.array([apex, c[0], c[1], apex, c[2], c[3], apex]), np.array([c[0], c[3]]),
                np.array([c[1], c[2]]), gap]
    return np.vstack(out) if out else np.zeros((0, 3))


def _add_views(fig, views: _Views, metric: str, center: np.ndarray, radius: float | None, camera: Camera) -> None:
    import plotly.graph_objects as go

    if not views.candidates:
        return
    pos = np.array([v.position for v in views.candidates])
    fig.add_trace(go.Scatter3d(
        x=pos[:, 0], y=pos[:, 1], z=pos[:, 2], mode="markers", name="candidate views",
        text=[v.id for v in views.candidates], hovertemplate="view %{text}<extra></extra>",
        marker={"size": 2.5, "color": _CANDIDATE}))
    depth = 0.12 * float(np.median(np.linalg.norm(pos - center, axis=1)))
    if views.start is not None and views.planned:
        route = route_polyline(np.array([v.position for v in (views.start, *views.planned)]), metric=metric,
                               center=center, radius=radius)
        fig.add_trace(go.Scatter3d(x=route[:, 0], y=route[:, 1], z=route[:, 2], mode="lines",
                                   name=f"robot route ({metric})", line={"color": _ROUTE, "width": 4},
                                   hoverinfo="skip"))
    labels = ["initial view"] + ["next-best view"] * (len(views.visited) - 1)
    _add_frusta(fig, views.visited, [f"{lab} {v.id}" for lab, v in zip(labels, views.visited)],
                ["init" if i == 0 else "NBV" for i in range(len(views.visited))],
                "initial + next-best views", _VISITED, depth, camera)
    _add_frusta(fig, views.planned, [f"planned {k}: view {v.id}" for k, v in enumerate(views.planned, 1)],
                [str(k) for k in range(1, len(views.planned) + 1)], "planned views (path order)", _PLANNED,
                depth, camera)


def _add_frusta(fig, views, hover, labels, name, colour, depth, camera) -> None:
    import plotly.graph_objects as go

    if not views:
        return
    lines = _frustum_lines(views, depth, camera)
    fig.add_trace(go.Scatter3d(x=lines[:, 0], y=lines[:, 1], z=lines[:, 2], mode="lines", name=name,
                               legendgroup=name, line={"color": colour, "width": 3}, hoverinfo="skip"))
    # The number sits just behind the camera centre, on the optical axis.
    at = np.array([np.asarray(v.position) - 0.35 * depth * v.forward for v in views])
    fig.add_trace(go.Scatter3d(
        x=at[:, 0], y=at[:, 1], z=at[:, 2], mode="markers+text", name=f"{name}: labels", legendgroup=name,
        showlegend=False, text=labels, hovertext=hover, hoverinfo="text", textposition="middle center",
        textfont={"color": "white", "size": 11}, marker={"size": 11, "color": colour}))


_CSS = """
body { margin: 0; font-family: sans-serif; color: #212121; }
header { padding: 8px 14px; border-bottom: 1px solid #ddd; }
header h1 { font-size: 17px; margin: 0; }
main { display: flex; height: calc(100vh - 42px); }
#tpvp-plot-box { order: 1; flex: 1; min-width: 0; }
aside { order: 2; flex: 0 0 300px; padding: 10px 14px; border-left: 1px solid #ddd; overflow-y: auto; font-size: 13px; }
aside h2 { font-size: 14px; margin: 12px 0 6px; }
table { border-collapse: collapse; width: 100%; }
td { padding: 2px 4px; border-bottom: 1px solid #eee; vertical-align: top; }
td.v { text-align: right; font-variant-numeric: tabular-nums; }
.missing { color: #b71c1c; }
table.index { width: auto; font-size: 13px; }
table.index th { text-align: left; padding: 3px 8px; border-bottom: 2px solid #ccc; }
table.index td { padding: 2px 8px; }
"""


def _is_url_path(value: object) -> bool:
    """True for an absolute path on the page's own origin (``/static/...``), not ``//host/...``."""
    return isinstance(value, str) and value.startswith("/") and not value.startswith("//")


def _document(title: str, plot: str, figures: Mapping[str, str], notes: Sequence[str], sampled: Sequence[str],
              missing: Mapping[str, str], plotly_js: str) -> str:
    if plotly_js == "inline":
        from plotly.offline import get_plotlyjs

        script = f"<script>{get_plotlyjs()}</script>"
    else:
        src = PLOTLY_JS_NAME if plotly_js == "directory" else plotly_js
        script = f'<script src="{escape(src)}"></script>'
    rows = "".join(f'<tr><td>{escape(k)}</td><td class="v">{escape(v)}</td></tr>' for k, v in figures.items())
    side = [f"<h2>Figures</h2><table>{rows}</table>"] if figures else []
    if missing:
        items = "".join(f"<li>{escape(LAYERS[k][0])}: {escape(why)}</li>" for k, why in missing.items())
        side.append(f'<h2 class="missing">Missing layers</h2><ul id="tpvp-missing" class="missing">{items}</ul>')
    if notes:
        side.append("<h2>Notes</h2><ul>" + "".join(f"<li>{escape(n)}</li>" for n in notes) + "</ul>")
    if sampled:
        side.append("<h2>Down-sampled for display</h2><ul>" + "".join(f"<li>{escape(n)}</li>" for n in sampled)
                    + "</ul>")
    side.append("<p>Click a legend entry to hide or show that layer; drag to rotate, scroll to zoom.</p>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{escape(title)}</title><style>{_CSS}</style>{script}</head><body>"
            f"<header><h1>{escape(title)}</h1></header><main><aside>{''.join(side)}</aside>"
            f"<div id=\"tpvp-plot-box\">{plot}</div></main></body></html>\n")
