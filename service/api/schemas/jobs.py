"""Query jobs and their results."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

JobStatus = Literal["queued", "running", "succeeded", "failed"]


class PlaceHit(BaseModel):
    place_id: int
    traversal: str
    window_index: int
    window_id: str | None
    pose: list[float] = Field(description="the place's ego -> world pose, row-major 4x4")
    timestamp: float
    distance: float = Field(description="squared L2 distance between the descriptors (ascending)")
    score: float = Field(description="cosine similarity, 1 - distance / 2")


class JobResult(BaseModel):
    places: list[PlaceHit] | None = Field(None, description="top-k places, nearest first (query jobs)")
    descriptor: list[float] | None = Field(None, description="the query's descriptor (query jobs)")
    place_id: int | None = Field(None, description="the place written (ingest jobs)")
    timings: dict[str, float] = Field(default_factory=dict)
    n_gaussians: int = 0
    attempt: int = Field(description="the attempt whose result this is")


class JobOut(BaseModel):
    id: str
    url: str
    kind: Literal["query", "ingest"]
    map: str
    status: JobStatus
    progress: float
    stage: str
    attempts: int
    error: str | None
    created_at: float
    finished_at: float | None
    result: JobResult | None


class DescriptorQuery(BaseModel):
    descriptor: list[float] = Field(min_length=1, description="computed on board with the map's pipeline")
    k: int | None = Field(None, ge=1, description="default: the server's default_k")
    model_id: str | None = Field(None, max_length=64, description=(
        "the model that computed the descriptor (`GET /v1/admin/maps/{map}` shows the map's); another model "
        "than the map's is a 409. Recommended: without it nothing checks that the descriptors are comparable"))


class DescriptorQueryResult(BaseModel):
    places: list[PlaceHit]
