"""``gspr --help`` stays quick because the CLI imports its heavy libraries only inside the commands; and the
sub-CLIs run as modules (``python -m gspr.mgs.cli ...``) with every command registered."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

HEAVY = ("torch", "scipy", "matplotlib", "cv2", "open3d", "sklearn")


def test_importing_the_cli_loads_no_heavy_library():
    code = ("import sys, json, gspr.cli; "
            f"print(json.dumps(sorted(m for m in {list(HEAVY)!r} if m in sys.modules)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []


def test_help_lists_the_commands():
    r = subprocess.run([sys.executable, "-m", "gspr.cli", "--help"], capture_output=True, text=True, timeout=120,
                       env={"COLUMNS": "200", "PATH": ""})
    assert r.returncode == 0, r.stderr
    for command in ("ingest", "export", "describe", "serve", "mgs", "gdg"):
        assert command in r.stdout


def test_mgs_cli_runs_as_a_module(tmp_path):
    from gspr.mgs.ply import write_ply
    from gspr.mgs.scene import GaussianScene

    rows = np.zeros((3, 59), dtype=np.float32)
    rows[:, :3] = [[0, 0, 0], [1, 2, 3], [-1, 0, 2]]
    path = tmp_path / "s.ply"
    write_ply(path, GaussianScene.from_rows(rows))
    r = subprocess.run([sys.executable, "-m", "gspr.mgs.cli", "ply-info", str(path)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "3 Gaussians" in r.stdout
