"""Inputs of a row plan that the service and the SDK derive the same way (one place).

- :func:`plant_position`: where a plant stands when the caller does not say: its prior's
  centroid in x and y, its lowest point in z (the stem's base of a plant standing on z = 0);
- :func:`row_space`: the row's candidate views (:func:`tpvp.rows.row_view_space`) from the wire
  parameters, the plants' positions and priors (the clearance keeps views off every prior point);
- :func:`row_settings`: the :class:`~tpvp.rows.RowConfig` fields a request sets, and whose
  coverage target applies (the request's own, else a planner override's, else the row's default).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.viewspace import HeightBand, ViewSpace

__all__ = ["ROW_FIELDS", "plant_position", "row_settings", "row_space"]

#: The :class:`~tpvp.rows.RowConfig` fields a row request may set by name (besides ``monotone``).
ROW_FIELDS = ("target_coverage", "split_distance", "overlap_distance")


def plant_position(prior: np.ndarray) -> np.ndarray:
    """(3,) metres: the centroid's x and y of ``prior (N, 3)`` and its lowest z."""
    prior = validate_points(prior, "prior")
    return np.array([prior[:, 0].mean(), prior[:, 1].mean(), prior[:, 2].min()])


def row_space(params: Mapping[str, Any], positions: np.ndarray, priors: Sequence[np.ndarray]) -> ViewSpace:
    """:func:`tpvp.rows.row_view_space` of ``params`` (``width``, ``height``, ``margin``, ``side``,
    ``aim_z``, ``n``, ``bands`` as mappings or :class:`HeightBand`, ``clearance``, ``seed``)
    around plants at ``positions (P, 3)`` with ``priors``; the clearance is kept from the priors."""
    from tpvp.rows import row_view_space

    options = dict(params)
    bands = [b if isinstance(b, HeightBand) else HeightBand(**b) for b in options.pop("bands", None) or ()]
    aim_z = options.pop("aim_z", None)
    return row_view_space(
        np.asarray(positions, dtype=np.float64).reshape(-1, 3), width=float(options.pop("width")),
        height=tuple(options.pop("height")), aim_z=None if aim_z is None else tuple(aim_z), bands=bands,
        points=np.vstack(list(priors)), **options)


def row_settings(fields: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The :class:`~tpvp.rows.RowConfig` fields of a row request: those of :data:`ROW_FIELDS`
    that ``fields`` gives (not None). With no ``target_coverage`` of its own but a planner
    override ``{"setcover": {"target_coverage": t}}`` in ``overrides``, the request asked for
    ``t`` per plant: ``target_coverage=None`` (the planner's target) instead of the row's default."""
    out = {name: fields[name] for name in ROW_FIELDS if fields.get(name) is not None}
    setcover = (overrides or {}).get("setcover")
    if "target_coverage" not in out and isinstance(setcover, Mapping) and setcover.get("target_coverage") is not None:
        out["target_coverage"] = None
    return out
