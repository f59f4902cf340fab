"""Small real recordings for ingest tests, assembled under a temporary directory from ``../shared/data``
(links to the published files, never copies of their data into the repository)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} is not available")
    return path


def lidar_sequence(out: Path, scene: str = "scene-0001", frames: int = 5) -> Path:
    """The first ``frames`` keyframes of a real nuScenes drive in the LiDAR-sequence layout."""
    src = _need(SHARED / "real_nuscenes_lidar" / scene)
    out.mkdir(parents=True)
    for sub in ("velodyne", "labels", "boundingbox"):
        (out / sub).mkdir()
        for f in sorted((src / sub).iterdir())[:frames]:
            (out / sub / f.name).symlink_to(f)
    lines = (src / "poses.txt").read_text().splitlines()[:frames]
    (out / "poses.txt").write_text("\n".join(lines) + "\n")
    for extrinsic in (src / "lidar_to_ego.txt", src.parent / "lidar_to_ego.txt"):
        if extrinsic.is_file():
            (out / "lidar_to_ego.txt").symlink_to(extrinsic)
            break
    return out


def kitti_sequence(out: Path) -> Path:
    """KITTI odometry sequence 07's first four HDL-64 scans with its calibration, poses and times."""
    scans = _need(SHARED / "real_kitti_seq07_start" / "velodyne")
    meta = _need(SHARED / "kitti_odometry_meta")
    out.mkdir(parents=True)
    (out / "velodyne").mkdir()
    names = sorted(p.name for p in scans.iterdir())
    for name in names:
        (out / "velodyne" / name).symlink_to(scans / name)
    (out / "calib.txt").symlink_to(meta / "calib" / "seq04-12_calib.txt")
    n = len(names)
    (out / "poses.txt").write_text("\n".join((meta / "poses" / "07.txt").read_text().splitlines()[:n]) + "\n")
    (out / "times.txt").write_text("\n".join((meta / "times" / "07.txt").read_text().splitlines()[:n]) + "\n")
    return out
