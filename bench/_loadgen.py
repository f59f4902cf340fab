"""A bounded HTTP load generator for a running gspr service (``bench/service_load.py`` and its test use it).

``clients`` closed-loop asyncio clients (each sends its next request as soon as its last answer arrived, no think
time) share one ``httpx.AsyncClient`` in one process for ``seconds``; each request is drawn from a weighted
``mix`` of request kinds, has its own timeout, and its answer is checked (status 2xx, body well-formed: a
descriptor query returns k places sorted by distance). Any non-2xx, exception or malformed answer is an error.
Request bodies are encoded before the clock starts, so the client spends its CPU on HTTP alone: on a small
machine it shares the cores with the server it measures.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import random
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

import httpx
import numpy as np

from gspr.client import Client

#: request kinds a mix may name (see ``_REQUESTS``).
KINDS = ("descriptor", "place", "job", "metrics", "healthz", "readyz", "write")
#: the descriptor fast path alone.
DESCRIPTOR_MIX: dict[str, float] = {"descriptor": 1.0}
#: a fleet-facing service's day: mostly descriptor queries, some reads of places and job results, the probes
#: and scrapers, and a trickle of map updates (one place per write).
MIXED_MIX: dict[str, float] = {"descriptor": 0.80, "place": 0.06, "job": 0.04, "metrics": 0.02, "healthz": 0.02,
                               "readyz": 0.02, "write": 0.04}
#: distinct pre-encoded query bodies the clients cycle through.
QUERY_POOL = 512
#: how many error messages a report keeps.
ERROR_SAMPLES = 10
#: tolerance on the returned cosine score against 1 - distance / 2.
SCORE_TOLERANCE = 1e-4


class BadAnswer(Exception):
    """A 2xx answer whose body is not what the route promises."""


@dataclass(frozen=True)
class LoadTarget:
    """What the clients talk to: a service with a map holding at least ``k`` searchable places."""

    url: str
    map: str
    client_key: str
    dim: int
    k: int = 10
    #: ids of places of the map, for place reads.
    place_ids: tuple[int, ...] = ()
    #: ids of finished jobs, for job reads.
    job_ids: tuple[str, ...] = ()
    #: admin key and database traversal for writes; each write adds one place at a fresh window index from
    #: ``write_start`` on.
    admin_key: str | None = None
    write_traversal: str | None = None
    write_start: int = 0


@dataclass(frozen=True)
class LoadConfig:
    clients: int = 50
    seconds: float = 60.0
    #: per-request timeout (connect, read, write and pool wait alike).
    timeout_s: float = 10.0
    #: requests that start during the first ``warmup_s`` are sent but not counted.
    warmup_s: float = 0.0
    seed: int = 0
    mix: Mapping[str, float] = field(default_factory=lambda: dict(DESCRIPTOR_MIX))

    def __post_init__(self) -> None:
        if self.clients < 1:
            raise ValueError(f"clients: expected >= 1, got {self.clients}")
        if not self.seconds > 0 or not self.timeout_s > 0 or self.warmup_s < 0:
            raise ValueError(f"seconds, timeout_s: expected > 0 and warmup_s >= 0, got {self.seconds}, "
                             f"{self.timeout_s}, {self.warmup_s}")
        unknown = set(self.mix) - set(KINDS)
        if unknown or not self.mix or any(w < 0 for w in self.mix.values()) or sum(self.mix.values()) <= 0:
            raise ValueError(f"mix: expected non-negative weights of {KINDS}, not all zero; got {dict(self.mix)}")


@dataclass(frozen=True)
class LatencyStats:
    requests: int
    errors: int
    p50_ms: float
    p90_ms: float
    p99_ms: float
    max_ms: float

    @classmethod
    def of(cls, latencies_s: Sequence[float], errors: int) -> LatencyStats:
        if not latencies_s:
            return cls(0, errors, math.nan, math.nan, math.nan, math.nan)
        ms = 1e3 * np.asarray(latencies_s)
        p50, p90, p99 = np.percentile(ms, [50, 90, 99])
        return cls(len(ms), errors, float(p50), float(p90), float(p99), float(ms.max()))


@dataclass(frozen=True)
class LoadResult:
    clients: int
    #: the counted window (seconds minus warm-up).
    seconds: float
    mix: dict[str, float]
    requests: int
    errors: int
    throughput_rps: float
    latency: LatencyStats
    by_kind: dict[str, LatencyStats]
    error_samples: list[str]

    def as_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------------------- answers


def check_descriptor_answer(body: object, k: int) -> None:
    """A descriptor query's answer: exactly ``k`` places, distances finite and ascending, scores 1 - d / 2."""
    places = body.get("places") if isinstance(body, dict) else None
    if not isinstance(places, list) or len(places) != k:
        raise BadAnswer(f"expected {k} places, got {None if places is None else len(places)}")
    previous = -math.inf
    for rank, hit in enumerate(places):
        try:
            d, score, pid = float(hit["distance"]), float(hit["score"]), hit["place_id"]
        except (KeyError, TypeError, ValueError) as exc:
            raise BadAnswer(f"places[{rank}] is malformed: {exc!r}") from None
        if not isinstance(pid, int) or not math.isfinite(d) or d < previous:
            raise BadAnswer(f"places[{rank}]: distance {d} after {previous} (place {pid!r}): not sorted")
        if abs(score - (1.0 - d / 2.0)) > SCORE_TOLERANCE:
            raise BadAnswer(f"places[{rank}]: score {score} != 1 - distance / 2 = {1 - d / 2}")
        previous = d


