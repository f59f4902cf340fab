"""Place-recognition metrics: average top-N recall (AR@N, AR@1%) and maximum F1, as GSPR's evaluation reports them.

AR@N is the percentage of queries that have at least one *true* database place (a database frame within the
radius of the query's position) among their N nearest descriptors; it is cumulative in N. This is the
definition shared by AutoPlace, LCPR and GSPR. Every query counts in the denominator, so a query with no
database frame within the radius is a miss (the split's 9 m filter makes such queries absent at 9 m).
The paper's radius is 9 m; GSPR's code uses 18 m; both are reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from gspr.index import make_index


@dataclass(frozen=True)
class EvalConfig:
    #: true-match radii in metres: 9 m is the paper's protocol (and LCPR's), 18 m is GSPR test.py's.
    radii: tuple[float, ...] = (9.0, 18.0)
    #: N of AR@N (GSPR test.py prints 1, 5, 10, 20 and 1 %).
    ns: tuple[int, ...] = (1, 5, 10, 20)
    #: also report AR@1%: N = 1 % of the database size, at least 1 (PointNetVLAD's rule).
    one_percent: bool = True
    #: neighbours retrieved per query (GSPR test.py: faiss top 100); raised to cover max(ns) and the 1 % N.
    top_k: int = 100
    #: number of evenly spaced top-1 distance thresholds for max F1 (GSPR test.py: 1000).
    f1_thresholds: int = 1000

    def __post_init__(self) -> None:
        if not self.radii or any(r <= 0 for r in self.radii):
            raise ValueError(f"radii: expected positive distances, got {self.radii}")
        if not self.ns or any(n < 1 for n in self.ns):
            raise ValueError(f"ns: expected positive integers, got {self.ns}")
        if self.top_k < 1 or self.f1_thresholds < 2:
            raise ValueError(f"top_k/f1_thresholds: expected >= 1 / >= 2, got {self.top_k} / {self.f1_thresholds}")

    def k_for(self, num_database: int) -> int:
        """Neighbours to retrieve so that every reported N is covered."""
        k = max(self.top_k, max(self.ns))
        if self.one_percent:
            k = max(k, one_percent_n(num_database))
        return min(k, max(num_database, 1))


def one_percent_n(num_database: int) -> int:
    """N of AR@1%: round(1 % of the database), at least 1."""
    return max(int(round(num_database / 100.0)), 1)


@dataclass(frozen=True)
class RecallResult:
    """Per-query first-hit ranks, from which any AR@N follows."""

    radii: tuple[float, ...]
    ns: tuple[int, ...]
    num_database: int
    #: radius -> (Q,) 0-based rank of the first true database place in the ranked list, -1 if none in the top K.
    first_hit_rank: dict[float, np.ndarray]
    #: (Q,) distance in metres from each query to its nearest database frame (inf with an empty database).
    nearest_db_m: np.ndarray
    #: whether AR@1% is reported.
    one_percent: bool = True
    #: K, the length of the ranked lists.
    k: int = 0

    @property
    def num_queries(self) -> int:
        return int(next(iter(self.first_hit_rank.values())).shape[0])

    @property
    def one_percent_n(self) -> int:
        return one_percent_n(self.num_database)

    def has_match(self, radius: float | None = None) -> np.ndarray:
        """(Q,) bool: the database holds a true place for the query (an upper bound on its hits)."""
        return self.nearest_db_m <= (self.radii[0] if radius is None else float(radius))

    def covers(self, n: int) -> bool:
        """Whether AR@n is determined: the ranked lists hold n entries or the whole database."""
        return n <= self.k or self.k >= self.num_database

    def recall_at(self, n: int, radius: float | None = None) -> float:
        """AR@n in percent at ``radius`` (default: the first radius)."""
        if not self.covers(n):
            raise ValueError(f"n: AR@{n} needs ranked lists of {n} entries, these have {self.k}")
        ranks = self.first_hit_rank[self.radii[0] if radius is None else float(radius)]
        if ranks.size == 0:
            return 0.0
        return float(100.0 * np.mean((ranks >= 0) & (ranks < n)))

    def recall_one_percent(self, radius: float | None = None) -> float:
        return self.recall_at(self.one_percent_n, radius)

    def curve(self, radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(N = 1..K, AR@N in percent) for plotting."""
        ranks = self.first_hit_rank[self.radii[0] if radius is None else float(radius)]
        n = np.arange(1, self.k + 1)
        hits = np.bincount(ranks[ranks >= 0], minlength=self.k)[: self.k]
        return n, 100.0 * np.cumsum(hits) / max(ranks.size, 1)

    def to_dict(self) -> dict:
        out = {
            "num_queries": self.num_queries,
            "num_database": self.num_database,
            "k": self.k,
            "radii_m": list(self.radii),
            "ns": list(self.ns),
            "recall": {f"{r:g}": {str(n): self.recall_at(n, r) for n in self.ns} for r in self.radii},
            "queries_with_match": {f"{r:g}": int(self.has_match(r).sum()) for r in self.radii},
            # per query, in the split's query order: lets reports be compared query by query (paired)
            "first_hit_rank": {f"{r:g}": [int(v) for v in self.first_hit_rank[r]] for r in self.radii},
        }
        if self.one_percent:
            out["one_percent_n"] = self.one_percent_n
            out["recall_one_percent"] = {f"{r:g}": self.recall_one_percent(r) for r in self.radii}
        return out


