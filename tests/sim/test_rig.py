import json

import numpy as np
import pytest

from gspr.sim.config import LidarConfig, RigConfig
from gspr.sim.rig import build_cameras, build_lidar


@pytest.fixture(scope="module")
def calib(nuscenes_frame_dir):
    return json.loads((nuscenes_frame_dir / "frame.json").read_text())


def test_cameras_match_the_real_nuscenes_rig(calib):
    cams = {c.name: c for c in build_cameras(RigConfig(width=160, height=90), 0.0)}  # 1/10 of nuScenes
    assert set(cams) == set(calib["cameras"])
    for name, real in calib["cameras"].items():
        ours = cams[name]
        R_real = np.array(real["cam2ego"])[:3, :3]
        angle = np.degrees(np.arccos(np.clip((np.trace(R_real.T @ ours.cam_to_ego[:3, :3]) - 1) / 2, -1, 1)))
        assert angle < 2.0, f"{name}: orientation off by {angle:.2f} deg"
        assert np.linalg.norm(np.array(real["cam2ego"])[:3, 3] - ours.cam_to_ego[:3, 3]) < 0.03, name
        K = np.array(real["cam2img"])
        scaled = np.array([[K[0, 0] / 10, 0, (K[0, 2] + 0.5) / 10 - 0.5], [0, K[1, 1] / 10, (K[1, 2] + 0.5) / 10 - 0.5],
                           [0, 0, 1]])
        assert np.allclose(ours.K, scaled, atol=0.1), name


def test_lidar_matches_the_real_mounting_and_beam_pattern(calib, nuscenes_frame_dir):
    lidar = build_lidar(LidarConfig())
    real = np.array(calib["lidar"]["lidar2ego"])
    assert np.allclose(lidar.lidar_to_ego[:3, 3], real[:3, 3], atol=0.03)
    assert np.allclose(lidar.lidar_to_ego[:3, :3], real[:3, :3], atol=0.03)
    pts = np.fromfile(nuscenes_frame_dir / "LIDAR_TOP.pcd.bin", dtype=np.float32).reshape(-1, 5)
    assert len(lidar.dirs_lidar) == len(pts), "one firing per stored point of a real sweep"
    el_real = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    el_ours = np.degrees(np.arcsin(lidar.dirs_lidar[:, 2]))
    for ring in (0, 15, 31):
        real_ring = np.median(el_real[(pts[:, 4] == ring) & (np.linalg.norm(pts[:, :3], axis=1) > 1.5)])
        assert abs(np.median(el_ours[lidar.ring == ring]) - real_ring) < 1.0, ring


def test_intrinsics_scale_with_resolution_and_rays_go_through_pixel_centres():
    small = {c.name: c for c in build_cameras(RigConfig(width=320, height=180), 0.25)}
    front = small["CAM_FRONT"]
    assert front.K[0, 0] == pytest.approx(1266.4 / 5, rel=1e-6)
    assert small["CAM_BACK"].K[0, 0] < 0.7 * front.K[0, 0], "the back camera is wider"
    # every pixel's ray, put back through K, lands on that pixel's centre
    R, t = front.cam_to_ego[:3, :3], front.cam_to_ego[:3, 3]
    pts = t + 7.0 * front.dirs_ego.astype(np.float64)
    pc = (pts - t) @ R
    uv = pc @ front.K.T
    uv = uv[:, :2] / uv[:, 2:]
    v, u = np.mgrid[0:180, 0:320]
    assert np.abs(uv - np.stack([u.ravel(), v.ravel()], 1)).max() < 1e-3
    assert front.vignette.max() == pytest.approx(1.0, abs=1e-3) and front.vignette.min() == pytest.approx(0.75, abs=1e-3)
