"""A synthetic town of Gaussians, seen from vehicle poses: data for descriptor tests, benchmarks and smoke
training before real MGS scenes exist.

A world holds building facades, poles and tree crowns as 3D Gaussians in world coordinates. A scene at a pose
(x, y, yaw) is the part within ``view_radius_m``, a random ``visible_fraction`` of it with a few centimetres of
jitter (two visits never see exactly the same Gaussians), moved into the ego frame (positions rotated, and the
quaternions too) and shuffled, as MGS scenes come in no meaningful order. Ground is absent, as after GSPR's
ground filter. Place recognition on it is a real task: nearby poses share structure, far ones do not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.mgs.raster.sh import SH_C0
from gspr.mgs.scene import SH_COEFFS, GaussianScene


@dataclass(frozen=True)
class WorldConfig:
    extent_m: float = 300.0  # square side of the town
    buildings: int = 90
    building_size_m: tuple[float, float] = (6.0, 22.0)  # footprint side range
    building_height_m: tuple[float, float] = (4.0, 16.0)
    facade_density: float = 0.9  # Gaussians per square metre of facade
    poles: int = 250
    pole_height_m: tuple[float, float] = (3.0, 8.0)
    pole_gaussians: int = 30
    trees: int = 120
    tree_radius_m: tuple[float, float] = (1.5, 3.0)
    tree_gaussians: int = 150
    min_height_m: float = 0.3  # GSPR's ground filter keeps z above this
    log_scale: tuple[float, float] = (-3.0, -1.5)  # log of Gaussian extents (5 cm to 22 cm)


@dataclass(frozen=True)
class ViewConfig:
    view_radius_m: float = 80.0
    visible_fraction: float = 0.85
    jitter_m: float = 0.03


class SyntheticWorld:
    """World Gaussians generated from ``seed``; :meth:`scene_at` renders the view from one pose."""

    def __init__(self, seed: int = 0, config: WorldConfig | None = None):
        self.config = config = config or WorldConfig()
        rng = np.random.default_rng(seed)
        parts = [self._buildings(rng), self._poles(rng), self._trees(rng)]
        self.means = np.concatenate([p[0] for p in parts]).astype(np.float32)
        self.colours = np.concatenate([p[1] for p in parts]).astype(np.float32)
        n = self.means.shape[0]
        self.log_scales = rng.uniform(*config.log_scale, size=(n, 3)).astype(np.float32)
        quats = rng.normal(size=(n, 4))
        self.quats = (quats / np.linalg.norm(quats, axis=1, keepdims=True)).astype(np.float32)
        self.opacity_logits = rng.normal(1.0, 1.0, size=n).astype(np.float32)

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def _buildings(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        m = cfg.buildings
        centre = rng.uniform(0.0, cfg.extent_m, size=(m, 2))
        size = rng.uniform(*cfg.building_size_m, size=(m, 2))
        height = rng.uniform(*cfg.building_height_m, size=m)
        yaw = rng.uniform(0.0, np.pi, size=m)
        perimeter = 2.0 * size.sum(axis=1)
        counts = rng.poisson(cfg.facade_density * perimeter * height)
        owner = np.repeat(np.arange(m), counts)
        # a point on the footprint outline at arc length t, then a height
        t = rng.uniform(0.0, 1.0, size=owner.shape[0]) * perimeter[owner]
        w, l = size[owner, 0], size[owner, 1]
        edges = np.stack([w, l, w, l], axis=1).cumsum(axis=1)
        side = (t[:, None] >= edges).sum(axis=1)
        before = np.where(side > 0, edges[np.arange(t.shape[0]), np.maximum(side - 1, 0)], 0.0)
        a = t - before
        local = np.select(
            [(side == k)[:, None] for k in range(3)],
            [np.stack([a, 0 * a], 1), np.stack([w, a], 1), np.stack([w - a, l], 1)],
            np.stack([0 * a, l - a], 1),
        ) - np.stack([w, l], 1) / 2
        c, s = np.cos(yaw[owner]), np.sin(yaw[owner])
        xy = centre[owner] + np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], 1)
        z = rng.uniform(cfg.min_height_m, 1.0, size=owner.shape[0]) * height[owner]
        base = rng.uniform(0.2, 0.9, size=(m, 3))
        colour = np.clip(base[owner] + rng.normal(0, 0.04, size=(owner.shape[0], 3)), 0, 1)
        return np.column_stack([xy, z]), colour

    def _poles(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        base = rng.uniform(0.0, cfg.extent_m, size=(cfg.poles, 2))
        height = rng.uniform(*cfg.pole_height_m, size=cfg.poles)
        owner = np.repeat(np.arange(cfg.poles), cfg.pole_gaussians)
        z = rng.uniform(cfg.min_height_m, 1.0, size=owner.shape[0]) * height[owner]
        xy = base[owner] + rng.normal(0, 0.08, size=(owner.shape[0], 2))
        colour = np.clip(0.45 + rng.normal(0, 0.05, size=(owner.shape[0], 3)), 0, 1)
        return np.column_stack([xy, z]), colour

    def _trees(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        base = rng.uniform(0.0, cfg.extent_m, size=(cfg.trees, 2))
        radius = rng.uniform(*cfg.tree_radius_m, size=cfg.trees)
        owner = np.repeat(np.arange(cfg.trees), cfg.tree_gaussians)
        offset = rng.normal(size=(owner.shape[0], 3))
        offset *= (radius[owner] * rng.uniform(0, 1, size=owner.shape[0]) ** (1 / 3))[:, None] / np.linalg.norm(
            offset, axis=1, keepdims=True
        )
        centre = np.column_stack([base, radius + 2.0])[owner]
        colour = np.clip([0.2, 0.5, 0.15] + rng.normal(0, 0.06, size=(owner.shape[0], 3)), 0, 1)
        return centre + offset, colour

    def scene_at(self, x: float, y: float, yaw: float, seed: int, view: ViewConfig | None = None) -> GaussianScene:
        """The Gaussians seen from pose (x, y, yaw), in the ego frame; ``seed`` fixes which are seen."""
        view = view or ViewConfig()
        rng = np.random.default_rng(seed)
        near = np.flatnonzero(np.hypot(self.means[:, 0] - x, self.means[:, 1] - y) < view.view_radius_m)
        seen = near[rng.random(near.shape[0]) < view.visible_fraction]
        seen = seen[rng.permutation(seen.shape[0])]
        means = self.means[seen] + rng.normal(0.0, view.jitter_m, size=(seen.shape[0], 3)).astype(np.float32)
        sh = np.zeros((seen.shape[0], SH_COEFFS, 3), dtype=np.float32)
        sh[:, 0] = (self.colours[seen] - 0.5) / SH_C0
        world = GaussianScene(
            means=means.astype(np.float32),
            log_scales=self.log_scales[seen].copy(),
            quats=self.quats[seen].copy(),
            sh=sh,
            opacity_logits=self.opacity_logits[seen].copy(),
        )
        return to_ego(world, x, y, yaw)


def rotate_translate(scene: GaussianScene, yaw: float, translation: tuple[float, float, float]) -> GaussianScene:
    """The scene rotated by ``yaw`` (radians) about z, then translated; quaternions rotate with it."""
    c, s = np.cos(yaw), np.sin(yaw)
    p = scene.means.astype(np.float64)
    means = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]]) + np.asarray(translation)
    quats = _quat_multiply(np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)]), scene.quats.astype(np.float64))
    return GaussianScene(
        means=means.astype(np.float32),
        log_scales=scene.log_scales.copy(),
        quats=quats.astype(np.float32),
        sh=scene.sh.copy(),
        opacity_logits=scene.opacity_logits.copy(),
    )


def to_ego(world: GaussianScene, x: float, y: float, yaw: float) -> GaussianScene:
    """World-frame Gaussians seen from pose (x, y, yaw), in that pose's ego frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    return rotate_translate(world, -yaw, (-(c * x + s * y), s * x - c * y, 0.0))


def _quat_multiply(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product q * r for one (4,) q and (N, 4) r, (w, x, y, z) order."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = r.T
    return np.stack(
        [
            w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
            w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
            w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
            w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
        ],
        axis=1,
    )


def loop_poses(count: int, centre: tuple[float, float], radius_m: float, phase: float = 0.0, lateral_m: float = 0.0) -> np.ndarray:
    """(count, 3) poses (x, y, yaw) driving once around a circle; ``phase`` (radians) and ``lateral_m`` shift a
    traversal along and across the road, so two traversals revisit places at different poses."""
    angle = phase + np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    r = radius_m + lateral_m
    return np.column_stack([centre[0] + r * np.cos(angle), centre[1] + r * np.sin(angle), angle + np.pi / 2])
