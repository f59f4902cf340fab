"""The sensor rig: six pinhole cameras and a spinning LiDAR, with their rays in the ego frame.

Ray directions are fixed on the vehicle, so they are computed once; a frame only rotates them by the ego pose.
Cameras follow OpenCV (x right, y down, z forward) and pixel centres sit at integer pixel coordinates, so
projecting a point with K and rounding gives the pixel whose ray passes through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.sim.config import CameraSpec, LidarConfig, RigConfig

#: camera axes (x right, y down, z forward) expressed in the ego frame (x forward, y left, z up), looking ahead.
CAMERA_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


@dataclass
class CameraModel:
    name: str
    K: np.ndarray  # (3, 3) at the rendered resolution
    cam_to_ego: np.ndarray  # (4, 4)
    width: int
    height: int
    dirs_ego: np.ndarray  # (H*W, 3) float32 unit ray directions, row-major over pixels
    vignette: np.ndarray  # (H, W) float32 relative brightness


@dataclass
class LidarModel:
    lidar_to_ego: np.ndarray  # (4, 4)
    dirs_lidar: np.ndarray  # (A*B, 3) float64 unit directions, firing order (azimuth-major)
    ring: np.ndarray  # (A*B,) beam index, 0 = lowest
    azimuth_step: float  # rad
    name: str = "hdl32e"  # the LidarConfig it was built from


def camera_from_spec(spec: CameraSpec, rig: RigConfig, vignetting: float) -> CameraModel:
    sx, sy = rig.width / rig.calib_width, rig.height / rig.calib_height
    K = np.array([[spec.fx * sx, 0.0, (spec.cx + 0.5) * sx - 0.5],
                  [0.0, spec.fx * sy, (spec.cy + 0.5) * sy - 0.5],
                  [0.0, 0.0, 1.0]])
    R = rot_z(np.radians(spec.yaw_deg)) @ rot_y(np.radians(spec.pitch_deg)) @ CAMERA_BASE
    cam_to_ego = transform(R, np.asarray(spec.position, dtype=np.float64))
    v, u = np.mgrid[0 : rig.height, 0 : rig.width]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1).astype(np.float64)
    d_cam = pix @ np.linalg.inv(K).T
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    cos_off = d_cam[:, 2].reshape(rig.height, rig.width)  # cosine to the optical axis
    corner = cos_off.min()
    vignette = 1.0 - vignetting * (1.0 - cos_off**4) / max(1.0 - corner**4, 1e-6)
    return CameraModel(spec.name, K, cam_to_ego, rig.width, rig.height, (d_cam @ R.T).astype(np.float32),
                       vignette.astype(np.float32))


def build_cameras(rig: RigConfig, vignetting: float) -> list[CameraModel]:
    rig.validate()
    return [camera_from_spec(s, rig, vignetting) for s in rig.cameras]


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def lidar_mount(cfg: LidarConfig) -> np.ndarray:
    """lidar -> ego (4 x 4): the sensor's yaw on the vehicle, then its pitch (nose-down positive) and roll."""
    R = rot_z(np.radians(cfg.yaw_deg))
    if cfg.pitch_deg or cfg.roll_deg:
        R = rot_y(np.radians(cfg.pitch_deg)) @ rot_x(np.radians(cfg.roll_deg)) @ R
    return transform(R, np.asarray(cfg.position, dtype=np.float64))


def build_lidar(cfg: LidarConfig) -> LidarModel:
    cfg.validate()
    elev = np.radians(np.asarray(cfg.elevations(), dtype=np.float64))
    step = 2 * np.pi / cfg.azimuth_steps
    az = np.arange(cfg.azimuth_steps) * step
    a, e = np.meshgrid(az, elev, indexing="ij")  # azimuth-major: all beams of one firing together
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    ring = np.broadcast_to(np.arange(cfg.beams), a.shape).reshape(-1)
    return LidarModel(lidar_mount(cfg), dirs, ring.copy(), step, cfg.name)


def lidar_directions(lidar: LidarModel, phase: float) -> np.ndarray:
    """Directions of one sweep whose firing azimuths start at ``phase`` (rad, a fraction of a step)."""
    if phase == 0.0:
        return lidar.dirs_lidar
    c, s = np.cos(phase), np.sin(phase)
    d = lidar.dirs_lidar
    return np.stack([d[:, 0] * c - d[:, 1] * s, d[:, 0] * s + d[:, 1] * c, d[:, 2]], axis=1)
