"""The planning requests, one handler each, for the service and the SDK's in-process backend.

A handler takes a typed request and a :class:`Backend` (a :class:`PlanningStorage`, how to
compute, the request limits, the base config) and returns a typed result; it checks what can
be checked before any heavy work, computes through ``backend.compute`` (top-level library
functions and picklable arguments, so that the service runs them in its planning processes)
and raises the library's errors (:mod:`tpvp.errors`, and :class:`RecordNotFound` for a record
a request needs that is not stored). It knows nothing of HTTP: the service maps those errors to
status codes in one table, the in-process backend to the same status errors.

- :func:`register`: a prior registered onto an observation or a scan, stored;
- :func:`plan`: one cycle from a stored registration or a new one;
- :func:`next_best_view`, :func:`path`;
- :func:`plan_row`, :func:`row_next_best_view`: crop rows;
- :func:`request_config`: a request's config overrides as a bounded planner config;
- :func:`idempotent`: a result kept per idempotency key.

Handlers are coroutines: a server awaits them, the in-process backend runs them with
:func:`run_now`. Importing this package loads none of the heavy library modules.
"""

from .backend import Backend, Compute, Limits, run_here, run_now
from .candidates import Candidates, request_candidates
from .config import request_config, with_path_metric
from .nbv import ChosenView, NBVRequest, next_best_view
from .paths import ArmPath, PathRequest, path
from .plans import PlanRequest, Planned, approximate_and_plan, plan
from .registrations import RegisterRequest, Registered, register, store_registration
from .rows import RowChosenView, RowMember, RowNBVRequest, RowPlanned, RowPlanRequest, plan_row, row_next_best_view
from .storage import (IdempotencyStorage, PlanningStorage, Record, RecordNotFound, StoredPrior, StoredRegistration,
                      StoredResult, idempotent)

__all__ = [
    "ArmPath", "Backend", "Candidates", "ChosenView", "Compute", "IdempotencyStorage", "Limits",
    "NBVRequest", "PathRequest", "PlanRequest", "Planned", "PlanningStorage", "Record", "RecordNotFound",
    "RegisterRequest", "Registered", "RowChosenView", "RowMember", "RowNBVRequest", "RowPlanRequest", "RowPlanned",
    "StoredPrior", "StoredRegistration", "StoredResult", "approximate_and_plan", "idempotent", "next_best_view",
    "path", "plan", "plan_row", "register", "request_candidates", "request_config", "row_next_best_view", "run_here",
    "run_now", "store_registration", "with_path_metric",
]
