"""Ray casting through Open3D's Embree-backed RaycastingScene.

A traversal's static world (town plus its parked cars) is one scene, built once; the moving agents of a frame
form a second, small scene built per frame. A ray's hit is the nearer of the two, and shadow rays must clear both.
Only rays that can reach an agent (``dynamic_mask``, see :mod:`gspr.sim.culling`) are cast against the second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import open3d.core as o3c

from gspr.sim.mesh import Mesh

ATTRIBUTES = ("kind", "label", "instance", "albedo", "style", "u0")


@dataclass
class Hits:
    """First hits of N rays; attribute arrays are filled from the triangle hit (zeros where ``hit`` is False)."""

    t: np.ndarray  # (N,) float32 distance along the unit ray, inf on a miss
    hit: np.ndarray  # (N,) bool
    normal: np.ndarray  # (N, 3) float32 geometric normal (either side)
    kind: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    albedo: np.ndarray
    style: np.ndarray
    u0: np.ndarray


def make_rays(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N, 6) float32 rays [origin, unit direction] as RaycastingScene takes them (either may broadcast)."""
    rays = np.empty((origins.shape[0], 6), np.float32)
    rays[:, :3] = origins
    rays[:, 3:] = dirs
    return rays


def _scene(mesh: Mesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
                        o3c.Tensor(np.ascontiguousarray(mesh.triangles, dtype=np.uint32)))
    return scene


class StaticScene:
    """The part of the world that does not move during a traversal."""

    def __init__(self, mesh: Mesh, threads: int = 0):
        if len(mesh) == 0:
            raise ValueError("static mesh is empty")
        self.mesh, self.threads = mesh, threads
        self._scene = _scene(mesh)

    def with_dynamic(self, dynamic: Mesh, agent_corners: np.ndarray | None = None) -> "FrameScene":
        return FrameScene(self, dynamic, agent_corners)


class FrameScene:
    """The static scene plus one frame's agents (``agent_corners``: their boxes, for culling)."""

    def __init__(self, static: StaticScene, dynamic: Mesh, agent_corners: np.ndarray | None = None):
        self.static, self.dynamic = static, dynamic
        self.agent_corners = np.zeros((0, 8, 3)) if agent_corners is None else agent_corners
        self._dyn = _scene(dynamic) if len(dynamic) else None
        tables = [static.mesh, dynamic] if len(dynamic) else [static.mesh]
        self._attrs = {k: np.concatenate([getattr(m, k) for m in tables]) for k in ATTRIBUTES}

    def cast(self, rays: np.ndarray, dynamic_mask: np.ndarray | None = None) -> Hits:
        """First hits of (N, 6) ``rays``; ``dynamic_mask`` (N,) bool limits which rays may hit agents."""
        r = self.static._scene.cast_rays(o3c.Tensor.from_numpy(rays), nthreads=self.static.threads)
        t = r["t_hit"].numpy().copy()
        prim = r["primitive_ids"].numpy().astype(np.int64)
        normal = r["primitive_normals"].numpy().copy()
        hit = np.isfinite(t)
        if self._dyn is not None:
            idx = np.arange(len(rays)) if dynamic_mask is None else np.nonzero(dynamic_mask)[0]
            if idx.size:
                rd = self._dyn.cast_rays(o3c.Tensor.from_numpy(np.ascontiguousarray(rays[idx])), nthreads=self.static.threads)
                td = rd["t_hit"].numpy()
                closer = td < t[idx]
                sel = idx[closer]
                t[sel] = td[closer]
                normal[sel] = rd["primitive_normals"].numpy()[closer]
                prim[sel] = len(self.static.mesh) + rd["primitive_ids"].numpy()[closer].astype(np.int64)
                hit[sel] = True
        prim[~hit] = 0
        out = {k: v[prim] for k, v in self._attrs.items()}
        out["instance"][~hit] = -1
        for k in ("kind", "label", "style"):
            out[k][~hit] = 0
        return Hits(t, hit, normal, **out)

    def occluded(self, rays: np.ndarray, dynamic_mask: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: something lies along each ray (shadow test toward a light at infinity)."""
        if rays.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        occ = self.static._scene.test_occlusions(o3c.Tensor.from_numpy(rays), nthreads=self.static.threads).numpy()
        occ = occ.astype(bool)
        if self._dyn is not None:
            idx = np.nonzero(~occ if dynamic_mask is None else (~occ & dynamic_mask))[0]
            if idx.size:
                sub = np.ascontiguousarray(rays[idx])
                occ[idx] = self._dyn.test_occlusions(o3c.Tensor.from_numpy(sub), nthreads=self.static.threads).numpy() != 0
        return occ
