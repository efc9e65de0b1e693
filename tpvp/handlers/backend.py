"""What every request handler works with: a storage, a way to compute, the request limits and
the config the overrides merge onto."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Awaitable, Callable, Mapping, TypeVar

import numpy as np

from tpvp.limits import MAX_ROW_PLANTS, MAX_VIEWS

from .config import request_config
from .storage import PlanningStorage

if TYPE_CHECKING:  # the planner (torch) loads on first use
    from tpvp.cycle import PlannerConfig

__all__ = ["Backend", "Compute", "Limits", "run_here", "run_now"]

T = TypeVar("T")

#: ``compute(fn, *args, **kwargs)``: the result of ``fn(*args, **kwargs)``, wherever it runs. The
#: handlers pass top-level library functions and picklable arguments, so that a server can run
#: them in a planning process.
Compute = Callable[..., Awaitable[Any]]


async def run_here(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """The :data:`Compute` of the calling process: ``fn(*args, **kwargs)`` now."""
    return fn(*args, **kwargs)


def run_now(handling: Awaitable[T]) -> T:
    """The result of a handler whose storage and compute never wait (the in-process backend's:
    :func:`run_here`), without an event loop: the coroutine runs to its end in one step, so it
    works inside a running loop too (a notebook)."""
    steps = handling.__await__()
    try:
        steps.send(None)
    except StopIteration as done:
        return done.value
    steps.close()
    raise RuntimeError("the handler waited on its storage or compute: await it in an event loop instead")


@dataclass(frozen=True)
class Limits:
    """The limits of one request: ``max_seconds``, its compute-time limit (a time limit it
    sets may not exceed it; None: no limit), and the most views and row plants it may hold."""

    max_seconds: float | None = None
    max_views: int = MAX_VIEWS
    max_row_plants: int = MAX_ROW_PLANTS


@dataclass(frozen=True)
class Backend:
    """A handler's ``storage``, its ``compute`` (default: in this process), its ``limits`` and the
    ``base`` :class:`~tpvp.cycle.PlannerConfig` a request's overrides merge onto (None: the
    default profile)."""

    storage: PlanningStorage
    compute: Compute = run_here
    limits: Limits = field(default_factory=Limits)
    base: PlannerConfig | None = None

    def config(self, overrides: Mapping[str, Any] | None) -> PlannerConfig:
        """The request's :class:`~tpvp.cycle.PlannerConfig` (:func:`tpvp.handlers.request_config`)."""
        return request_config(overrides, base=self.base, max_seconds=self.limits.max_seconds)

    async def observation(self, plant_id: str, observation: np.ndarray | None, scan_id: str | None) -> np.ndarray:
        """The request's observation: the fused points of scan ``scan_id`` when it names one."""
        if scan_id is not None:
            return await self.storage.scan_observation(plant_id, scan_id)
        if observation is None:
            raise ValueError("give exactly one of observation or scan_id")
        return observation
