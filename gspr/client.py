"""A small typed client of the gspr HTTP API (httpx), for vehicles, map teams and scripts.

It encodes windows in the reference msgpack form (gspr.data.codec), retries what is safe to retry and makes
the rest safe: every POST carries an ``Idempotency-Key`` that its retries reuse, so a request whose answer
was lost is not done twice. Errors come back as :class:`ApiError` with the status and the field the server
named. Answers are frozen dataclasses mirroring the spec (openapi/openapi.json).

    with Client("http://127.0.0.1:8000", api_key="...") as c:
        job = c.query("my-map", window, k=5)       # a SensorWindow; waits for the result
        for hit in job.places:
            print(hit.place_id, hit.score)
"""

from __future__ import annotations

import random
import time
import uuid
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, Iterator, Literal, Sequence

import httpx
import numpy as np

if TYPE_CHECKING:
    from gspr.data.window import SensorWindow

MSGPACK = "application/msgpack"
Role = Literal["database", "query"]


@dataclass(frozen=True)
class RetryPolicy:
    """Which failures are retried and how long to wait: connection errors, 502/503/504, and 409 for an
    Idempotency-Key whose first request is still in progress. Waits double from ``backoff_s`` (with jitter),
    or follow the server's Retry-After, capped at ``max_backoff_s``."""

    attempts: int = 5
    backoff_s: float = 0.5
    max_backoff_s: float = 10.0
    statuses: tuple[int, ...] = (502, 503, 504)


class ApiError(Exception):
    """A non-2xx answer: its status, the field the server blamed (or None) and its message."""

    def __init__(self, status: int, message: str, field: str | None = None):
        super().__init__(f"{status}: {field + ': ' if field else ''}{message}")
        self.status, self.message, self.field = status, message, field


def _build(cls, data: dict[str, Any]):
    """A dataclass from an answer, ignoring fields it does not know (newer servers add fields)."""
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class MapInfo:
    name: str
    descriptor_dim: int
    model_id: str | None
    description: str
    created_at: float
    traversals: int
    places: int
    searchable: int


@dataclass(frozen=True)
class TraversalInfo:
    name: str
    role: Role
    source: dict[str, Any] | None
    expected_windows: int | None
    windows: dict[str, int]  # queued, running, succeeded, failed
    places: int
    progress: float
    next_index: int
    failed_windows: list[dict[str, Any]]
    created_at: float

    @property
    def pending(self) -> int:
        return int(self.windows.get("queued", 0) + self.windows.get("running", 0))


@dataclass(frozen=True)
class WindowAccepted:
    window_index: int
    job_id: str
    status: str
    created: bool


@dataclass(frozen=True)
class HitVerification:
    """A window query hit's geometric verification (the server's ``HitVerification``)."""

    verified: bool
    reason: str | None = None
    fitness: float | None = None
    rmse_m: float | None = None
    inliers: int | None = None
    relative_transform: list[float] | None = None  # query ego -> place ego, row-major 4x4
    estimated_pose: list[float] | None = None  # the query's ego -> world pose, row-major 4x4
    covariance: list[float] | None = None  # 6x6, rx, ry, rz, tx, ty, tz
    refined: bool | None = None  # False: the coarse pose (a hit too far below the best to contend)
    neighbour_of: int | None = None  # the place whose verified pose led the neighbour search here

    @property
    def pose(self) -> np.ndarray | None:
        """The query's estimated ego -> world pose as a 4x4 array, or None when unverified."""
        return None if self.estimated_pose is None else np.asarray(self.estimated_pose, np.float64).reshape(4, 4)


@dataclass(frozen=True)
class PlaceHit:
    place_id: int
    traversal: str
    window_index: int
    window_id: str | None
    pose: list[float]  # ego -> world, row-major 4x4, metres
    timestamp: float
    descriptor_distance_sq: float
    score: float
    verification: HitVerification | None = None

    @property
    def xy(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64).reshape(4, 4)[:2, 3]


