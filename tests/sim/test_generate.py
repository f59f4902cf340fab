"""``gspr sim`` end to end: byte-identical output for a seed, a readable dataset, revisits, clear errors."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gspr.data.dataset import Dataset
from gspr.sim.cli import app
from gspr.sim.generate import generate

from .conftest import sim_config

TINY = ["--town", "tiny", "--traversals", "2", "--frames", "3", "--width", "48", "--height", "27", "--quiet"]


def run_sim(*args: str, hash_seed: str = "0") -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "gspr.sim", *args], capture_output=True, text=True, timeout=300,
                          env=env)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "a"
    r = run_sim("--out", str(out), "--seed", "4", "--preview", *TINY, hash_seed="1")
    assert r.returncode == 0, r.stderr
    assert "traversal_01" in r.stdout and "within 9 m" in r.stdout
    return out


def test_same_command_gives_byte_identical_output(tiny_dataset, tmp_path):
    again = tmp_path / "b"
    r = run_sim("--out", str(again), "--seed", "4", "--preview", *TINY, hash_seed="12345")
    assert r.returncode == 0, r.stderr
    a, b = _tree(tiny_dataset), _tree(again)
    assert sorted(a) == sorted(b)
    assert len(a) == 2 + 2 * (1 + 3)  # dataset.json, preview.png, per traversal index.csv + 3 frames
    for name in a:
        assert a[name] == b[name], f"{name} differs between two runs"


def test_other_seed_gives_other_data(tiny_dataset, tmp_path):
    other = tmp_path / "c"
    assert CliRunner().invoke(app, ["--out", str(other), "--seed", "5", *TINY]).exit_code == 0
    assert (other / "traversal_00/frames/000000.msgpack").read_bytes() != (
        tiny_dataset / "traversal_00/frames/000000.msgpack").read_bytes()


def test_output_is_a_valid_dataset_with_ground_truth(tiny_dataset):
    ds = Dataset(tiny_dataset)
    assert list(ds.traversals) == ["traversal_00", "traversal_01"]
    assert ds.traversals["traversal_01"].meta["condition"] == "night"
    assert ds.meta["config"]["seed"] == 4
    for name, t in ds.traversals.items():
        assert len(t.records) == 3
        for r in t.records:
            err = np.linalg.norm(r.pose[:2, 3] - r.gt_pose[:2, 3])
            assert 0 < err < 5, "recorded pose is GNSS-like: near, not equal, to the truth"
        window = ds.window(name, 1)
        window.validate()
        f = window.current_frame
        assert [c.name for c in f.cameras][:2] == ["CAM_FRONT", "CAM_FRONT_RIGHT"]
        assert all(c.image.shape == (27, 48, 3) and c.labels.shape == (27, 48) and c.encoding == "jpeg"
                   for c in f.cameras)
        assert f.lidar.dtype == np.float32 and f.lidar.shape[1] == 4 and len(f.lidar) > 10_000
    assert (tiny_dataset / "preview.png").stat().st_size > 1000


def test_generated_traversals_revisit_the_first(tmp_path):
    cfg = sim_config(seed=3, traversals=3, frames=20, width=32, height=18, town="default", azimuth_steps=256)
    generate(cfg, tmp_path / "d", progress=False)
    ds = Dataset(tmp_path / "d")
    ref = ds.traversals["traversal_00"].gt_xy
    for name in ("traversal_01", "traversal_02"):
        xy = ds.traversals[name].gt_xy
        near = np.linalg.norm(xy[:, None] - ref[None], axis=2).min(axis=1) <= 9.0
        print(f"{name}: {near.mean():.0%} of frames have a traversal_00 frame within 9 m")
        assert near.mean() >= 0.7
        assert ds.traversals[name].meta["revisit_fraction"] == pytest.approx(near.mean(), abs=1e-4)
    assert ds.traversals["traversal_02"].meta["reversed"] is True


def test_refuses_to_mix_datasets_and_names_bad_options(tiny_dataset, tmp_path):
    runner = CliRunner()

    def run(*args: str):
        return runner.invoke(app, list(args))

    r = run("--out", str(tiny_dataset), "--seed", "4", *TINY)
    assert r.exit_code == 2 and "--overwrite" in r.stderr
    (tmp_path / "notes.txt").write_text("keep me")
    r = run("--out", str(tmp_path), "--overwrite", *TINY)
    assert r.exit_code == 2 and "holds no gspr dataset" in r.stderr
    assert (tmp_path / "notes.txt").exists()
    r = run("--out", str(tmp_path / "x"), "--town", "tiny", "--width", "8")
    assert r.exit_code == 2 and "--width" in r.stderr
    r = run("--out", str(tmp_path / "x"), "--town", "village")
    assert r.exit_code == 2 and "--town" in r.stderr
    r = run("--out", str(tmp_path / "x"), "--conditions", "day_clear,sunny")
    assert r.exit_code == 2 and "sunny" in r.stderr
    assert not (tmp_path / "x").exists()
