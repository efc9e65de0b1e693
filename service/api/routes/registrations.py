"""Registrations: the prior warped onto an observation, then inflated into an approximation."""

from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(prefix="/plants", tags=["registrations"])