@dataclass(frozen=True)
class Job:
    id: str
    url: str
    kind: str
    map: str
    status: str
    progress: float
    stage: str
    attempts: int
    error: str | None
    created_at: float
    finished_at: float | None
    result: dict[str, Any] | None = None

    @property
    def finished(self) -> bool:
        return self.status in ("succeeded", "failed")

    @property
    def places(self) -> list[PlaceHit]:
        return [_hit(h) for h in (self.result or {}).get("places") or []]

    @property
    def match(self) -> str | None:
        """A window query's verdict: ``confident``, ``ambiguous`` or ``unknown`` (None without verification)."""
        return (self.result or {}).get("match")

    @property
    def descriptor(self) -> np.ndarray | None:
        d = (self.result or {}).get("descriptor")
        return None if d is None else np.asarray(d, dtype=np.float32)


@dataclass(frozen=True)
class Place:
    id: int
    map: str
    traversal: str
    window_index: int
    window_id: str | None
    timestamp: float
    pose: list[float]
    descriptor: list[float] | None = None


@dataclass(frozen=True)
class Recall:
    map: str
    traversal: str
    radius_m: float
    queries: int
    evaluated: int
    recall: dict[str, float]
    curve: list[float] = field(default_factory=list)


def _hit(data: dict[str, Any]) -> PlaceHit:
    if "descriptor_distance_sq" not in data and "distance" in data:  # servers before the field was renamed
        data = {**data, "descriptor_distance_sq": data["distance"]}
    v = data.get("verification")
    if isinstance(v, dict):
        data = {**data, "verification": _build(HitVerification, v)}
    return _build(PlaceHit, data)


