"""Maps, traversals and places at the API edge."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
#: the largest id the store holds (int64); larger integers in a path or query are a 422, not an overflow.
MAX_ID = 2**63 - 1
#: the largest window index of a traversal (a window a second for almost four months).
MAX_WINDOW_INDEX = 10_000_000
TraversalRole = Literal["database", "query"]


class MapCreate(BaseModel):
    name: str = Field(pattern=NAME_PATTERN, description="letters, digits, '.', '_', '-'; up to 64 characters")
    descriptor_dim: int | None = Field(None, ge=1, le=16384, description="default: the server's pipeline (256)")
    description: str = Field("", max_length=2000)
    model_id: str | None = Field(None, max_length=64, description=(
        "the model whose descriptors the map will hold (e.g. `fast-cpu-614d468f7d3943be`); default: the "
        "server's model. Another model than the server's is a 409."))


class MapOut(BaseModel):
    name: str
    descriptor_dim: int
    model_id: str | None = Field(description=(
        "the model whose descriptors the map holds (`<pipeline>-<16 hex>`: a hash of the weights, the model "
        "and voxel settings, the pipeline configuration and the window size); null until first bound"))
    description: str
    created_at: float = Field(description="UNIX seconds")
    traversals: int
    places: int
    searchable: int = Field(description="places in the search index (those of database traversals)")


class MapList(BaseModel):
    maps: list[MapOut]


class DatasetSource(BaseModel):
    """A traversal of a gspr dataset on the server's disk (``gspr.data.dataset``), read by the workers."""

    path: str = Field(max_length=4096, pattern=r"^[^\x00]*$", description=(
        "a recording under one of the server's dataset roots: a gspr dataset (dataset.json), a nuScenes devkit tree, "
        "a KITTI odometry sequence or a LiDAR sequence (velodyne/ + poses.txt)"))
    traversal: str | None = Field(None, description="traversal (or nuScenes scene) in the recording; default: the "
                                                    "one named like this one, or a recording's only one")
    window_size: int = Field(3, ge=1, le=9, description="frames per window (GSPR: 3)")


class TraversalCreate(BaseModel):
    name: str = Field(pattern=NAME_PATTERN)
    role: TraversalRole = Field(
        "database", description="database: its places are searchable; query: kept with poses to evaluate recall"
    )
    source: DatasetSource | None = Field(None, description="ingest from a server-side dataset; else upload windows")


class WindowCounts(BaseModel):
    queued: int = 0
    running: int = 0
    succeeded: int = 0
    failed: int = 0


class FailedWindow(BaseModel):
    window_index: int
    error: str | None


class TraversalOut(BaseModel):
    name: str
    role: TraversalRole
    source: DatasetSource | None
    expected_windows: int | None
    windows: WindowCounts
    places: int
    progress: float = Field(description="described windows / known windows, 0 to 1")
    next_index: int = Field(description="first window index not yet received (resume an upload from here)")
    failed_windows: list[FailedWindow] = Field(description="up to 20 failed windows with their errors")
    created_at: float = Field(description="UNIX seconds")


class TraversalList(BaseModel):
    traversals: list[TraversalOut]


class WindowAccepted(BaseModel):
    window_index: int
    job_id: str
    status: str
    created: bool = Field(description="false when this window had been received before (idempotent)")


class WindowBatchAccepted(BaseModel):
    windows: list[WindowAccepted]
    traversal_url: str


class PlaceDescriptorIn(BaseModel):
    window_index: int = Field(ge=0, le=MAX_WINDOW_INDEX)
    window_id: str | None = Field(None, max_length=256)
    timestamp: float = Field(description="UNIX seconds of the window's current frame")
    pose: list[float] = Field(min_length=16, max_length=16, description="ego -> world, row-major 4x4 (metres)")
    descriptor: list[float] = Field(min_length=1, description="the pipeline's descriptor; normalised on arrival")


class PlaceDescriptorBatch(BaseModel):
    places: list[PlaceDescriptorIn] = Field(min_length=1)
    model_id: str | None = Field(None, max_length=64, description=(
        "the model that computed the descriptors; another model than the map's is a 409 (an unbound map is "
        "bound to it)"))


class PlaceBatchAccepted(BaseModel):
    created: int
    unchanged: int


class PlaceOut(BaseModel):
    id: int
    map: str
    traversal: str
    window_index: int
    window_id: str | None
    timestamp: float = Field(description="UNIX seconds of the window's current frame")
    pose: list[float] = Field(description="ego -> world, row-major 4x4 (translation in metres)")
    descriptor: list[float] | None = Field(None, description="present with ?descriptor=true")


#: places one page of ``GET /v1/maps/{map}/places`` holds at most
PLACES_PAGE_MAX = 1000


class PlacePage(BaseModel):
    places: list[PlaceOut] = Field(description="in ascending id order")
    next_start: int | None = Field(description="pass as ?start= for the next page; null after the last page")
