"""Smooth paths along the road network: lane lines offset from the centre line, corners rounded.

Vehicles, pedestrians and the ego all move along a :class:`Path` by arc length, so their heading is the path's
tangent and their speed is whatever the caller integrates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.sim.roads import RoadNetwork

#: points per rounded corner (quadratic Bezier between the tangent points).
CORNER_SAMPLES = 10


@dataclass
class Path:
    points: np.ndarray  # (P, 2)
    cumlen: np.ndarray  # (P,) arc length at each point

    @staticmethod
    def from_points(points: np.ndarray) -> "Path":
        points = np.asarray(points, dtype=np.float64)
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        points = points[keep]
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        return Path(points, np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        return float(self.cumlen[-1])

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 2) and headings (n,) at arc lengths ``s`` (clamped to the path)."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=np.float64)), 0.0, self.length)
        i = np.clip(np.searchsorted(self.cumlen, s, side="right") - 1, 0, len(self.points) - 2)
        d = self.points[i + 1] - self.points[i]
        seg = self.cumlen[i + 1] - self.cumlen[i]
        f = (s - self.cumlen[i]) / seg
        return self.points[i] + f[:, None] * d, np.arctan2(d[:, 1], d[:, 0])

    def project(self, xy: np.ndarray, hint: float | None = None, window: float = 60.0) -> float:
        """Arc length of the path point nearest ``xy``; with ``hint``, only within +-window of it (a route may
        pass the same place twice)."""
        a, b = self.points[:-1], self.points[1:]
        seg = self.cumlen[1:] - self.cumlen[:-1]
        d = (b - a) / seg[:, None]
        f = np.clip(np.einsum("ij,ij->i", np.asarray(xy) - a, d), 0.0, seg)
        dist = np.linalg.norm(a + f[:, None] * d - xy, axis=1)
        if hint is not None:
            far = (self.cumlen[1:] < hint - window) | (self.cumlen[:-1] > hint + window)
            dist = np.where(far, np.inf, dist)
        k = int(np.argmin(dist))
        return float(self.cumlen[k] + f[k])

    def curvature(self, s: np.ndarray, window: float) -> np.ndarray:
        """Mean absolute curvature (1/m) over +-window/2 around each ``s`` (what limits speed in a turn)."""
        _, h0 = self.at(np.asarray(s) - window / 2)
        _, h1 = self.at(np.asarray(s) + window / 2)
        turn = np.abs(np.angle(np.exp(1j * (h1 - h0))))
        return turn / window


def offset_polyline(points: np.ndarray, offset: float | np.ndarray) -> np.ndarray:
    """The polyline shifted ``offset`` to its left (one number, or one per segment), with mitred joins."""
    p = np.asarray(points, dtype=np.float64)
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], 1)
    if np.ndim(offset) > 0:
        return _offset_varying(p, n, np.asarray(offset, dtype=np.float64))
    out = np.empty_like(p)
    out[0] = p[0] + offset * n[0]
    out[-1] = p[-1] + offset * n[-1]
    for k in range(1, len(p) - 1):
        m = n[k - 1] + n[k]
        out[k] = p[k] + offset * m / max(1.0 + float(n[k - 1] @ n[k]), 0.2)
    return out


def _offset_varying(p: np.ndarray, n: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Per-segment offsets: each join is where the two offset lines cross (their mean where nearly parallel)."""
    if len(off) != len(n):
        raise ValueError(f"need one offset per segment ({len(n)}), got {len(off)}")
    out = np.empty_like(p)
    out[0] = p[0] + off[0] * n[0]
    out[-1] = p[-1] + off[-1] * n[-1]
    for k in range(1, len(p) - 1):
        A = np.stack([n[k - 1], n[k]])
        if abs(np.linalg.det(A)) < 0.2:  # straight on or turning back: no useful crossing
            out[k] = p[k] + (off[k - 1] * n[k - 1] + off[k] * n[k]) / 2
        else:
            out[k] = p[k] + np.linalg.solve(A, off[k - 1 : k + 1])
    return out


def round_corners(points: np.ndarray, radius: float) -> np.ndarray:
    """Replace each interior vertex by a curve tangent to both neighbouring segments."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        return p
    out = [p[0]]
    for k in range(1, len(p) - 1):
        d0 = p[k] - p[k - 1]
        d1 = p[k + 1] - p[k]
        l0, l1 = np.linalg.norm(d0), np.linalg.norm(d1)
        d0, d1 = d0 / l0, d1 / l1
        turn = np.arccos(np.clip(d0 @ d1, -1.0, 1.0))
        if turn < 1e-3:
            out.append(p[k])
            continue
        tangent = min(radius * np.tan(turn / 2), 0.45 * l0, 0.45 * l1)
        t0, t1 = p[k] - d0 * tangent, p[k] + d1 * tangent
        w = np.linspace(0.0, 1.0, CORNER_SAMPLES)[:, None]
        out.extend((1 - w) ** 2 * t0 + 2 * w * (1 - w) * p[k] + w**2 * t1)
    out.append(p[-1])
    return np.array(out)


def lane_path(roads: RoadNetwork, route: list[int], offset: float | np.ndarray, radius: float) -> Path:
    """The path along junctions ``route`` at lateral ``offset`` (negative: right of travel; one number or one per
    road of the route) with round corners."""
    if len(route) < 2:
        raise ValueError(f"a route needs at least two junctions, got {route}")
    centre = roads.nodes[np.asarray(route)]
    return Path.from_points(round_corners(offset_polyline(centre, offset), radius))
