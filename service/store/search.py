"""Top-k places for a descriptor: index search joined with the place rows."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from gspr_service.store.indexes import MapIndexes
from gspr_service.store.models import Map, Place, Traversal


@dataclass(frozen=True)
class Hit:
    place_id: int
    traversal: str
    window_index: int
    window_id: str | None
    pose: list[float]
    timestamp: float
    #: squared L2 distance between the descriptors.
    distance: float
    #: cosine similarity, 1 - distance / 2 for unit descriptors: 1 is identical, higher is better.
    score: float

    @staticmethod
    def of(p: Place, traversal: str, distance: float) -> "Hit":
        """The hit of a stored place at squared descriptor distance ``distance``."""
        return Hit(p.id, traversal, p.window_index, p.window_id, list(p.pose), p.timestamp, float(distance),
                   1.0 - float(distance) / 2.0)

    def as_dict(self) -> dict:
        """The API's place hit: ``distance`` also under its unambiguous name (``distance`` stays for old clients)."""
        return {**asdict(self), "descriptor_distance_sq": self.distance}


def top_k(session: Session, indexes: MapIndexes, m: Map, descriptors: np.ndarray, k: int) -> list[list[Hit]]:
    """For each row of ``descriptors`` (L2-normalised), its k nearest places of map ``m``, nearest first."""
    ids, dists = indexes.search(m.id, m.descriptor_dim, descriptors, k)
    wanted = {int(i) for i in ids.reshape(-1) if i >= 0}
    rows = {}
    if wanted:
        for p, tname in session.execute(
            select(Place, Traversal.name).join(Traversal, Traversal.id == Place.traversal_id).where(Place.id.in_(wanted))
        ).all():
            rows[p.id] = (p, tname)
    out: list[list[Hit]] = []
    for qi in range(ids.shape[0]):
        hits = []
        for pid, d in zip(ids[qi], dists[qi]):
            if pid < 0 or int(pid) not in rows:
                continue  # padding, or a place deleted since the search
            p, tname = rows[int(pid)]
            hits.append(Hit.of(p, tname, d))
        out.append(hits)
    return out
