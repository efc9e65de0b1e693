"""Plans: a plant's planned views, and row plans (one pass over several plants of a crop row).

Both are JSON results under an id the store assigns; a plant keeps its newest plans within its
retention, a tenant its newest :data:`KEEP_ROW_PLANS` row plans.
"""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import delete, func, insert, select

from . import schema as s
from .errors import NotFound
from .priors import get_plant, touch_plant
from .retention import newest_ids, prune_plans, tenant_retention
from .timestamps import aware, utcnow

if TYPE_CHECKING:
    from .backend import Backend

#: Row plans kept per tenant by default (older ones are pruned on insert).
KEEP_ROW_PLANS = 200


@dataclass(frozen=True)
class PlanRecord:
    id: str
    plant_id: str
    created_at: datetime
    result: dict[str, Any]


@dataclass(frozen=True)
class RowPlanRecord:
    id: str
    created_at: datetime
    result: dict[str, Any]


# -- plans of one plant ----------------------------------------------------------------------


def add_plan(db: Backend, tenant: str, plant_id: str, result: dict[str, Any]) -> PlanRecord:
    plan_id = "plan_" + secrets.token_hex(8)
    now = utcnow()
    result = dict(result, id=plan_id, plant_id=plant_id, created_at=now.isoformat())
    with db.transaction() as conn:
        touch_plant(conn, tenant, plant_id, latest_plan_id=plan_id)
        conn.execute(insert(s.plans).values(id=plan_id, tenant=tenant, plant_id=plant_id, created_at=now,
                                            result=json.dumps(result)))
        prune_plans(conn, tenant, plant_id, tenant_retention(db, conn, tenant))
    return PlanRecord(plan_id, plant_id, now, result)


def get_plan(db: Backend, tenant: str, plant_id: str, plan_id: str) -> PlanRecord:
    query = select(s.plans).where(*s.of_plant(s.plans, tenant, plant_id), s.plans.c.id == plan_id)
    with db.read() as conn:
        row = conn.execute(query).first()
    if row is None:
        raise NotFound("plan", plan_id)
    return _plan(row)


def list_plans(db: Backend, tenant: str, plant_id: str, *, limit: int | None = None,
               offset: int = 0) -> tuple[list[PlanRecord], int]:
    """The plant's plans, newest first, from ``offset`` on (at most ``limit``), and how many it has."""
    get_plant(db, tenant, plant_id)
    c = s.plans.c
    where = s.of_plant(s.plans, tenant, plant_id)
    with db.read() as conn:
        count = conn.execute(select(func.count()).select_from(s.plans).where(*where)).scalar_one()
        rows = conn.execute(select(s.plans).where(*where).order_by(c.created_at.desc(), c.id)
                            .limit(limit).offset(offset))
        return [_plan(x) for x in rows], count


def _plan(row: Any) -> PlanRecord:
    return PlanRecord(row.id, row.plant_id, aware(row.created_at), json.loads(row.result))


# -- row plans -------------------------------------------------------------------------------


def add_row_plan(db: Backend, tenant: str, result: dict[str, Any], *,
                 keep: int | None = KEEP_ROW_PLANS) -> RowPlanRecord:
    """Store a row plan of ``tenant``; only its newest ``keep`` row plans stay (None: all)."""
    plan_id = "rowplan_" + secrets.token_hex(8)
    now = utcnow()
    result = dict(result, id=plan_id, created_at=now.isoformat())
    c = s.row_plans.c
    with db.transaction() as conn:
        conn.execute(insert(s.row_plans).values(id=plan_id, tenant=tenant, created_at=now, result=json.dumps(result)))
        if keep is not None:
            kept = newest_ids(conn, s.row_plans, (c.tenant == tenant,), keep=keep)
            conn.execute(delete(s.row_plans).where(c.tenant == tenant, c.id.not_in(kept)))
    return RowPlanRecord(plan_id, now, result)


def get_row_plan(db: Backend, tenant: str, plan_id: str) -> RowPlanRecord:
    c = s.row_plans.c
    with db.read() as conn:
        row = conn.execute(select(s.row_plans).where(c.tenant == tenant, c.id == plan_id)).first()
    if row is None:
        raise NotFound("row_plan", plan_id)
    return _row_plan(row)


def list_row_plans(db: Backend, tenant: str, *, limit: int, offset: int) -> tuple[list[RowPlanRecord], int]:
    """The tenant's row plans, newest first, and their total count."""
    c = s.row_plans.c
    with db.read() as conn:
        count = conn.execute(select(func.count()).select_from(s.row_plans).where(c.tenant == tenant)).scalar()
        rows = conn.execute(select(s.row_plans).where(c.tenant == tenant)
                            .order_by(c.created_at.desc(), c.id).limit(limit).offset(offset))
        return [_row_plan(x) for x in rows], int(count or 0)


def _row_plan(row: Any) -> RowPlanRecord:
    return RowPlanRecord(row.id, aware(row.created_at), json.loads(row.result))
