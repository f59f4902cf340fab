"""Which rays can reach a frame's agents, so only those are cast against the per-frame agent scene.

Every test is conservative (a superset of the rays that can hit an agent's box), so culling never changes a
rendered result, only how much it costs: a camera ray can only hit an agent inside the image rectangle its
box corners project to, a LiDAR beam only if its azimuth lies within the box's azimuth span, and a shadow ray
toward the sun only from a point within the agent's shadow reach.
"""

from __future__ import annotations

import numpy as np

from gspr.sim.rig import CameraModel
from gspr.sim.traffic import AgentState

#: pixels of margin around projected boxes, and the near-plane depth below which a box counts as straddling (m).
PIXEL_MARGIN = 2
NEAR = 0.05
#: cell size (m) of the grid that marks where agents may cast shadows.
SHADOW_CELL = 2.0


def box_corners(states: list[AgentState]) -> np.ndarray:
    """(M, 8, 3) world corners of the agents' boxes."""
    out = np.empty((len(states), 8, 3))
    signs = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (0.0, 1.0)])
    for k, s in enumerate(states):
        local = signs * s.agent.shape.size
        c, si = np.cos(s.yaw), np.sin(s.yaw)
        out[k, :, 0] = s.xy[0] + local[:, 0] * c - local[:, 1] * si
        out[k, :, 1] = s.xy[1] + local[:, 0] * si + local[:, 1] * c
        out[k, :, 2] = local[:, 2]
    return out


def camera_mask(corners: np.ndarray, cam: CameraModel, cam_to_world: np.ndarray) -> np.ndarray:
    """(H*W,) bool: pixels whose rays may hit one of the boxes."""
    mask = np.zeros((cam.height, cam.width), bool)
    if len(corners) == 0:
        return mask.ravel()
    world_to_cam = np.linalg.inv(cam_to_world)
    pc = corners @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    for box in pc:
        z = box[:, 2]
        if np.all(z <= NEAR):
            continue
        if np.any(z <= NEAR):
            mask[:] = True  # the box straddles the camera plane: keep the whole image
            break
        uv = box @ cam.K.T
        uv = uv[:, :2] / uv[:, 2:3]
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - PIXEL_MARGIN
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + PIXEL_MARGIN
        if u1 < 0 or v1 < 0 or u0 >= cam.width or v0 >= cam.height:
            continue
        mask[max(v0, 0) : v1 + 1, max(u0, 0) : u1 + 1] = True
    return mask.ravel()


def lidar_mask(corners: np.ndarray, origin: np.ndarray, ray_azimuth: np.ndarray, margin: float) -> np.ndarray:
    """(R,) bool: beams (world azimuths ``ray_azimuth``) that may hit one of the boxes seen from ``origin``."""
    mask = np.zeros(ray_azimuth.shape[0], bool)
    for box in corners:
        rel = box[:, :2] - origin[:2]
        centre = np.arctan2(rel[:, 1].mean(), rel[:, 0].mean())
        spread = np.abs(np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - centre))))
        if np.min(np.hypot(rel[:, 0], rel[:, 1])) < 1e-3 or spread.max() > np.pi / 2:
            mask[:] = True  # the sensor is (nearly) above the box: keep every beam
            break
        mask |= np.abs(np.angle(np.exp(1j * (ray_azimuth - centre)))) <= spread.max() + margin
    return mask


def shadow_mask(points: np.ndarray, corners: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """(N,) bool: points that an agent may shade from the sun (within its height's shadow length of its box),
    looked up in a coarse grid of marked cells."""
    if len(corners) == 0 or points.shape[0] == 0:
        return np.zeros(points.shape[0], bool)
    tan_el = sun[2] / max(np.hypot(sun[0], sun[1]), 1e-6)
    reach = corners[:, :, 2].max(axis=1) / max(tan_el, 1e-3) + SHADOW_CELL
    lo = corners[:, :, :2].min(axis=1) - reach[:, None]
    hi = corners[:, :, :2].max(axis=1) + reach[:, None]
    origin = lo.min(axis=0)
    shape = np.ceil((hi.max(axis=0) - origin) / SHADOW_CELL).astype(int) + 1
    grid = np.zeros(shape, bool)
    for a, b in zip(np.floor((lo - origin) / SHADOW_CELL).astype(int), np.floor((hi - origin) / SHADOW_CELL).astype(int)):
        grid[a[0] : b[0] + 1, a[1] : b[1] + 1] = True
    inv = np.float32(1.0 / SHADOW_CELL)
    ix = np.floor((points[:, 0] - np.float32(origin[0])) * inv).astype(np.int32)
    iy = np.floor((points[:, 1] - np.float32(origin[1])) * inv).astype(np.int32)
    inside = (ix >= 0) & (ix < shape[0]) & (iy >= 0) & (iy < shape[1])
    flat = np.where(inside, ix * shape[1] + iy, 0)
    return grid.ravel()[flat] & inside
