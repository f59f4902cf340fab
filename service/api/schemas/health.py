"""Liveness, readiness and recall reports."""

from __future__ import annotations

from pydantic import BaseModel, Field


class Liveness(BaseModel):
    status: str


class Check(BaseModel):
    ok: bool
    detail: str


class Readiness(BaseModel):
    ready: bool
    checks: dict[str, Check] = Field(description="database, index, model, keys, executor")


class RecallReport(BaseModel):
    map: str
    traversal: str
    radius_m: float
    queries: int = Field(description="described windows of the query traversal")
    evaluated: int = Field(description="queries with a database place within the radius (the others are skipped)")
    recall: dict[str, float] = Field(description="AR@N in percent, e.g. {'1': 87.5, '5': ..., '10': ...}")
    curve: list[float] = Field(description="AR@N in percent for N = 1, 2, ...")
