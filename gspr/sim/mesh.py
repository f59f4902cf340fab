"""Triangle meshes with per-triangle surface attributes, and the primitives the town is built from.

Each triangle carries what the renderer needs once a ray hits it: a material kind (which procedural shader
runs), a semantic label, an instance id (objects with boxes), a base albedo, a style index (which facade style,
whether lamps are lit) and a texture phase ``u0`` along the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_INSTANCE = -1


@dataclass(frozen=True)
class Surface:
    kind: int  # materials.MaterialKind
    label: int  # gspr.data.semantics.Label
    albedo: tuple[float, float, float]
    instance: int = NO_INSTANCE
    style: int = 0
    u0: float = 0.0


@dataclass
class Mesh:
    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) uint32
    kind: np.ndarray  # (T,) uint8
    label: np.ndarray  # (T,) uint8
    instance: np.ndarray  # (T,) int32
    albedo: np.ndarray  # (T, 3) float32
    style: np.ndarray  # (T,) int32
    u0: np.ndarray  # (T,) float32

    @staticmethod
    def empty() -> "Mesh":
        return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), np.zeros(0, np.uint8),
                    np.zeros(0, np.uint8), np.zeros(0, np.int32), np.zeros((0, 3), np.float32),
                    np.zeros(0, np.int32), np.zeros(0, np.float32))

    def __len__(self) -> int:
        return int(self.triangles.shape[0])

    @staticmethod
    def concat(meshes: list["Mesh"]) -> "Mesh":
        meshes = [m for m in meshes if len(m)]
        if not meshes:
            return Mesh.empty()
        offsets = np.cumsum([0] + [m.vertices.shape[0] for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.triangles + np.uint32(o) for m, o in zip(meshes, offsets)]),
            np.concatenate([m.kind for m in meshes]),
            np.concatenate([m.label for m in meshes]),
            np.concatenate([m.instance for m in meshes]),
            np.concatenate([m.albedo for m in meshes]),
            np.concatenate([m.style for m in meshes]),
            np.concatenate([m.u0 for m in meshes]),
        )

    def transformed(self, yaw: float, translation: np.ndarray) -> "Mesh":
        """This mesh rotated by ``yaw`` about +z, then translated (how agents are placed each frame)."""
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)
        v = self.vertices @ R.T + np.asarray(translation, dtype=np.float32)
        return Mesh(v.astype(np.float32), self.triangles, self.kind, self.label, self.instance, self.albedo,
                    self.style, self.u0)


def _rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def rectangle(center: np.ndarray, length: float, width: float, yaw: float) -> np.ndarray:
    """(4, 2) corners of an oriented rectangle, counter-clockwise."""
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * [length / 2, width / 2]
    return half @ _rot2(yaw).T + np.asarray(center, dtype=np.float64)[:2]


def regular_polygon(center: np.ndarray, radius: float, sides: int, phase: float = 0.0) -> np.ndarray:
    a = phase + 2 * np.pi * np.arange(sides) / sides
    return np.stack([np.cos(a), np.sin(a)], axis=1) * radius + np.asarray(center, dtype=np.float64)[:2]


class MeshBuilder:
    """Accumulates triangles with their surfaces; ``build()`` returns one Mesh."""

    def __init__(self) -> None:
        self._verts: list[np.ndarray] = []
        self._tris: list[np.ndarray] = []
        self._surf: list[tuple[Surface, int]] = []
        self._nv = 0

    def triangles(self, vertices: np.ndarray, faces: np.ndarray, surface: Surface) -> None:
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._verts.append(vertices)
        self._tris.append(faces + self._nv)
        self._surf.append((surface, faces.shape[0]))
        self._nv += vertices.shape[0]

    def quad(self, corners: np.ndarray, surface: Surface) -> None:
        """A planar quad from 4 corners in order."""
        self.triangles(corners, [[0, 1, 2], [0, 2, 3]], surface)

    def prism(self, polygon: np.ndarray, z0: float, z1: float, side: Surface, top: Surface | None = None,
              bottom: Surface | None = None) -> None:
        """A vertical extrusion of a convex counter-clockwise polygon; caps are optional."""
        poly = np.asarray(polygon, dtype=np.float64)
        k = poly.shape[0]
        lo = np.column_stack([poly, np.full(k, z0)])
        hi = np.column_stack([poly, np.full(k, z1)])
        verts = np.concatenate([lo, hi])
        i = np.arange(k)
        j = (i + 1) % k
        faces = np.concatenate([np.stack([i, j, j + k], 1), np.stack([i, j + k, i + k], 1)])
        self.triangles(verts, faces, side)
        fan = np.stack([np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)], 1)
        if top is not None:
            self.triangles(hi, fan, top)
        if bottom is not None:
            self.triangles(lo, fan[:, ::-1], bottom)

    def box(self, center_xy: np.ndarray, length: float, width: float, yaw: float, z0: float, z1: float,
            side: Surface, top: Surface | None = None, bottom: Surface | None = None) -> None:
        self.prism(rectangle(center_xy, length, width, yaw), z0, z1, side, top if top is not None else side, bottom)

    def gable(self, center_xy: np.ndarray, length: float, width: float, yaw: float, z_eaves: float, rise: float,
              roof: Surface, wall: Surface) -> None:
        """A gabled roof over a rectangle: two slopes meeting at a ridge along the length, triangular gable walls."""
        c = rectangle(center_xy, length, width, yaw)  # (+l,+w), (-l,+w), (-l,-w), (+l,-w)
        ridge = np.array([(c[0] + c[3]) / 2, (c[1] + c[2]) / 2])
        e = lambda p: np.append(p, z_eaves)  # noqa: E731
        r = lambda p: np.append(p, z_eaves + rise)  # noqa: E731
        self.quad(np.array([e(c[0]), r(ridge[0]), r(ridge[1]), e(c[1])]), roof)
        self.quad(np.array([e(c[2]), r(ridge[1]), r(ridge[0]), e(c[3])]), roof)
        self.triangles(np.array([e(c[3]), r(ridge[0]), e(c[0])]), [[0, 1, 2]], wall)
        self.triangles(np.array([e(c[1]), r(ridge[1]), e(c[2])]), [[0, 1, 2]], wall)

    def blob(self, center: np.ndarray, radii: np.ndarray, rng: np.random.Generator, jitter: float, surface: Surface) -> None:
        """A lumpy ellipsoid (a tree crown, a head): an icosphere subdivided once with jittered radii."""
        v, f = icosphere(1)
        r = 1.0 + jitter * (rng.random(v.shape[0]) - 0.5)
        self.triangles(v * r[:, None] * np.asarray(radii) + np.asarray(center), f, surface)

    def build(self) -> Mesh:
        if not self._tris:
            return Mesh.empty()
        counts = [n for _, n in self._surf]
        surfs = [s for s, _ in self._surf]
        rep = lambda values, dtype: np.repeat(np.asarray(values, dtype=dtype), counts, axis=0)  # noqa: E731
        return Mesh(
            np.concatenate(self._verts).astype(np.float32),
            np.concatenate(self._tris).astype(np.uint32),
            rep([s.kind for s in surfs], np.uint8),
            rep([s.label for s in surfs], np.uint8),
            rep([s.instance for s in surfs], np.int32),
            rep([s.albedo for s in surfs], np.float32),
            rep([s.style for s in surfs], np.int32),
            rep([s.u0 for s in surfs], np.float32),
        )


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere vertices (V, 3) and outward faces (F, 3)."""
    t = (1 + 5**0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in v]
    faces = list(f)
    for _ in range(subdivisions):
        mid: dict[tuple[int, int], int] = {}

        def midpoint(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                mid[key] = len(verts) - 1
            return mid[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(verts), np.array(faces, dtype=np.int64)
