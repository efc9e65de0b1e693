"""Plans: one planning cycle (set cover over the approximation, optional path), and the NBV."""

from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(prefix="/plants", tags=["plans"])
