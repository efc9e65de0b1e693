"""Inputs of a row plan that the service and the SDK derive the same way (one place).

- :func:`plant_position`: where a plant stands when the caller does not say: its prior's
  centroid in x and y, its lowest point in z (the stem's base of a plant standing on z = 0);
- :func:`row_space`: the row's candidate views (:func:`tpvp.rows.row_view_space`) from the wire
  parameters, the plants' positions and priors (the clearance keeps views off every prior point).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from tpvp.data.readers import validate_points
from tpvp.viewspace import HeightBand, ViewSpace

__all__ = ["plant_position", "row_space"]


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
