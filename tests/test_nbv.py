"""Next-best view: scenes where one view obviously reveals the most; visited views never proposed."""

import numpy as np
import pytest

from tpvp import nbv
from tpvp.errors import PlanningError
from tpvp.viewspace import from_positions

R = 0.4


def plate(axis_a, axis_b, fixed_axis, fixed, half=0.03, step=0.002):
    """Points of a square plate on the plane ``fixed_axis = fixed`` (metres)."""
    u, v = np.meshgrid(np.arange(-half, half + 1e-9, step), np.arange(-half, half + 1e-9, step))
    pts = np.zeros((u.size, 3))
    pts[:, axis_a], pts[:, axis_b], pts[:, fixed_axis] = u.ravel(), v.ravel(), fixed
    return pts


def views(*names):
    directions = {"top": (0, 0, 1), "bottom": (0, 0, -1), "px": (1, 0, 0), "py": (0, 1, 0),
                  "ny": (0, -1, 0)}
    return from_positions(R * np.array([directions[n] for n in names], dtype=float), ids=list(names))


def test_prior_guided_picks_the_view_facing_the_unobserved_plate():
    observed = plate(0, 1, 2, 0.0)  # horizontal plate, already scanned from the top
    unseen = plate(1, 2, 0, 0.05)  # vertical plate facing +x, edge-on from the top
    space = views("top", "px", "py", "bottom")
    choice = nbv.prior_guided(np.vstack([observed, unseen]), observed, space, ["top"])
    assert choice.view_id == "px"
    assert set(choice.gains) == {"px", "py", "bottom"}
    assert choice.gain == max(choice.gains.values()) > 2 * max(choice.gains["py"], choice.gains["bottom"])


def cup(half=0.03, height=0.06, step=0.002):
    """An upside-down cup: a roof at z = height/2 and four walls, open at the bottom."""
    roof = plate(0, 1, 2, height / 2, half, step)
    z = np.arange(-height / 2, height / 2 + 1e-9, step)
    s = np.arange(-half, half + 1e-9, step)
    a, b = np.meshgrid(s, z)
    walls = [np.column_stack([np.full(a.size, x), a.ravel(), b.ravel()]) for x in (-half, half)]
    walls += [np.column_stack([a.ravel(), np.full(a.size, y), b.ravel()]) for y in (-half, half)]
    return np.vstack([roof, *walls])


def test_information_gain_looks_into_the_open_side():
    space = views("top", "px", "py", "bottom")
    choice = nbv.information_gain(cup(), space, ["top"], margin=0.01)
    assert choice.view_id == "bottom"
    assert choice.gains["bottom"] > 2 * max(choice.gains["px"], choice.gains["py"])


def test_occupancy_map_carves_what_the_visited_view_sees():
    points = plate(0, 1, 2, 0.0)
    space = views("top", "bottom")
    occupancy = nbv.occupancy_map(points, space, ["top"], margin=0.008)
    assert len(occupancy.occupied) > 0
    # from the top, the space above the plate is free and the space under it unknown
    assert (occupancy.unknown[:, 2] < 0).all()
    under = (np.abs(occupancy.unknown[:, 0]) < 0.028) & (np.abs(occupancy.unknown[:, 1]) < 0.028)
    assert under.sum() > 0.8 * len(occupancy.unknown[np.abs(occupancy.unknown[:, 0]) < 0.028])
    nothing_visited = nbv.occupancy_map(points, space, [], margin=0.008)
    assert len(nothing_visited.unknown) > len(occupancy.unknown)


@pytest.mark.parametrize("method", ["prior_guided", "information_gain"])
def test_visited_views_are_never_proposed(method):
    space = views("top", "px", "py", "bottom", "ny")
    scene = cup()
    visited = ["top"]
    while len(visited) < len(space):
        if method == "prior_guided":
            choice = nbv.prior_guided(scene, scene[:50], space, visited)
        else:
            choice = nbv.information_gain(scene, space, visited, margin=0.01)
        assert choice.view_id not in visited
        assert not set(choice.gains) & set(visited)
        visited.append(choice.view_id)
    with pytest.raises(PlanningError):
        nbv.information_gain(scene, space, visited)
    with pytest.raises(PlanningError):
        nbv.prior_guided(scene, scene, space, visited)


@pytest.mark.parametrize("method", ["prior_guided", "information_gain"])
def test_forbidden_views_are_never_proposed(method):
    space = views("top", "px", "py", "bottom", "ny")
    scene = cup()
    choose = (lambda **kw: nbv.next_best_view(method, scene, scene[:50], space, ["top"], **kw))
    free = choose()
    barred = choose(forbidden=[free.view_id])
    rest = {k: v for k, v in free.gains.items() if k != free.view_id}
    assert free.view_id not in barred.gains and barred.gains == pytest.approx(rest)
    assert barred.view_id == max(rest, key=rest.get)
    with pytest.raises(PlanningError, match="every view of the view space is visited or forbidden"):
        choose(forbidden=["px", "py", "bottom", "ny"])
    with pytest.raises(ValueError, match="forbidden: view id 'nope' is not in view space"):
        choose(forbidden=["nope"])


def test_unknown_visited_id_and_bad_clouds_are_value_errors():
    space = views("top", "px")
    with pytest.raises(ValueError, match="visited"):
        nbv.information_gain(cup(), space, ["nope"])
    with pytest.raises(ValueError, match="observation"):
        nbv.prior_guided(cup(), np.zeros((0, 3)), space, [])
    with pytest.raises(ValueError, match="voxel_size"):
        nbv.prior_guided(cup(), cup(), space, [], voxel_size=0.0)
