"""Verification of retrieval candidates: register, re-rank, pose, and a verdict on the whole answer.

The descriptor's top-k are registered one by one against the query's local map. Verified candidates are ranked
by fitness (rounded to ``score_decimals`` so that near-equal fits count as ties), and within a tie by descriptor
distance; candidates that could not be verified (no or corrupt geometry, too few points) follow, in descriptor
order, each with its reason.

Cascade: the fine ICP is nearly half of a registration's cost and only matters for the candidates that contend for the
answer. So every candidate gets the global initialisation and the coarse ICP and is scored at its coarse pose;
only those within ``refine_margin`` of the best fitness get the fine ICP. The others keep the coarse pose
(``Registration.refined`` False): they rank below the contenders and are too far below the best to make the
answer ambiguous.

Neighbour search: retrieval finds a place near the query more often than one within the answer's radius (a
revisit one carriageway over, or between two mapped places), and a verified pose says where the query is to
decimetres. So the map's places nearer each of the best verified poses (``neighbour_seeds`` of them) than any
place verified so far (within ``neighbour_radius_m``, at most ``neighbours`` places in all) are registered too,
started from the pose composed through that place, and ranked with the rest: a place seen from nearer overlaps
the query more and fits better. When retrieval was right this registers nothing; a neighbour that cannot be
verified is left out. The answer keeps as many places as it was given.

The verdict (``match``) reads the best verified candidate:

- ``unknown``: nothing verified, or the best fitness is below ``unknown_fitness`` (the query's structure is not in
  any candidate: an unmapped place).
- ``confident``: fitness >= ``confident_fitness``, RMSE <= ``max_rmse_m``, the geometry constrains every
  translation direction (``min_constraint``), and no candidate that puts the query somewhere else (estimated
  global positions more than ``agree_m`` apart) comes within ``min_margin`` of its fitness.
- ``ambiguous``: everything between.

Thresholds are data: ``VerifyThresholds`` is calibrated on validation queries (``calibrate``) and stored with the
map, never tuned on held-out data.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

from gspr.verify.geometry import GeometryDecodeError, LocalMap, decode_geometry
from gspr.verify.register import PreparedMap, Registration, RegistrationConfig, refine, register

Match = Literal["confident", "ambiguous", "unknown"]


@dataclass(frozen=True)
class VerifyThresholds:
    """The verdict's thresholds (see the module docstring). The defaults are uncalibrated starting values; a map
    stores thresholds calibrated on validation data (gspr eval run --calibrate), and ``source`` says which applies."""

    unknown_fitness: float = 0.3
    confident_fitness: float = 0.5
    max_rmse_m: float = 0.3
    min_constraint: float = 0.02
    min_margin: float = 0.1
    agree_m: float = 5.0
    #: where the numbers came from (e.g. the validation data set and the rule), kept with the map
    source: str = "defaults (not calibrated)"

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "VerifyThresholds":
        known = {k: d[k] for k in VerifyThresholds.__dataclass_fields__ if k in d}
        return VerifyThresholds(**known)


@dataclass(frozen=True)
class VerifyConfig:
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    thresholds: VerifyThresholds = field(default_factory=VerifyThresholds)
    #: candidates registered per query
    top_k: int = 10
    score_decimals: int = 2
    #: candidates registered side by side (threads: Open3D's ICP and the FFTs release the GIL)
    workers: int = 2
    #: stored places kept prepared (clouds, normals, spectra; about 0.4 MB each) for the next queries that
    #: retrieve them, per process; 0: none
    prepared_places: int = 64
    #: neighbour search (module docstring): places registered near the best verified poses; 0: off
    neighbours: int = 4
    neighbour_radius_m: float = 10.0
    neighbour_seeds: int = 2
    #: the cascade (module docstring): candidates whose coarse fitness is within this of the best are refined;
    #: None: every candidate is
    refine_margin: float | None = 0.15

    def __post_init__(self) -> None:
        if self.top_k < 1:
            raise ValueError(f"top_k: expected >= 1, got {self.top_k}")
        if self.workers < 1:
            raise ValueError(f"workers: expected >= 1, got {self.workers}")
        if self.prepared_places < 0:
            raise ValueError(f"prepared_places: expected >= 0, got {self.prepared_places}")
        if self.neighbours < 0 or self.neighbour_seeds < 1:
            raise ValueError(f"neighbours, neighbour_seeds: expected >= 0 and >= 1, got {self.neighbours}, "
                             f"{self.neighbour_seeds}")
        if not self.neighbour_radius_m > 0:
            raise ValueError(f"neighbour_radius_m: expected > 0, got {self.neighbour_radius_m}")
        if self.refine_margin is not None and not self.refine_margin >= 0:
            raise ValueError(f"refine_margin: expected >= 0 or None, got {self.refine_margin}")


@dataclass(frozen=True)
class Candidate:
    """A retrieval candidate: its id, descriptor distance, global pose (ego -> world) and stored geometry."""

    place_id: int
    distance: float
    pose: np.ndarray  # (4, 4)
    geometry: bytes | LocalMap | None


@dataclass(frozen=True)
class VerifiedHit:
    place_id: int
    distance: float
    verified: bool
    reason: str | None = None  # why not verified
    registration: Registration | None = None
    #: the query's estimated global pose: candidate pose composed with the relative transform
    pose: np.ndarray | None = None
    #: the place whose verified pose led the neighbour search here (None: a retrieval candidate)
    neighbour_of: int | None = None

    @property
    def fitness(self) -> float:
        return self.registration.fitness if self.registration is not None else 0.0


@dataclass(frozen=True)
class Verification:
    hits: tuple[VerifiedHit, ...]  # re-ranked
    match: Match
    reason: str


class PreparedPlaces:
    """The prepared local maps of recently verified places, least recently used dropped first. Keyed by the
    stored bytes (a digest of them) and the registration settings, so an edited or re-ingested place is never
    served stale; entries are primed before they are shared between threads, and the fine target a refinement
    adds later is made once, under the entry's lock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._maps: OrderedDict[tuple, PreparedMap] = OrderedDict()

    def get(self, blob: bytes, config: RegistrationConfig, capacity: int) -> PreparedMap:
        key = (hashlib.blake2b(blob, digest_size=16).digest(), config)
        with self._lock:
            hit = self._maps.get(key)
            if hit is not None:
                self._maps.move_to_end(key)
                return hit
        prepared = PreparedMap(decode_geometry(blob), config).prime(as_target=True)
        with self._lock:
            self._maps[key] = prepared
            while len(self._maps) > capacity:
                self._maps.popitem(last=False)
        return prepared

    def clear(self) -> None:
        with self._lock:
            self._maps.clear()

    def __len__(self) -> int:
        return len(self._maps)