class Client:
    """One server, one API key. Thread-safe as httpx.Client is; use it as a context manager."""

    def __init__(self, url: str, api_key: str | None = None, timeout: float = 60.0,
                 retry: RetryPolicy = RetryPolicy(), transport: httpx.BaseTransport | None = None):
        headers = {"X-API-Key": api_key} if api_key else {}
        self.retry = retry
        self.http = httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=timeout, transport=transport)

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    # ------------------------------------------------------------------------------------ transport

    def request(self, method: str, path: str, *, json: Any = None, content: bytes | None = None,
                params: dict[str, Any] | None = None, content_type: str | None = None,
                ok: Sequence[int] = ()) -> httpx.Response:
        """Send with retries; a POST gets one Idempotency-Key for all its attempts. Statuses in ``ok`` are
        returned instead of raised."""
        headers = {"content-type": content_type} if content_type else {}
        if method == "POST":
            headers["Idempotency-Key"] = uuid.uuid4().hex
        delay = self.retry.backoff_s
        for attempt in range(1, self.retry.attempts + 1):
            last = attempt == self.retry.attempts
            try:
                r = self.http.request(method, path, json=json, content=content, params=params, headers=headers)
            except httpx.TransportError:  # connection refused or reset, timeouts
                if last:
                    raise
                wait = delay
            else:
                retryable = r.status_code in self.retry.statuses or (
                    r.status_code == 409 and "Idempotency-Key" in headers and _field(r) == "Idempotency-Key")
                if r.is_success or r.status_code in ok or not retryable or last:
                    break
                wait = _retry_after(r, delay)
            time.sleep(min(self.retry.max_backoff_s, wait) * (0.5 + random.random() / 2))
            delay = min(self.retry.max_backoff_s, delay * 2)
        if not r.is_success and r.status_code not in ok:
            raise _error(r)
        return r

    def _json(self, method: str, path: str, **kw) -> Any:
        return self.request(method, path, **kw).json()

    # ------------------------------------------------------------------------------------ health

    def ready(self) -> dict[str, Any]:
        """The readiness report (200 or 503 alike): ``{"ready": bool, "checks": {name: {ok, detail}}}``."""
        return self._json("GET", "/readyz", ok=(503,))

    # ------------------------------------------------------------------------------------ maps (admin)

    def create_map(self, name: str, description: str = "", descriptor_dim: int | None = None,
                   model_id: str | None = None, exist_ok: bool = False) -> MapInfo:
        body = {"name": name, "description": description, "descriptor_dim": descriptor_dim, "model_id": model_id}
        r = self.request("POST", "/v1/admin/maps", json={k: v for k, v in body.items() if v is not None},
                         ok=(409,) if exist_ok else ())
        if r.status_code == 409:
            if _field(r) != "name":  # a conflict over the model, not a map that exists
                raise _error(r)
            return self.get_map(name)
        return _build(MapInfo, r.json())

    def get_map(self, name: str) -> MapInfo:
        return _build(MapInfo, self._json("GET", f"/v1/admin/maps/{name}"))

    def delete_map(self, name: str) -> None:
        self.request("DELETE", f"/v1/admin/maps/{name}")

    def create_traversal(self, map_name: str, name: str, role: Role = "database",
                         source: dict[str, Any] | None = None) -> TraversalInfo:
        """Create (201) or resume (200) a traversal; ``source`` names a recording on the server's disk
        (``{"path": ..., "traversal": ..., "window_size": 3}``)."""
        body = {"name": name, "role": role, **({"source": source} if source is not None else {})}
        return _build(TraversalInfo, self._json("POST", f"/v1/admin/maps/{map_name}/traversals", json=body))

    def get_traversal(self, map_name: str, name: str) -> TraversalInfo:
        return _build(TraversalInfo, self._json("GET", f"/v1/admin/maps/{map_name}/traversals/{name}"))

    def traversal_or_none(self, map_name: str, name: str) -> TraversalInfo | None:
        r = self.request("GET", f"/v1/admin/maps/{map_name}/traversals/{name}", ok=(404,))
        return None if r.status_code == 404 else _build(TraversalInfo, r.json())

    def put_window(self, map_name: str, traversal: str, index: int, window: "SensorWindow | bytes") -> WindowAccepted:
        """Upload window ``index`` (global poses). Idempotent by content: the same bytes again are a no-op."""
        data = window if isinstance(window, bytes) else _encode(window)
        r = self.request("PUT", f"/v1/admin/maps/{map_name}/traversals/{traversal}/windows/{index}", content=data,
                         content_type=MSGPACK)
        return _build(WindowAccepted, r.json())

    def add_places(self, map_name: str, traversal: str, descriptors: np.ndarray, poses: Sequence[np.ndarray],
                   timestamps: Sequence[float], start: int = 0, window_ids: Sequence[str | None] | None = None,
                   model_id: str | None = None, batch: int = 300) -> tuple[int, int]:
        """Add places described elsewhere as window indexes ``start, start+1, ...``; (created, unchanged).
        ``batch`` places per request: 300 of 256 floats are ~1.5 MB, under the server's 2 MiB JSON limit."""
        created = unchanged = 0
        for lo in range(0, len(descriptors), batch):
            places = [{"window_index": start + i, "timestamp": float(timestamps[i]),
                       "window_id": None if window_ids is None else window_ids[i],
                       "pose": np.asarray(poses[i], dtype=np.float64).reshape(-1).tolist(),
                       "descriptor": np.asarray(descriptors[i], dtype=np.float64).tolist()}
                      for i in range(lo, min(lo + batch, len(descriptors)))]
            body: dict[str, Any] = {"places": places, **({"model_id": model_id} if model_id else {})}
            out = self._json("POST", f"/v1/admin/maps/{map_name}/traversals/{traversal}/places", json=body)
            created, unchanged = created + out["created"], unchanged + out["unchanged"]
        return created, unchanged

    # ------------------------------------------------------------------------------------ queries

    def submit_query(self, map_name: str, window: "SensorWindow | bytes", k: int | None = None,
                     wait: float = 0.0) -> Job:
        """Upload a query window (poses relative to its current frame); the job, finished if within ``wait``."""
        if not isinstance(window, bytes):
            window = _encode(window if window.pose_kind == "relative" else window.as_query())
        params = {"wait": wait, **({"k": k} if k is not None else {})}
        return _build(Job, self._json("POST", f"/v1/maps/{map_name}/queries", content=window, params=params,
                                      content_type=MSGPACK))

    def job(self, job_id_or_url: str, wait: float = 0.0) -> Job:
        path = job_id_or_url if "/" in job_id_or_url else f"/v1/jobs/{job_id_or_url}"
        return _build(Job, self._json("GET", path, params={"wait": wait}))

    def wait_job(self, job: Job | str, timeout: float = 3600.0, poll: float = 25.0) -> Job:
        """Block until the job has finished (long-polling with the server's ``wait``); raises TimeoutError."""
        current = job if isinstance(job, Job) else self.job(job)
        deadline = time.monotonic() + timeout
        while not current.finished:
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {current.id} still {current.status} after {timeout:g} s")
            current = self.job(current.url, wait=min(poll, max(0.0, deadline - time.monotonic())))
        return current

    def query(self, map_name: str, window: "SensorWindow | bytes", k: int | None = None,
              timeout: float = 3600.0) -> Job:
        """Where am I? The finished query job (its ``places`` and ``descriptor``); a failed job raises."""
        job = self.wait_job(self.submit_query(map_name, window, k, wait=25.0), timeout)
        if job.status != "succeeded":
            raise ApiError(500, f"query job {job.id} failed: {job.error}", "job")
        return job

    def query_descriptor(self, map_name: str, descriptor: np.ndarray, k: int | None = None,
                         model_id: str | None = None) -> list[PlaceHit]:
        """The synchronous fast path for a descriptor computed on board; ``model_id`` (printed by ``gspr describe``)
        is required once the map holds descriptors of a model, so that it can check they are comparable."""
        body: dict[str, Any] = {"descriptor": np.asarray(descriptor, dtype=np.float64).tolist()}
        body.update({k_: v for k_, v in (("k", k), ("model_id", model_id)) if v is not None})
        return [_hit(h) for h in self._json("POST", f"/v1/maps/{map_name}/queries:descriptor", json=body)["places"]]

    # ------------------------------------------------------------------------------------ places, recall

    def places(self, map_name: str, descriptors: bool = False, page: int = 1000) -> Iterator[Place]:
        """Every place of a map in id order, a page at a time."""
        start: int | None = 0
        while start is not None:
            out = self._json("GET", f"/v1/maps/{map_name}/places",
                             params={"start": start, "limit": page, "descriptor": descriptors})
            yield from (_build(Place, p) for p in out["places"])
            start = out["next_start"]

    def place(self, map_name: str, place_id: int, descriptor: bool = False) -> Place:
        return _build(Place, self._json("GET", f"/v1/maps/{map_name}/places/{place_id}",
                                        params={"descriptor": descriptor}))

    def recall(self, map_name: str, traversal: str, radius_m: float | None = None) -> Recall:
        params: dict[str, Any] = {"traversal": traversal, **({"radius": radius_m} if radius_m else {})}
        return _build(Recall, self._json("GET", f"/v1/maps/{map_name}/metrics/recall", params=params))


def _encode(window: "SensorWindow") -> bytes:
    from gspr.data.codec import encode_window

    return encode_window(window)


def _field(r: httpx.Response) -> str | None:
    try:
        return r.json()["error"].get("field")
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def _retry_after(r: httpx.Response, default: float) -> float:
    try:
        return float(r.headers.get("retry-after", default))
    except ValueError:
        return default


def _error(r: httpx.Response) -> ApiError:
    try:
        err = r.json()["error"]
        return ApiError(r.status_code, str(err.get("message")), err.get("field"))
    except (ValueError, KeyError, TypeError, AttributeError):
        return ApiError(r.status_code, r.text[:500] or r.reason_phrase)
