"""Query jobs and their results."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

JobStatus = Literal["queued", "running", "succeeded", "failed"]
#: the most places one query returns (a server may set a lower ``max_k``)
K_MAX = 100


class HitVerification(BaseModel):
    """Geometric verification of one hit (window queries): registration of the query's local map to the place's."""

    verified: bool
    reason: str | None = Field(None, description="why the hit is unverified (no or corrupt geometry, too few points)")
    fitness: float | None = Field(None, description="fraction of the query's points within the inlier distance")
    rmse_m: float | None = Field(None, description="inlier RMSE, metres")
    inliers: int | None = None
    relative_transform: list[float] | None = Field(None, description=(
        "query ego -> place ego, row-major 4x4: the query's pose in the place's frame"))
    estimated_pose: list[float] | None = Field(None, description=(
        "the query's estimated ego -> world pose (the place's pose composed with relative_transform), row-major 4x4"))
    covariance: list[float] | None = Field(None, description=(
        "6x6 row-major covariance of the relative transform, order rx, ry, rz (rad), tx, ty, tz (m)"))
    refined: bool | None = Field(None, description=(
        "true: the pose of the fine ICP at full resolution; false: the coarse ICP's pose (a hit too far below the "
        "best fit to contend for the answer is not refined), with the covariance of the coarse clouds"))
    neighbour_of: int | None = Field(None, description=(
        "set when retrieval did not return this place: the neighbour search registered it because it lies nearer "
        "the pose verified through that place than any place verified before"))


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
    verification: HitVerification | None = Field(None, description=(
        "window queries: the hit's geometric verification (hits are then ranked by it, verified first)"))


class JobResult(BaseModel):
    places: list[PlaceHit] | None = Field(None, description="top-k places, nearest first (query jobs)")
    descriptor: list[float] | None = Field(None, description="the query's descriptor (query jobs)")
    match: Literal["confident", "ambiguous", "unknown"] | None = Field(None, description=(
        "window queries with verification: confident (one place fits well and nothing elsewhere comes close), "
        "ambiguous, or unknown (no candidate fits: an unmapped place)"))
    match_reason: str | None = None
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
        "the model that computed the descriptor (`gspr describe` prints it; `GET /v1/admin/maps/{map}` shows the "
        "map's); required once the map holds descriptors of a model (422 without it), another model than the "
        "map's is a 409"))
    geometry: str | None = Field(None, max_length=120_000, description=(
        "optional: the window's compact local map (gspr.verify.encode_geometry of extract_geometry, <= 64 KB), "
        "base64; with it the top places are verified and re-ranked as for window queries"))


class DescriptorQueryResult(BaseModel):
    places: list[PlaceHit]
    match: Literal["confident", "ambiguous", "unknown"] | None = Field(None, description=(
        "with a geometry in the query: the verification verdict (as for window queries)"))
    match_reason: str | None = None