#: this process's prepared places (gspr.verify.verify_candidate)
prepared_places = PreparedPlaces()


def _target(geometry: bytes | LocalMap | None, config: VerifyConfig) -> LocalMap | PreparedMap:
    if geometry is None:
        raise GeometryDecodeError("no geometry stored for this place")
    if isinstance(geometry, LocalMap):
        return geometry
    if config.prepared_places == 0:
        return decode_geometry(geometry)
    return prepared_places.get(bytes(geometry), config.registration, config.prepared_places)


#: the map's places within a radius (metres) of a global position (x, y), as candidates; gspr.verify asks for
#: them in the neighbour search (the service from its store, gspr eval from its database arrays)
Nearby = Callable[[np.ndarray, float], Sequence[Candidate]]


def verify_candidate(query: LocalMap | PreparedMap, candidate: Candidate, config: VerifyConfig,
                     near: VerifiedHit | None = None, refine: bool = True) -> VerifiedHit:
    """Register one candidate; ``near``: a verified hit whose pose starts the registration (neighbour search);
    ``refine=False``: without the fine ICP (the cascade's first pass)."""
    return _verify_one(query, candidate, config, near, refine)[0]


def _verify_one(query: LocalMap | PreparedMap, candidate: Candidate, config: VerifyConfig,
                near: VerifiedHit | None, refine: bool) -> tuple[VerifiedHit, PreparedMap | LocalMap | None]:
    """The hit and the candidate's map as registered (so that the cascade refines it without decoding again)."""
    pose = np.asarray(candidate.pose, np.float64)
    try:
        initial = None if near is None else np.linalg.inv(pose) @ near.pose
        target = _target(candidate.geometry, config)
        if isinstance(target, LocalMap) and len(target) >= config.registration.min_points:
            target = PreparedMap(target, config.registration)  # kept for the cascade's refinement
        result = register(query, target, config.registration, initial=initial, refine=refine)
    except (GeometryDecodeError, ValueError) as e:
        return VerifiedHit(candidate.place_id, candidate.distance, False, str(e),
                           neighbour_of=None if near is None else near.place_id), None
    hit = VerifiedHit(candidate.place_id, candidate.distance, True, None, result, pose @ result.transform,
                      None if near is None else near.place_id)
    return hit, target


