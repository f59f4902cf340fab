"""Geometric verification of a window query's top-k (gspr.verify), run where the query's result is stored.

The worker sends the query window's local map with its descriptor; the candidates' maps come from
``place_geometry``. Verified hits move up by registration fitness; every hit carries its verification (or why
there is none: no geometry stored, a corrupt blob, too few points), the relative transform and the query's
estimated global pose; the answer carries ``match``. The neighbour search (gspr.verify) reads the map's places
near a verified pose from ``places`` (database traversals only, as retrieval does); a place it adds carries its
descriptor distance to the query and ``neighbour_of``. A map's thresholds come from ``map_verification`` (calibrated
by ``gspr eval run --verify --calibrate``), else gspr.verify's defaults.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from gspr_service.store.places import map_thresholds, place_geometries, places_near
from gspr_service.store.search import Hit
from gspr_service.store.vectors import descriptor_from_bytes


def _flat(a: np.ndarray) -> list[float] | None:
    """Row-major values, or None when any is not finite (JSON has no infinity; a registration with too few
    inliers has no covariance)."""
    values = np.asarray(a, np.float64).reshape(-1)
    return [float(v) for v in values] if np.all(np.isfinite(values)) else None


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _nearby(session: Session, map_id: int, descriptor: np.ndarray, found: dict[int, dict[str, Any]]):
    """gspr.verify's neighbour lookup over the store; each place it returns is remembered as a hit dict."""
    from gspr.verify import Candidate

    def nearby(xy: np.ndarray, radius_m: float) -> list[Candidate]:
        out = []
        for p, traversal, geometry in places_near(session, map_id, float(xy[0]), float(xy[1]), radius_m):
            d = float(((descriptor_from_bytes(p.descriptor) - descriptor) ** 2).sum())
            found.setdefault(p.id, Hit.of(p, traversal, d).as_dict())
            out.append(Candidate(p.id, d, np.asarray(p.pose, np.float64).reshape(4, 4), geometry))
        return out
    return nearby


def verify_hits(session: Session, map_id: int, hits: list[dict[str, Any]], query_geometry: bytes | None,
                geometry_error: str | None, k: int, descriptor: np.ndarray | None = None,
                neighbours: int = 0) -> tuple[list[dict[str, Any]], str, str]:
    """(re-ranked hit dicts with ``verification``, match, reason) for a window query's hits (``Hit.as_dict``);
    given the query's unit ``descriptor``, up to ``neighbours`` places near the verified poses join them."""
    from gspr.verify import Candidate, GeometryDecodeError, VerifyConfig, VerifyThresholds, decode_geometry, verify

    if query_geometry is None:
        reason = geometry_error or "the query window has no geometry"
        return [{**h, "verification": {"verified": False, "reason": reason}} for h in hits], "unknown", reason
    try:
        query = decode_geometry(query_geometry)
    except GeometryDecodeError as e:
        return [{**h, "verification": {"verified": False, "reason": str(e)}} for h in hits], "unknown", str(e)
    stored = map_thresholds(session, map_id)
    thresholds = VerifyThresholds.from_dict(stored) if stored else VerifyThresholds()
    search = descriptor is not None and neighbours > 0
    config = VerifyConfig(top_k=max(1, k), thresholds=thresholds, neighbours=neighbours if search else 0)
    geoms = place_geometries(session, [int(h["place_id"]) for h in hits[:k]])
    by_id = {int(h["place_id"]): h for h in hits}
    cands = [Candidate(int(h["place_id"]), float(h["descriptor_distance_sq"]),
                       np.asarray(h["pose"], np.float64).reshape(4, 4), geoms.get(int(h["place_id"]))) for h in hits]
    found: dict[int, dict[str, Any]] = {}
    nearby = _nearby(session, map_id, np.asarray(descriptor, np.float32), found) if search else None
    answer = verify(query, cands, config, nearby)
    by_id = {**found, **by_id}
    out = []
    for hit in answer.hits:
        v: dict[str, Any] = {"verified": hit.verified, "reason": hit.reason, "neighbour_of": hit.neighbour_of}
        if hit.verified and hit.registration is not None and hit.pose is not None:
            r = hit.registration
            v.update(fitness=_finite(r.fitness), rmse_m=_finite(r.rmse), inliers=r.inliers,
                     relative_transform=_flat(r.transform),
                     estimated_pose=_flat(hit.pose), covariance=_flat(r.covariance), refined=r.refined)
        out.append({**by_id[hit.place_id], "verification": v})
    return out, answer.match, answer.reason