def _expect(r: httpx.Response, what: str) -> object:
    if not 200 <= r.status_code < 300:
        raise BadAnswer(f"{what}: HTTP {r.status_code} {r.text[:200]}")
    return r.json() if r.headers.get("content-type", "").startswith("application/json") else r.text


class _Requests:
    """One coroutine per request kind, over state shared by all clients (the query pool, the write counter)."""

    def __init__(self, target: LoadTarget, seed: int):
        self.t = target
        rng = np.random.default_rng(seed)
        queries = rng.standard_normal((QUERY_POOL, target.dim))
        queries /= np.linalg.norm(queries, axis=1, keepdims=True)
        self.query_bodies = [json.dumps({"descriptor": q.round(6).tolist(), "k": target.k}).encode() for q in queries]
        self.client_headers = {"X-API-Key": target.client_key}
        self.admin_headers = {"X-API-Key": target.admin_key or "", "content-type": "application/json"}
        self.json_headers = {**self.client_headers, "content-type": "application/json"}
        self.write_index = itertools.count(target.write_start)
        self.eye = np.eye(4).reshape(-1).tolist()

    async def descriptor(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        r = await http.post(f"/v1/maps/{self.t.map}/queries:descriptor", content=rng.choice(self.query_bodies),
                            headers=self.json_headers)
        check_descriptor_answer(_expect(r, "descriptor query"), self.t.k)

    async def place(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        pid = rng.choice(self.t.place_ids)
        body = _expect(await http.get(f"/v1/maps/{self.t.map}/places/{pid}", headers=self.client_headers), "place")
        if not isinstance(body, dict) or body.get("id") != pid or len(body.get("pose", ())) != 16:
            raise BadAnswer(f"place {pid}: unexpected body {str(body)[:200]}")

    async def job(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        jid = rng.choice(self.t.job_ids)
        body = _expect(await http.get(f"/v1/jobs/{jid}", headers=self.client_headers), "job")
        if not isinstance(body, dict) or body.get("id") != jid or body.get("status") not in ("succeeded", "failed"):
            raise BadAnswer(f"job {jid}: unexpected body {str(body)[:200]}")

    async def metrics(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        text = _expect(await http.get("/metrics"), "metrics")
        if not isinstance(text, str) or "gspr_http_requests_total" not in text:
            raise BadAnswer("metrics: no gspr_http_requests_total in the exposition")

    async def healthz(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        if _expect(await http.get("/healthz"), "healthz") != {"status": "ok"}:
            raise BadAnswer("healthz: not ok")

    async def readyz(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        body = _expect(await http.get("/readyz"), "readyz")
        if not isinstance(body, dict) or body.get("ready") is not True:
            raise BadAnswer(f"readyz: not ready {str(body)[:200]}")

    async def write(self, http: httpx.AsyncClient, rng: random.Random) -> None:
        index = next(self.write_index)
        d = np.random.default_rng(index).standard_normal(self.t.dim)
        place = {"window_index": index, "timestamp": float(index), "pose": self.eye,
                 "descriptor": (d / np.linalg.norm(d)).round(6).tolist()}
        r = await http.post(f"/v1/admin/maps/{self.t.map}/traversals/{self.t.write_traversal}/places",
                            content=json.dumps({"places": [place]}).encode(), headers=self.admin_headers)
        body = _expect(r, "write")
        if not isinstance(body, dict) or body.get("created") != 1:
            raise BadAnswer(f"write of window {index}: expected 1 place created, got {str(body)[:200]}")


def _check_target(target: LoadTarget, mix: Mapping[str, float]) -> None:
    needs = {"place": ("place_ids", target.place_ids), "job": ("job_ids", target.job_ids),
             "write": ("write_traversal", target.admin_key and target.write_traversal)}
    for kind, (name, value) in needs.items():
        if mix.get(kind, 0) > 0 and not value:
            raise ValueError(f"target.{name}: the mix sends {kind!r} requests but the target has none")


async def run_load(target: LoadTarget, config: LoadConfig) -> LoadResult:
    """Drive the service for ``config.seconds`` and report what was counted (after the warm-up)."""
    _check_target(target, config.mix)
    kinds = [k for k in KINDS if config.mix.get(k, 0) > 0]
    weights = [config.mix[k] for k in kinds]
    requests = _Requests(target, config.seed)
    calls: dict[str, Callable[[httpx.AsyncClient, random.Random], Awaitable[None]]] = {
        k: getattr(requests, k) for k in kinds}
    latencies: dict[str, list[float]] = {k: [] for k in kinds}
    errors: dict[str, int] = {k: 0 for k in kinds}
    samples: list[str] = []
    limits = httpx.Limits(max_connections=config.clients, max_keepalive_connections=config.clients)

    async with httpx.AsyncClient(base_url=target.url, timeout=httpx.Timeout(config.timeout_s), limits=limits) as http:
        start = time.monotonic()
        counted_from, deadline = start + config.warmup_s, start + config.warmup_s + config.seconds

        async def client(i: int) -> None:
            rng = random.Random(config.seed * 1_000_003 + i)
            while (t0 := time.monotonic()) < deadline:
                kind = rng.choices(kinds, weights)[0]
                try:
                    async with asyncio.timeout(config.timeout_s):  # the whole request, not each phase
                        await calls[kind](http, rng)
                    failure = None
                except (httpx.HTTPError, BadAnswer, TimeoutError, ValueError) as exc:  # ValueError: not JSON
                    failure = f"{kind}: {type(exc).__name__}: {exc}"[:300]
                if t0 < counted_from:
                    continue
                if failure is None:
                    latencies[kind].append(time.monotonic() - t0)
                else:
                    errors[kind] += 1
                    if len(samples) < ERROR_SAMPLES:
                        samples.append(failure)

        await asyncio.gather(*(client(i) for i in range(config.clients)))
        window = time.monotonic() - counted_from  # the last answers arrive after the deadline
    by_kind = {k: LatencyStats.of(latencies[k], errors[k]) for k in kinds}
    every = [x for k in kinds for x in latencies[k]]
    n_err = sum(errors.values())
    return LoadResult(clients=config.clients, seconds=window, mix={k: config.mix[k] for k in kinds},
                      requests=len(every) + n_err, errors=n_err, throughput_rps=(len(every) + n_err) / window,
                      latency=LatencyStats.of(every, n_err), by_kind=by_kind, error_samples=samples)


# ---------------------------------------------------------------------------------------- map set-up


def post_places(client: Client, map_name: str, traversal: str, descriptors: np.ndarray, batch: int = 300,
                start: int = 0) -> None:
    """Add ``descriptors`` as places ``start, start+1, ...`` of a traversal through the admin ingest of places
    described elsewhere, ``batch`` per request (300 x 256 floats is ~1.5 MB of JSON, under the server's 2 MiB
    limit on JSON documents). Poses are identity rotations at x = window index."""
    n = len(descriptors)
    poses = [np.eye(4) for _ in range(n)]
    for i, pose in enumerate(poses):
        pose[0, 3] = float(start + i)
    client.add_places(map_name, traversal, descriptors, poses, [float(start + i) for i in range(n)], start=start,
                      batch=batch)


def sample_place_ids(client: Client, map_name: str, n: int, seed: int = 0) -> tuple[int, ...]:
    """Ids of ``n`` places of the map drawn at random (seeded) from its paged list of places."""
    ids = [p.id for p in client.places(map_name)]
    return tuple(sorted(random.Random(seed).sample(ids, min(n, len(ids)))))
