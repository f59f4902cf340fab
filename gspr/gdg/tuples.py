"""Training tuples: 1 query, positives within 9 m and negatives beyond 18 m, drawn with replacement
(GSPR's tuples). Hard-negative mining is coded but disabled in GSPR, so it is absent here too."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class TupleConfig:
    positives: int = 2  # GSPR pos_num
    negatives: int = 6  # GSPR neg_num
    positive_radius_m: float = 9.0  # positives: other windows within this xy distance
    negative_radius_m: float = 18.0  # negatives: windows farther than this

    def __post_init__(self) -> None:
        if self.positives < 1 or self.negatives < 1:
            raise ValueError("TupleConfig: positives and negatives must be >= 1")
        if not 0 < self.positive_radius_m <= self.negative_radius_m:
            raise ValueError("TupleConfig: need 0 < positive_radius_m <= negative_radius_m")

    @property
    def size(self) -> int:
        return 1 + self.positives + self.negatives


class TupleSampler:
    """Index tuples over windows at ``xy`` (N, 2). A window is never its own positive (GSPR's code allows it
    because its training queries include database frames; a self-positive carries no signal)."""

    def __init__(self, xy: np.ndarray, config: TupleConfig | None = None):
        self.config = config = config or TupleConfig()
        self.xy = np.asarray(xy, dtype=np.float64)
        if self.xy.ndim != 2 or self.xy.shape[1] != 2:
            raise ValueError(f"xy: expected (N, 2), got {self.xy.shape}")
        tree = cKDTree(self.xy)
        near = tree.query_ball_point(self.xy, config.positive_radius_m)
        not_far = tree.query_ball_point(self.xy, config.negative_radius_m)
        n = self.xy.shape[0]
        self._positives = [np.setdiff1d(np.asarray(p, dtype=np.int64), [i]) for i, p in enumerate(near)]
        self._not_negative = [np.asarray(sorted(p), dtype=np.int64) for p in not_far]
        self.queries = np.array(
            [i for i in range(n) if self._positives[i].size and self._not_negative[i].size < n], dtype=np.int64
        )

    def positives(self, query: int) -> np.ndarray:
        """Every window within ``positive_radius_m`` of ``query``, itself excluded."""
        return self._positives[query]

    def negatives(self, query: int) -> np.ndarray:
        """Every window farther than ``negative_radius_m`` from ``query``."""
        return np.setdiff1d(np.arange(self.xy.shape[0]), self._not_negative[query], assume_unique=True)

    def sample(self, query: int, rng: np.random.Generator) -> np.ndarray:
        """(1 + positives + negatives,) indices: the query, its positives, its negatives."""
        positives = self.positives(query)
        if positives.size == 0:
            raise ValueError(f"query: window {query} has no positive within {self.config.positive_radius_m} m")
        candidates = self.negatives(query)
        if candidates.size == 0:
            raise ValueError(f"query: window {query} has no negative beyond {self.config.negative_radius_m} m")
        return np.concatenate(
            [
                [query],
                rng.choice(positives, size=self.config.positives, replace=True),
                rng.choice(candidates, size=self.config.negatives, replace=True),
            ]
        ).astype(np.int64)