def neighbour_candidates(hits: Sequence[VerifiedHit], nearby: Nearby,
                         config: VerifyConfig) -> list[tuple[Candidate, VerifiedHit]]:
    """(place, the verified hit it is near) for the neighbour search: per seed (best verified first), the places
    nearer its estimated position than any place verified so far, nearest first, up to ``config.neighbours`` in
    all. When retrieval already verified the place nearest the pose, nothing more is registered."""
    seen = {h.place_id for h in hits}
    verified = {h.place_id for h in hits if h.verified}
    seeds = [h for h in hits if h.verified and h.pose is not None][: config.neighbour_seeds]
    out: list[tuple[Candidate, VerifiedHit]] = []
    for seed in seeds:
        xy = seed.pose[:2, 3]
        near = sorted(((float(np.linalg.norm(np.asarray(c.pose)[:2, 3] - xy)), c.place_id, c)
                       for c in nearby(xy, config.neighbour_radius_m)), key=lambda t: t[:2])
        bound = next((d for d, pid, _ in near if pid in verified), np.inf)
        for d, pid, c in near:
            if len(out) == config.neighbours:
                return out
            if d < bound and pid not in seen:
                seen.add(pid)
                out.append((c, seed))
    return out


def rerank(hits: Sequence[VerifiedHit], score_decimals: int = 2) -> list[VerifiedHit]:
    """Verified hits by rounded fitness (higher first), ties by descriptor distance; then unverified ones."""
    def key(h: VerifiedHit):
        return (0, -round(h.fitness, score_decimals), h.distance) if h.verified else (1, 0.0, h.distance)
    return sorted(hits, key=key)


def decide(hits: Sequence[VerifiedHit], t: VerifyThresholds) -> tuple[Match, str]:
    """The answer's verdict from re-ranked hits (see the module docstring)."""
    verified = [h for h in hits if h.verified]
    if not verified:
        return "unknown", "no candidate could be verified"
    best = verified[0]
    reg = best.registration
    assert reg is not None and best.pose is not None
    if reg.fitness < t.unknown_fitness:
        return "unknown", f"best fitness {reg.fitness:.2f} < {t.unknown_fitness:.2f}"
    if reg.fitness < t.confident_fitness:
        return "ambiguous", f"best fitness {reg.fitness:.2f} < {t.confident_fitness:.2f}"
    if not reg.rmse <= t.max_rmse_m:
        return "ambiguous", f"inlier RMSE {reg.rmse:.2f} m > {t.max_rmse_m:.2f} m"
    if reg.constraint < t.min_constraint:
        return "ambiguous", f"geometry leaves a translation unconstrained ({reg.constraint:.3f} < {t.min_constraint})"
    for other in verified[1:]:
        assert other.pose is not None
        apart = float(np.linalg.norm(other.pose[:3, 3] - best.pose[:3, 3]))
        if apart > t.agree_m and reg.fitness - other.fitness < t.min_margin:
            return "ambiguous", (f"place {other.place_id} fits nearly as well ({other.fitness:.2f}) "
                                 f"but puts the query {apart:.1f} m away")
    return "confident", f"fitness {reg.fitness:.2f}, RMSE {reg.rmse:.2f} m"


