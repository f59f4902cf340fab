"""Recall of a query traversal against its map, with gspr.eval's AR@N.

A query is found at N when one of its N nearest places in descriptor space lies within the radius of its
ground-truth position (xy). As the benchmark's query split does, queries with no database place within the
radius are left out of the denominator (they are still drawn on the dashboard, in grey).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from gspr.eval.metrics import RecallResult, recall_at_n
from gspr_service.store.indexes import DATABASE_ROLE, MapIndexes
from gspr_service.store.models import Map, Place, Traversal
from gspr_service.store.places import map_thresholds, place_geometries
from gspr_service.store.vectors import stack_descriptors


@dataclass(frozen=True)
class PoseCheck:
    """A query's geometric verification against its top-1 place and the pose it gives, against the query's
    ground-truth pose (``gspr.verify``'s relative pose error)."""

    verified: bool
    reason: str | None = None  # why not verified
    translation_error_m: float | None = None
    yaw_error_deg: float | None = None
    fitness: float | None = None


@dataclass(frozen=True)
class QueryOutcome:
    place_id: int
    x: float
    y: float
    #: 1-based rank of the first retrieved place within the radius; None when none of the top-k is.
    first_hit: int | None
    #: whether any database place lies within the radius (else the query is not evaluated).
    has_positive: bool
    top1_xy: tuple[float, float] | None
    #: the top-1 place's cosine similarity (1 - squared descriptor distance / 2); None without a database
    top1_score: float | None = None
    #: metres (xy) from the query's ground-truth position to the top-1 place
    top1_m: float | None = None
    window_index: int | None = None
    top1_place_id: int | None = None
    #: the query registered against its top-1 place (``check_poses``); None when not asked for
    pose: PoseCheck | None = None


@dataclass(frozen=True)
class RecallEvaluation:
    radius_m: float
    outcomes: list[QueryOutcome]
    database_xy: np.ndarray  # (M, 2)
    #: AR@N over the evaluated queries; None when there are none
    result: RecallResult | None
    max_n: int

    @property
    def evaluated(self) -> int:
        return sum(o.has_positive for o in self.outcomes)

    def recall_at(self, n: int) -> float:
        """AR@n in percent (0 without evaluated queries)."""
        if self.result is None:
            return 0.0
        return self.result.recall_at(n)

    @property
    def curve(self) -> list[float]:
        """AR@N for N = 1..max_n; past the database size AR@N stays at AR@(all places)."""
        if self.result is None:
            return [0.0] * self.max_n
        _, values = self.result.curve()
        values = list(map(float, values))
        return (values + [values[-1]] * self.max_n)[: self.max_n] if values else [0.0] * self.max_n


def evaluate_traversal(session: Session, indexes: MapIndexes, m: Map, t: Traversal, radius_m: float,
                       max_n: int) -> RecallEvaluation:
    db = session.execute(
        select(Place.id, Place.x, Place.y).join(Traversal, Traversal.id == Place.traversal_id)
        .where(Place.map_id == m.id, Traversal.role == DATABASE_ROLE).order_by(Place.id)
    ).all()
    queries = session.execute(
        select(Place.id, Place.x, Place.y, Place.descriptor, Place.window_index)
        .where(Place.traversal_id == t.id).order_by(Place.window_index)
    ).all()
    db_xy = np.array([(r[1], r[2]) for r in db], dtype=np.float64).reshape(-1, 2)
    if not queries or not db:
        outcomes = [QueryOutcome(int(r[0]), float(r[1]), float(r[2]), None, False, None, window_index=r[4])
                    for r in queries]
        return RecallEvaluation(radius_m, outcomes, db_xy, None, max_n)
    row_of = {int(r[0]): i for i, r in enumerate(db)}
    q_xy = np.array([(r[1], r[2]) for r in queries], dtype=np.float64)
    k = min(max_n, len(db))
    ids, dist = indexes.search(m.id, m.descriptor_dim, stack_descriptors([r[3] for r in queries], m.descriptor_dim), k)
    ranked = np.array([[row_of.get(int(p), -1) for p in row] for row in ids], dtype=np.int64)  # place ids -> rows

    everyone = recall_at_n(q_xy, db_xy, ranked, radii=(radius_m,), ns=(1,), one_percent=False)
    keep = everyone.has_match(radius_m)
    first = everyone.first_hit_rank[radius_m]
    top1 = [int(row[0]) if len(row) and row[0] >= 0 else None for row in ids]
    outcomes = [replace(_outcome(int(r[0]), q_xy[i], int(first[i]), bool(keep[i]), int(ranked[i, 0]),
                                 float(dist[i, 0]), db_xy), window_index=r[4],
                        top1_place_id=top1[i] if ranked[i, 0] >= 0 else None)
                for i, r in enumerate(queries)]
    result = (recall_at_n(q_xy[keep], db_xy, ranked[keep], radii=(radius_m,), ns=(1,), one_percent=False)
              if keep.any() else None)
    return RecallEvaluation(radius_m, outcomes, db_xy, result, max_n)


def _outcome(place_id: int, xy: np.ndarray, first: int, has_positive: bool, top1_row: int, top1_dist_sq: float,
             db_xy: np.ndarray) -> QueryOutcome:
    if top1_row < 0:
        return QueryOutcome(place_id, float(xy[0]), float(xy[1]), first + 1 if first >= 0 else None, has_positive, None)
    top = db_xy[top1_row]
    return QueryOutcome(place_id, float(xy[0]), float(xy[1]), first + 1 if first >= 0 else None, has_positive,
                        (float(top[0]), float(top[1])), 1.0 - top1_dist_sq / 2.0, float(np.hypot(*(top - xy))))


def check_poses(session: Session, m: Map, ev: RecallEvaluation) -> RecallEvaluation:
    """``ev`` with each query registered against its top-1 place (stored geometries, the map's verification
    thresholds) and the estimated pose compared with the query's ground-truth pose: one registration per query,
    so a page that asks for it costs a registration per query (tens of milliseconds each)."""
    from gspr.verify import Candidate, GeometryDecodeError, VerifyConfig, VerifyThresholds, decode_geometry
    from gspr.verify.verify import relative_pose_error, verify_candidate

    ids = sorted({i for o in ev.outcomes for i in (o.place_id, o.top1_place_id) if i is not None})
    geometries = place_geometries(session, ids)
    poses = {int(i): np.asarray(p, np.float64).reshape(4, 4)
             for i, p in session.execute(select(Place.id, Place.pose).where(Place.id.in_(ids)))} if ids else {}
    stored = map_thresholds(session, m.id)
    config = VerifyConfig(top_k=1, thresholds=VerifyThresholds.from_dict(stored) if stored else VerifyThresholds())

    def check(o: QueryOutcome) -> PoseCheck | None:
        if o.top1_place_id is None:
            return None
        blob = geometries.get(o.place_id)
        if blob is None:
            return PoseCheck(False, "no geometry stored for the query place")
        try:
            query = decode_geometry(blob)
        except GeometryDecodeError as e:
            return PoseCheck(False, str(e))
        top = o.top1_place_id
        hit = verify_candidate(query, Candidate(top, 0.0, poses[top], geometries.get(top)), config)
        if not hit.verified or hit.pose is None or hit.registration is None:
            return PoseCheck(False, hit.reason)
        moved, turned = relative_pose_error(hit.pose, poses[o.place_id])
        return PoseCheck(True, None, moved, turned, float(hit.registration.fitness))

    return replace(ev, outcomes=[replace(o, pose=check(o)) for o in ev.outcomes])
