"""Gently rolling terrain: a town built on a smooth height field instead of a flat plane.

Real streets climb and fall by a few percent, so a LiDAR sees the road ahead tilt away from its own ground plane
and revisits of a place can differ in pitch. The height field is a sum of a few long-wavelength plane waves whose
amplitudes bound the steepest grade by ``slope_grade``. Everything is built flat and then lifted vertex by vertex
(walls stay vertical; over a car's length the shear is a few millimetres), and the ego pose tilts with the road so
the road stays at z = 0 in the ego frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from gspr.sim.config import RoadConfig
from gspr.sim.mesh import Mesh
from gspr.sim.roads import RoadNetwork

#: plane waves summed into the height field.
WAVES = 3
#: where a car's wheels touch the road, in its own frame (m; x from the ego reference on the rear axle, y left):
#: its pose is the plane through them.
WHEELS = np.array([[0.0, 0.8], [0.0, -0.8], [2.6, 0.8], [2.6, -0.8]])


@dataclass(frozen=True)
class Terrain:
    direction: np.ndarray  # (K, 2) unit vectors
    wavenumber: np.ndarray  # (K,) rad/m
    amplitude: np.ndarray  # (K,) m
    phase: np.ndarray  # (K,) rad

    @staticmethod
    def from_config(cfg: RoadConfig, rng: np.random.Generator) -> "Terrain":
        angle = rng.uniform(0, 2 * np.pi, WAVES)
        k = 2 * np.pi / rng.uniform(*cfg.slope_wavelength, WAVES)
        # each wave's steepest grade is amplitude * wavenumber; the sum of them bounds the field's grade
        return Terrain(np.stack([np.cos(angle), np.sin(angle)], 1), k, cfg.slope_grade / (WAVES * k),
                       rng.uniform(0, 2 * np.pi, WAVES))

    def _arg(self, xy: np.ndarray) -> np.ndarray:
        return (np.asarray(xy, dtype=np.float64).reshape(-1, 2) @ self.direction.T) * self.wavenumber + self.phase

    def height(self, xy: np.ndarray) -> np.ndarray:
        """(n,) m above the flat town's ground at points (n, 2)."""
        return np.sin(self._arg(xy)) @ self.amplitude

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) dz/dx, dz/dy."""
        return (np.cos(self._arg(xy)) * self.amplitude * self.wavenumber) @ self.direction

    def lift(self, mesh: Mesh) -> Mesh:
        """The mesh with every vertex raised by the terrain under it."""
        return lifted(mesh, self.height)

    def pose(self, x: float, y: float, yaw: float) -> np.ndarray:
        """ego -> world standing on the terrain at (x, y) heading ``yaw``: z up along the surface normal, x the
        heading projected onto the surface."""
        g = self.gradient(np.array([[x, y]]))[0]
        n = np.array([-g[0], -g[1], 1.0])
        n /= np.linalg.norm(n)
        f = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        f -= (f @ n) * n
        f /= np.linalg.norm(f)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([f, np.cross(n, f), n])
        T[:3, 3] = [x, y, float(self.height(np.array([[x, y]]))[0])]
        return T


@dataclass
class RoadSurface:
    """What road users stand on: the terrain plus a crowned carriageway (either may be absent)."""

    terrain: Terrain | None
    roads: RoadNetwork

    def height(self, xy: np.ndarray) -> np.ndarray:
        """(n,) m above the flat town's ground plane at points (n, 2)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        z = self.roads.road_lift(xy).astype(np.float64)
        return z if self.terrain is None else z + self.terrain.height(xy)

    def lift(self, mesh: Mesh) -> Mesh:
        """The mesh with every vertex raised by the surface under it."""
        return lifted(mesh, self.height)

    def pose(self, x: float, y: float, yaw: float) -> np.ndarray:
        """ego -> world of a car at (x, y) heading ``yaw`` resting on its four wheels (the least-squares plane
        through the surface under them): z up along that plane's normal, x the heading within it."""
        c, s = np.cos(yaw), np.sin(yaw)
        fwd, left = np.array([c, s]), np.array([-s, c])
        pts = np.array([x, y]) + WHEELS[:, :1] * fwd + WHEELS[:, 1:] * left
        A = np.column_stack([np.ones(len(WHEELS)), WHEELS])
        a, b, g = np.linalg.lstsq(A, self.height(pts), rcond=None)[0]
        tf = np.array([c, s, b])
        tl = np.array([-s, c, g])
        n = np.cross(tf, tl)
        n /= np.linalg.norm(n)
        xa = tf / np.linalg.norm(tf)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([xa, np.cross(n, xa), n])
        T[:3, 3] = [x, y, a]
        return T


def graded_axis(extent: float, inner: float, cell: float, growth: float = 1.25) -> np.ndarray:
    """Grid lines over [-extent, extent]: ``cell`` apart within +-inner, then each step ``growth`` times the last
    (the far ground needs no detail; one tensor grid, so no cracks between fine and coarse cells)."""
    inner = min(inner, extent)
    near = np.arange(0.0, inner, cell)
    lines = [*near, inner]
    step = cell
    while lines[-1] < extent:
        step *= growth
        lines.append(min(lines[-1] + step, extent))
    half = np.asarray(lines)
    return np.concatenate([-half[:0:-1], half])


def ground_grid(centre: np.ndarray, extent: float, inner: float, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) at z = 0 and triangles (T, 3) of a square grid of half-size ``extent`` about ``centre``,
    ``cell`` apart within ``inner`` of it and coarser beyond."""
    ax = graded_axis(extent, inner, cell)
    n = len(ax)
    gx, gy = np.meshgrid(ax + centre[0], ax + centre[1], indexing="ij")
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    v00 = (i * n + j).ravel()
    v10, v01, v11 = v00 + n, v00 + 1, v00 + n + 1
    tris = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return verts, tris


def lifted(mesh: Mesh, height: Callable[[np.ndarray], np.ndarray]) -> Mesh:
    """``mesh`` with every vertex raised by ``height`` of its (x, y)."""
    if len(mesh) == 0:
        return mesh
    v = mesh.vertices.copy()
    v[:, 2] += height(v[:, :2]).astype(np.float32)
    return Mesh(v, mesh.triangles, mesh.kind, mesh.label, mesh.instance, mesh.albedo, mesh.style, mesh.u0)
