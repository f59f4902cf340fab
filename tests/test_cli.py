from __future__ import annotations

import os
import subprocess
import sys


def run_gspr(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200"}  # rich shortens table cells to the terminal width
    return subprocess.run([sys.executable, "-m", "gspr.cli", *args], capture_output=True, text=True, timeout=120, env=env)


def test_info_on_the_real_frame(nuscenes_frame_dir):
    out = run_gspr("info", str(nuscenes_frame_dir))
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "nuscenes-frame" in text
    for cam in ("CAM_FRONT", "CAM_BACK_RIGHT"):
        assert cam in text
    assert "1600 x 900" in text
    assert "34688 points" in text
    assert "boxes (current frame): 69" in text
    assert "pedestrian" in text and "barrier" in text


def test_info_rejects_unknown_directory(tmp_path):
    out = run_gspr("info", str(tmp_path))
    assert out.returncode != 0
    assert "not a recognised dataset" in (out.stdout + out.stderr)