def _check_xy(xy: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (n, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def recall_at_n(
    query_xy: np.ndarray,
    db_xy: np.ndarray,
    ranked_db_indices: np.ndarray,
    radii: tuple[float, ...] = (9.0, 18.0),
    ns: tuple[int, ...] = (1, 5, 10, 20),
    one_percent: bool = True,
) -> RecallResult:
    """AR@N from ranked retrieval results.

    ``ranked_db_indices[q]`` lists database *rows* (indices into ``db_xy``) nearest first in descriptor space;
    ``-1`` pads short lists. A database row is a true place for query q when its xy lies within ``radius``
    (inclusive) of ``query_xy[q]``. K (the list length) must cover max(ns) and, with ``one_percent``, the 1 % N,
    unless the lists hold the whole database.
    """
    query_xy, db_xy = _check_xy(query_xy, "query_xy"), _check_xy(db_xy, "db_xy")
    ranked = np.asarray(ranked_db_indices)
    if ranked.ndim != 2 or ranked.shape[0] != query_xy.shape[0]:
        raise ValueError(f"ranked_db_indices: expected shape ({query_xy.shape[0]}, K), got {ranked.shape}")
    if not np.issubdtype(ranked.dtype, np.integer):
        raise ValueError(f"ranked_db_indices: expected integer rows, got dtype {ranked.dtype}")
    if ranked.size and (ranked.min() < -1 or ranked.max() >= db_xy.shape[0]):
        raise ValueError(f"ranked_db_indices: rows must lie in [-1, {db_xy.shape[0]})")
    radii = tuple(float(r) for r in radii)
    if not radii or min(radii) <= 0:
        raise ValueError(f"radii: expected positive distances, got {radii}")
    ns = tuple(int(n) for n in ns)
    if not ns or min(ns) < 1:
        raise ValueError(f"ns: expected positive integers, got {ns}")
    k = ranked.shape[1]
    need = max(max(ns), one_percent_n(db_xy.shape[0]) if one_percent else 1)
    if need > k and k < db_xy.shape[0]:  # lists that hold the whole database determine every N
        raise ValueError(f"ranked_db_indices: {k} columns, but N up to {need} is reported; retrieve more neighbours")

    valid = ranked >= 0
    gap = db_xy[np.where(valid, ranked, 0)] - query_xy[:, None, :]
    dist = np.sqrt(np.einsum("qkc,qkc->qk", gap, gap))
    first = {}
    for r in radii:
        hit = valid & (dist <= r)
        first[r] = np.where(hit.any(axis=1), hit.argmax(axis=1), -1).astype(np.int64)
    if db_xy.shape[0] and query_xy.shape[0]:
        nearest, _ = cKDTree(db_xy).query(query_xy, k=1)
    else:
        nearest = np.full(query_xy.shape[0], np.inf)
    return RecallResult(radii, ns, int(db_xy.shape[0]), first, np.asarray(nearest, dtype=np.float64), one_percent, k)


@dataclass(frozen=True)
class MaxF1Result:
    f1: float
    threshold: float
    precision: float
    recall: float
    #: the whole precision-recall sweep, one entry per threshold.
    thresholds: np.ndarray = field(repr=False)
    precisions: np.ndarray = field(repr=False)
    recalls: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        return {"max_f1": self.f1, "threshold": self.threshold, "precision": self.precision, "recall": self.recall}


def max_f1(
    top1_distances: np.ndarray,
    top1_is_correct: np.ndarray,
    thresholds: int | np.ndarray = 1000,
    has_match: np.ndarray | None = None,
) -> MaxF1Result:
    """Maximum F1 of the loop-closure decision "accept the top-1 candidate when its descriptor distance <= tau".

    For each threshold tau, each query is one of:
    - TP: accepted and the top-1 candidate is a true place;
    - FP: accepted and the top-1 candidate is not a true place;
    - FN: rejected although the database holds a true place for the query (``has_match``; default: every
      query, as the split's filter guarantees at its radius);
    - TN: rejected and the database holds no true place.
    precision = TP / (TP + FP), recall = TP / (TP + FN), F1 = 2PR / (P + R), each 0 where undefined.
    This is the usual place-recognition definition (a missed revisit is a false negative whatever the top-1 was).
    GSPR's test.py instead counts a rejected query as FN only when its top-1 was correct: pass
    ``has_match=top1_is_correct`` to reproduce it.

    ``thresholds``: a count of evenly spaced values from the smallest to the largest top-1 distance (GSPR: 1000),
    or the threshold values themselves.
    """
    d = np.asarray(top1_distances, dtype=np.float64).reshape(-1)
    ok = np.asarray(top1_is_correct).reshape(-1)
    if ok.dtype != bool or ok.shape != d.shape:
        raise ValueError(f"top1_is_correct: expected a bool array of shape {d.shape}, got {ok.dtype} {ok.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("top1_distances: contains NaN or infinite values")
    match = np.ones_like(ok) if has_match is None else np.asarray(has_match).reshape(-1)
    if match.dtype != bool or match.shape != d.shape:
        raise ValueError(f"has_match: expected a bool array of shape {d.shape}")
    if np.any(ok & ~match):
        raise ValueError("has_match: a query whose top-1 is correct must have a match")
    if isinstance(thresholds, (int, np.integer)):
        if thresholds < 1:
            raise ValueError(f"thresholds: expected a positive count, got {thresholds}")
        taus = np.linspace(d.min(), d.max(), int(thresholds)) if d.size else np.zeros(0)
    else:
        taus = np.sort(np.asarray(thresholds, dtype=np.float64).reshape(-1))

    order = np.argsort(d, kind="stable")
    d_sorted = d[order]
    tp_cum = np.concatenate([[0], np.cumsum(ok[order])])
    match_cum = np.concatenate([[0], np.cumsum(match[order])])
    accepted = np.searchsorted(d_sorted, taus, side="right")
    tp = tp_cum[accepted]
    fp = accepted - tp
    fn = match_cum[-1] - match_cum[accepted]
    with np.errstate(divide="ignore", invalid="ignore"):
        precision = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0.0)
        recall = np.where(tp + fn > 0, tp / np.maximum(tp + fn, 1), 0.0)
        f1 = np.where(precision + recall > 0, 2 * precision * recall / (precision + recall), 0.0)
    if taus.size == 0:
        return MaxF1Result(0.0, float("nan"), 0.0, 0.0, taus, precision, recall)
    best = int(np.argmax(f1))
    return MaxF1Result(float(f1[best]), float(taus[best]), float(precision[best]), float(recall[best]), taus, precision, recall)


def search_topk(
    db_descriptors: np.ndarray, query_descriptors: np.ndarray, k: int, kind: str = "exact", **params
) -> tuple[np.ndarray, np.ndarray]:
    """(rows (Q, k) into ``db_descriptors``, -1 padded; squared L2 distances (Q, k)), nearest first, through a
    ``gspr.index`` index (exact by default, as GSPR's faiss IndexFlatL2)."""
    db = np.asarray(db_descriptors, dtype=np.float32)
    if db.ndim != 2:
        raise ValueError(f"db_descriptors: expected shape (n, dim), got {db.shape}")
    index = make_index(kind, dim=db.shape[1], **params)
    index.add(np.arange(db.shape[0], dtype=np.int64), db)
    return index.search(query_descriptors, k)


@dataclass(frozen=True)
class MethodResult:
    """One method's retrieval evaluated on one split: recall at every radius, max F1 at the first radius."""

    name: str
    recall: RecallResult
    f1: MaxF1Result | None = None

    def to_dict(self) -> dict:
        out = {"name": self.name, **self.recall.to_dict()}
        if self.f1 is not None:
            out["f1"] = {"radius_m": self.recall.radii[0], **self.f1.to_dict()}
        return out


def evaluate_method(
    name: str,
    query_xy: np.ndarray,
    db_xy: np.ndarray,
    ranked_db_indices: np.ndarray,
    ranked_distances: np.ndarray | None = None,
    config: EvalConfig | None = None,
) -> MethodResult:
    """AR@N at every radius and, when distances are given, max F1 of the top-1 decision at the first radius."""
    config = config or EvalConfig()
    recall = recall_at_n(query_xy, db_xy, ranked_db_indices, config.radii, config.ns, config.one_percent)
    f1 = None
    if ranked_distances is not None:
        dist = np.asarray(ranked_distances, dtype=np.float64)
        if dist.shape != np.shape(ranked_db_indices):
            raise ValueError(f"ranked_distances: expected shape {np.shape(ranked_db_indices)}, got {dist.shape}")
        have_top1 = np.asarray(ranked_db_indices)[:, 0] >= 0
        if have_top1.all():
            r0 = config.radii[0]
            f1 = max_f1(dist[:, 0], recall.first_hit_rank[r0] == 0, config.f1_thresholds, recall.has_match(r0))
    return MethodResult(name, recall, f1)


__all__ = [
    "EvalConfig",
    "MaxF1Result",
    "MethodResult",
    "RecallResult",
    "evaluate_method",
    "max_f1",
    "one_percent_n",
    "recall_at_n",
    "search_topk",
]
