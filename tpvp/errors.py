"""The small domain error tree of the library.

Bad arguments raise :class:`ValueError` (or a subclass) naming the argument. Failures of a
well-formed planning problem raise a :class:`TPVPError` subclass. Each class carries the
machine-readable ``code`` its failures are reported under and whether a retry may cure them
(``retryable``); :func:`error_code` reads both, so the service and the SDK's in-process backend
report a library failure the same way (the service's one table of HTTP statuses builds on it).
"""

from __future__ import annotations

from typing import Any


class TPVPError(Exception):
    """Base class of the failures of a well-formed request."""

    code = "tpvp_error"
    retryable = False


class CloudFormatError(ValueError):
    """A point-cloud file or buffer is unreadable, truncated or of an unknown format."""

    code = "invalid_cloud"
    retryable = False


class InputError(ValueError):
    """Input the library refuses for a reason a caller may want to tell apart: ``code`` says which
    (``"too_many_views"``, ``"too_many_points"``, ``"implausible_extent"``, ``"invalid_views"``);
    ``details`` holds the measured values where they help (JSON-ready)."""

    retryable = False

    def __init__(self, message: str, code: str = "invalid_input", details: Any = None) -> None:
        super().__init__(message)
        self.code = code
        self.details = details

    def __reduce__(self):  # the code and details survive pickling (the service's worker processes)
        return (type(self), (str(self), self.code, self.details))


class RegistrationError(TPVPError):
    """The non-rigid registration could not produce a trustworthy warp."""

    code = "registration_failed"


class PlanningError(TPVPError):
    """A view-planning problem has no usable answer (e.g. every view is forbidden)."""

    code = "planning_failed"


class MotionPlanningError(PlanningError):
    """No collision-free joint-space move (or route of moves) for an arm was found: an end
    configuration is itself invalid, or the motion planner ran out of time."""


class SolverError(PlanningError):
    """An optimisation back end (CP-SAT, routing) failed."""

    code = "solver_failed"
    retryable = True


def error_code(exc: BaseException) -> tuple[str, bool] | None:
    """``(code, retryable)`` of a library failure: a :class:`TPVPError` or any ``ValueError``
    (``"invalid_input"`` unless its class says otherwise); None for anything else."""
    if isinstance(exc, (TPVPError, CloudFormatError, InputError)):
        return exc.code, exc.retryable
    return ("invalid_input", False) if isinstance(exc, ValueError) else None
