"""Limited-memory BFGS with a strong-Wolfe line search, for a flat torch vector.

Generic: ``fun(x) -> (loss float, gradient tensor)``. Directions by the two-loop recursion
(Nocedal & Wright, Algorithm 7.4) with the initial scaling ``s.y / y.y``; steps by a line search
meeting the strong Wolfe conditions (Algorithms 3.5, 3.6: bracketing, then sectioning with
safeguarded cubic interpolation).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch

__all__ = ["CurvaturePair", "LineStep", "lbfgs", "strong_wolfe"]

Objective = Callable[[torch.Tensor], tuple[float, torch.Tensor]]


class CurvaturePair(NamedTuple):
    """One L-BFGS memory entry: step ``s``, gradient change ``y`` and ``rho = 1 / y.s``."""

    s: torch.Tensor
    y: torch.Tensor
    rho: float


class LineStep(NamedTuple):
    """A line-search outcome: step length ``t``, ``f`` and ``g`` at ``x + t d``, evaluations spent."""

    t: float
    f: float
    g: torch.Tensor
    evaluations: int


class _Trial(NamedTuple):
    """A point on the search line: step, value, gradient, directional derivative."""

    t: float
    f: float
    g: torch.Tensor
    slope: float


def lbfgs(fun: Objective, x: torch.Tensor, f: float, g: torch.Tensor, steps: int,
          memory: list[CurvaturePair], size: int = 10, budget: int | None = None) -> torch.Tensor:
    """``steps`` limited-memory BFGS iterations from ``x`` (loss ``f``, gradient ``g``).

    ``memory`` holds at most ``size`` :class:`CurvaturePair` entries, updated in place (pass an
    empty list for a fresh history). Without history the step is a gradient step of length
    ``min(1, 1/|g|_1)``. Stops early when the gradient (max-norm) is below 1e-9 or a step moves
    no coordinate by more than 1e-12, or once ``budget`` loss evaluations were spent (None: no
    limit). Returns the new ``x``.
    """
    spent = 0
    for _ in range(steps):
        if budget is not None and spent >= budget:
            break
        if float(g.abs().max()) <= 1e-9:
            break
        if memory:
            direction, t = _two_loop(g, memory), 1.0
        slope = float(torch.dot(g, direction)) if memory else 0.0
        if slope > -1e-20:  # no history, or not a descent direction (rounding): a gradient step
            memory.clear()
            direction, t = -g, min(1.0, 1.0 / float(g.abs().sum()))
            slope = float(torch.dot(g, direction))
        limit = 25 if budget is None else max(1, budget - spent)
        found = strong_wolfe(fun, x, f, g, direction, slope, t, max_evals=limit)
        spent += found.evaluations
        step = found.t * direction
        x = x + step
        y = found.g - g
        ys = float(torch.dot(y, step))
        if ys > 1e-10:
            if len(memory) == size:
                memory.pop(0)
            memory.append(CurvaturePair(step, y, 1.0 / ys))
        converged = float(step.abs().max()) <= 1e-12 or abs(found.f - f) < 1e-12
        f, g = found.f, found.g
        if converged:
            break
    return x


def _two_loop(g: torch.Tensor, memory: list[CurvaturePair]) -> torch.Tensor:
    """The L-BFGS direction ``-H g`` from the curvature pairs (two-loop recursion)."""
    q = -g
    alphas = []
    for pair in reversed(memory):
        a = pair.rho * float(torch.dot(pair.s, q))
        q = q - a * pair.y
        alphas.append(a)
    last = memory[-1]
    q = q * (float(torch.dot(last.s, last.y)) / float(torch.dot(last.y, last.y)))
    for pair, a in zip(memory, reversed(alphas)):
        q = q + (a - pair.rho * float(torch.dot(pair.y, q))) * pair.s
    return q


def strong_wolfe(fun: Objective, x: torch.Tensor, f0: float, g0: torch.Tensor, direction: torch.Tensor,
                 slope0: float, t: float, c1: float = 1e-4, c2: float = 0.9, max_evals: int = 25) -> LineStep:
    """A step ``t`` along ``direction`` meeting the strong Wolfe conditions
    ``f(x + t d) <= f0 + c1 t slope0`` and ``|g(x + t d).d| <= c2 |slope0|``, or the best point
    found within ``max_evals`` evaluations (step 0 when none lowers ``f``)."""
    def at(step: float) -> _Trial:
        f, g = fun(x + step * direction)
        return _Trial(step, f, g, float(torch.dot(g, direction)))

    lo = _Trial(0.0, f0, g0, slope0)
    evals = 0
    hi = None
    while evals < max_evals:  # bracketing
        cur = at(t)
        evals += 1
        if not math.isfinite(cur.f):
            hi = cur
            break
        if cur.f > f0 + c1 * t * slope0 or (evals > 1 and cur.f >= lo.f):
            hi = cur
            break
        if abs(cur.slope) <= -c2 * slope0:
            return LineStep(cur.t, cur.f, cur.g, evals)
        if cur.slope >= 0:
            lo, hi = cur, lo
            break
        previous, lo = lo, cur
        t = _cubic_minimum(previous, cur, t + 0.01 * (t - previous.t), 10 * t)
    else:
        return LineStep(lo.t, lo.f, lo.g, evals)
    while evals < max_evals:  # sectioning
        width = abs(hi.t - lo.t)
        if width * float(direction.abs().max()) < 1e-12:
            break
        left, right = min(lo.t, hi.t), max(lo.t, hi.t)
        if not math.isfinite(hi.f):
            t = 0.5 * (lo.t + hi.t)
        else:
            t = _cubic_minimum(lo, hi, left + 0.1 * width, right - 0.1 * width)
        cur = at(t)
        evals += 1
        if not math.isfinite(cur.f) or cur.f > f0 + c1 * t * slope0 or cur.f >= lo.f:
            hi = cur
        else:
            if abs(cur.slope) <= -c2 * slope0:
                return LineStep(cur.t, cur.f, cur.g, evals)
            if cur.slope * (hi.t - lo.t) >= 0:
                hi = lo
            lo = cur
    if lo.t == 0.0:  # no decrease found: stay
        return LineStep(0.0, f0, g0, evals)
    return LineStep(lo.t, lo.f, lo.g, evals)


def _cubic_minimum(a: _Trial, b: _Trial, lower: float, upper: float) -> float:
    """Minimiser of the cubic through trials ``a`` and ``b`` (values and slopes), clamped to
    ``[lower, upper]`` (their midpoint when the cubic has no minimum)."""
    (t1, f1, d1), (t2, f2, d2) = (a.t, a.f, a.slope), (b.t, b.f, b.slope)
    if t1 == t2:
        return 0.5 * (lower + upper)
    e1 = d1 + d2 - 3 * (f1 - f2) / (t1 - t2)
    disc = e1 * e1 - d1 * d2
    if disc < 0 or not math.isfinite(disc):
        return 0.5 * (lower + upper)
    e2 = math.copysign(math.sqrt(disc), t2 - t1)
    denom = d2 - d1 + 2 * e2
    if denom == 0:
        return 0.5 * (lower + upper)
    t = t2 - (t2 - t1) * (d2 + e2 - e1) / denom
    return min(max(t, lower), upper) if math.isfinite(t) else 0.5 * (lower + upper)
