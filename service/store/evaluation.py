"""Recall of a query traversal against its map: AR@N at a radius (the GSPR protocol, METHOD.md 1.6 and 5).

A query counts as found at N when one of its N nearest places (in descriptor space) lies within the radius
of its ground-truth position (xy, as PointNetVLAD-style benchmarks measure). Queries with no database place
within the radius are left out, as the benchmark's query filtering does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.store.indexes import DATABASE_ROLE, MapIndexes
from service.store.models import Map, Place, Traversal
from service.store.vectors import stack_descriptors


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


@dataclass(frozen=True)
class RecallEvaluation:
    radius_m: float
    outcomes: list[QueryOutcome]
    database_xy: np.ndarray  # (M, 2)
    curve: list[float]  # AR@N in percent for N = 1..len(curve)

    @property
    def evaluated(self) -> int:
        return sum(o.has_positive for o in self.outcomes)

    def recall_at(self, n: int) -> float:
        return ar_at_n([o.first_hit for o in self.outcomes if o.has_positive], n)


def ar_at_n(first_hits: list[int | None], n: int) -> float:
    """Percentage of queries whose first correct place is ranked n or better (0 when there are none)."""
    if not first_hits:
        return 0.0
    return 100.0 * sum(1 for r in first_hits if r is not None and r <= n) / len(first_hits)


def evaluate_traversal(session: Session, indexes: MapIndexes, m: Map, t: Traversal, radius_m: float,
                       max_n: int) -> RecallEvaluation:
    db = session.execute(
        select(Place.id, Place.x, Place.y).join(Traversal, Traversal.id == Place.traversal_id)
        .where(Place.map_id == m.id, Traversal.role == DATABASE_ROLE).order_by(Place.id)
    ).all()
    queries = session.execute(
        select(Place.id, Place.x, Place.y, Place.descriptor).where(Place.traversal_id == t.id).order_by(Place.window_index)
    ).all()
    db_ids = np.array([r[0] for r in db], dtype=np.int64)
    db_xy = np.array([(r[1], r[2]) for r in db], dtype=np.float64).reshape(-1, 2)
    if not queries:
        return RecallEvaluation(radius_m, [], db_xy, [0.0] * max_n)
    q_xy = np.array([(r[1], r[2]) for r in queries], dtype=np.float64)
    k = max(1, min(max_n, len(db_ids)))
    ids, _ = indexes.search(m.id, m.descriptor_dim, stack_descriptors([r[3] for r in queries], m.descriptor_dim), k)
    position = {int(pid): i for i, pid in enumerate(db_ids)}
    tree = cKDTree(db_xy) if len(db_xy) else None
    outcomes = []
    for qi, row in enumerate(queries):
        positives = set() if tree is None else {int(db_ids[j]) for j in tree.query_ball_point(q_xy[qi], radius_m)}
        ranked = [int(p) for p in ids[qi] if p >= 0]
        first = next((r + 1 for r, p in enumerate(ranked) if p in positives), None)
        top1 = tuple(db_xy[position[ranked[0]]]) if ranked and ranked[0] in position else None
        outcomes.append(QueryOutcome(int(row[0]), float(q_xy[qi, 0]), float(q_xy[qi, 1]), first, bool(positives), top1))
    hits = [o.first_hit for o in outcomes if o.has_positive]
    return RecallEvaluation(radius_m, outcomes, db_xy, [ar_at_n(hits, n) for n in range(1, max_n + 1)])