def _map(fn, jobs: list, workers: int) -> list:
    if workers > 1 and len(jobs) > 1:
        with ThreadPoolExecutor(min(workers, len(jobs))) as pool:
            return list(pool.map(fn, jobs))
    return [fn(job) for job in jobs]


def _register_all(query: LocalMap | PreparedMap, jobs: list[tuple[Candidate, VerifiedHit | None]],
                  config: VerifyConfig) -> list[VerifiedHit]:
    """Register every job; retrieval candidates through the cascade, neighbour-search ones always refined."""
    cascade = config.refine_margin is not None
    done = _map(lambda job: _verify_one(query, job[0], config, job[1], refine=not cascade or job[1] is not None),
                jobs, config.workers)
    hits = [hit for hit, _ in done]
    if not cascade or not any(h.verified for h in hits):
        return hits

    def finish(i: int) -> VerifiedHit:
        h, target = hits[i], done[i][1]
        r = refine(query, target, h.registration, config.registration)
        pose = np.asarray(jobs[i][0].pose, np.float64) @ r.transform
        return VerifiedHit(h.place_id, h.distance, True, None, r, pose, h.neighbour_of)

    while True:  # again if refining lowered the best fit so that more candidates come within the margin
        bar = max(h.fitness for h in hits if h.verified) - config.refine_margin
        todo = [i for i, h in enumerate(hits) if h.verified and not h.registration.refined and h.fitness >= bar]
        if not todo:
            return hits
        for i, h in zip(todo, _map(finish, todo, config.workers)):
            hits[i] = h


def verify(query: LocalMap, candidates: Sequence[Candidate], config: VerifyConfig | None = None,
           nearby: Nearby | None = None) -> Verification:
    """Register the query against its first ``top_k`` candidates and, given ``nearby``, the map's places near
    the best verified poses; re-rank, keep as many hits as there were candidates, and decide the verdict."""
    config = config or VerifyConfig()
    chosen = list(candidates[: config.top_k])
    if len(query) >= config.registration.min_points:  # the query's clouds once, for every candidate
        query = PreparedMap(query, config.registration).prime(as_target=False)
    hits = rerank(_register_all(query, [(c, None) for c in chosen], config), config.score_decimals)
    if nearby is not None and config.neighbours > 0:
        extra = neighbour_candidates(hits, nearby, config)
        found = [h for h in _register_all(query, extra, config) if h.verified]
        hits = rerank(hits + found, config.score_decimals)
    registered = {h.place_id for h in hits}
    rest = [VerifiedHit(c.place_id, c.distance, False, "beyond the verified top-k")
            for c in candidates[config.top_k:] if c.place_id not in registered]
    hits = (hits + rest)[: max(len(candidates), 1)]
    match, reason = decide(hits, config.thresholds)
    return Verification(tuple(hits), match, reason)


def relative_pose_error(estimated: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(translation m, |yaw| deg) between an estimated and a true ego -> world pose."""
    d = np.linalg.inv(truth) @ estimated
    return float(np.linalg.norm(d[:3, 3])), float(abs(np.degrees(np.arctan2(d[1, 0], d[0, 0]))))


__all__ = ["Candidate", "Match", "Nearby", "PreparedPlaces", "Verification", "VerifiedHit", "VerifyConfig",
           "VerifyThresholds", "decide", "neighbour_candidates", "relative_pose_error", "rerank", "verify",
           "verify_candidate"]
