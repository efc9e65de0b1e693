"""The small domain error tree of the library.

Bad arguments raise :class:`ValueError` (or a subclass) naming the argument. Failures of a
well-formed planning problem raise a :class:`TPVPError` subclass, so the service can map each
to one status code in one place.
"""


class TPVPError(Exception):
    """Base class of the failures of a well-formed request."""


class CloudFormatError(ValueError):
    """A point-cloud file or buffer is unreadable, truncated or of an unknown format."""


class RegistrationError(TPVPError):
    """The non-rigid registration could not produce a trustworthy warp."""


class PlanningError(TPVPError):
    """A view-planning problem has no usable answer (e.g. every view is forbidden)."""


class SolverError(PlanningError):
    """An optimisation back end (CP-SAT, routing) failed."""
