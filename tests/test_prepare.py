"""``gspr prepare``: a resumable scene cache per pipeline, the MGS ablation switches, and clear refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gspr.cli import app
from gspr.gdg.cache import SceneCache
from gspr.gdg.config import VoxelConfig
from gspr.gdg.identity import fingerprint
from gspr.pipeline import MGS_STRATEGIES, PRESETS, without_strategies


@pytest.fixture(scope="module")
def town(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("prepare") / "town"
    cmd = [sys.executable, "-m", "gspr.sim", "--out", str(out), "--seed", "3", "--town", "tiny", "--traversals", "1",
           "--frames", "4", "--width", "64", "--height", "36", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr
    return out


def prepare(*args: str):
    return CliRunner().invoke(app, ["prepare", *args], env={"COLUMNS": "200"})


def test_without_names_the_pipeline_and_switches_the_strategies():
    base = PRESETS["fast-cpu"]
    off = without_strategies(base, ("static-mask", "dome"))
    assert off.name == "fast-cpu-no-dome-no-static-mask"  # canonical order: one set of switches, one name
    assert (off.prior.dome, off.prior.lidar_init, off.masks.static_mask, off.masks.dynamic_mask) == (
        False, True, False, True)
    every = without_strategies(base, MGS_STRATEGIES)
    assert not (every.prior.dome or every.prior.lidar_init or every.masks.static_mask or every.masks.dynamic_mask)
    assert without_strategies(base, ()) is base
    with pytest.raises(ValueError, match="without: unknown MGS strategy \\['sky'\\]"):
        without_strategies(base, ("sky",))


def test_prepare_caches_each_pipeline_apart_and_refuses_to_mix(town, tmp_path):
    plain, no_init = tmp_path / "plain", tmp_path / "no-init"
    r = prepare("--data", str(town), "--cache", str(plain), "--preset", "lidar-only", "--workers", "1")
    assert r.exit_code == 0, r.output
    r = prepare("--data", str(town), "--cache", str(no_init), "--preset", "lidar-only", "--workers", "1",
                "--without", "lidar-init")
    assert r.exit_code == 0, r.output
    marker = json.loads((no_init / "pipeline.json").read_text())
    assert marker["name"] == "lidar-only-no-lidar-init" and marker["window_size"] == 3
    expected = without_strategies(PRESETS["lidar-only"], ("lidar-init",)).record(3)
    assert SceneCache.open(no_init).pipeline == replace(expected, voxel_sha256=fingerprint(VoxelConfig()))
    a, b = SceneCache.open(plain), SceneCache.open(no_init)
    assert len(a) == len(b) == 2  # 4 frames, windows of 3 centred on frames 1 and 2
    key = a.entries()[0].key
    # random Gaussians instead of the LiDAR points (the lidar-only preset has no dome to switch off)
    assert not np.array_equal(a.load(key), b.load(key))
    # a second run over the same cache computes nothing; another pipeline into it is refused, nothing written
    again = prepare("--data", str(town), "--cache", str(no_init), "--preset", "lidar-only", "--without", "lidar-init")
    assert again.exit_code == 0 and "2 cached before, 0 computed" in again.output, again.output
    mixed = prepare("--data", str(town), "--cache", str(no_init), "--preset", "lidar-only")
    assert mixed.exit_code == 2 and "holds scenes of pipeline 'lidar-only-no-lidar-init'" in mixed.output, mixed.output
    bad = prepare("--data", str(town), "--cache", str(tmp_path / "x"), "--without", "sky")
    assert bad.exit_code == 2 and "--without" in bad.output and "sky" in bad.output, bad.output
