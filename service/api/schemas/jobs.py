"""Query jobs and their results."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

JobStatus = Literal["queued", "running", "succeeded", "failed"]
#: the most places one query returns (a server may set a lower ``max_k``)
K_MAX = 100


class PlaceHit(BaseModel):
    place_id: int
    traversal: str
    window_index: int
    window_id: str | None
    pose: list[float] = Field(description="the place's ego -> world pose, row-major 4x4 (translation in metres)")
    timestamp: float = Field(description="the place's current frame, UNIX seconds")
    descriptor_distance_sq: float = Field(description=(
        "squared Euclidean distance between the unit descriptors, in [0, 4], ascending; no unit (not metres)"))
    distance: float = Field(deprecated=True, description="the same value as descriptor_distance_sq (its former name)")
    score: float = Field(description="cosine similarity of the descriptors, 1 - descriptor_distance_sq / 2, in "
                                     "[-1, 1]; higher is nearer")


class JobResult(BaseModel):
    places: list[PlaceHit] | None = Field(None, description="top-k places, nearest first (query jobs)")
    descriptor: list[float] | None = Field(None, description="the query's descriptor (query jobs)")
    place_id: int | None = Field(None, description="the place written (ingest jobs)")
    timings: dict[str, float] = Field(default_factory=dict, description="seconds per pipeline stage")
    n_gaussians: int = 0
    attempt: int = Field(description="the attempt whose result this is")


class JobOut(BaseModel):
    id: str
    url: str
    kind: Literal["query", "ingest"]
    map: str
    status: JobStatus
    progress: float = Field(description="fraction done, 0 to 1")
    stage: str
    attempts: int
    error: str | None
    created_at: float = Field(description="UNIX seconds")
    finished_at: float | None = Field(description="UNIX seconds")
    result: JobResult | None


class DescriptorQuery(BaseModel):
    descriptor: list[float] = Field(min_length=1, description="computed on board with the map's pipeline")
    k: int | None = Field(None, ge=1, le=K_MAX, description="places to return; default the server's default_k (10)")
    model_id: str | None = Field(None, max_length=64, description=(
        "the model that computed the descriptor (`GET /v1/admin/maps/{map}` shows the map's); another model "
        "than the map's is a 409. Recommended: without it nothing checks that the descriptors are comparable"))


class DescriptorQueryResult(BaseModel):
    places: list[PlaceHit]
