"""Validation retrieval for training: AR@N of held-out windows against the training windows.

A minimal exact-search AR@N kept private to the descriptor trainer until ``gspr.eval.metrics`` exists; it
follows the definition shared by AutoPlace, LCPR and GSPR (METHOD.md 3): the percentage of queries with at
least one ground-truth database window among their top-N L2 neighbours. Queries with no database window
within the radius are left out, as the protocol filters them."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def average_recall(
    query_desc: np.ndarray,
    db_desc: np.ndarray,
    query_xy: np.ndarray,
    db_xy: np.ndarray,
    radius_m: float = 9.0,
    ns: tuple[int, ...] = (1, 5, 10),
) -> dict[int, float]:
    """{N: AR@N in percent}; NaN for every N when no query has a ground-truth window."""
    if query_desc.shape[0] != query_xy.shape[0] or db_desc.shape[0] != db_xy.shape[0]:
        raise ValueError("descriptors and positions must have the same number of rows")
    truth = cKDTree(np.asarray(db_xy, dtype=np.float64)).query_ball_point(np.asarray(query_xy, dtype=np.float64), radius_m)
    has_truth = np.array([len(t) > 0 for t in truth], dtype=bool)
    if not has_truth.any():
        return {n: float("nan") for n in ns}
    q, d = np.asarray(query_desc, dtype=np.float64), np.asarray(db_desc, dtype=np.float64)
    d2 = (q**2).sum(1)[:, None] + (d**2).sum(1)[None, :] - 2.0 * q @ d.T
    ranking = np.argsort(d2, axis=1, kind="stable")
    out = {}
    for n in ns:
        hit = [bool(set(ranking[q, :n].tolist()) & set(truth[q])) for q in np.flatnonzero(has_truth)]
        out[n] = 100.0 * float(np.mean(hit))
    return out
