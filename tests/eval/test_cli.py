import json

import numpy as np
from typer.testing import CliRunner

from gspr.eval.cli import app
from gspr.eval.splits import Split


def write_frames(path):
    lines = ["id,traversal,index,x,y,timestamp"]
    for t, (name, y, t0) in enumerate((("day1", 0.0, 0.0), ("day2", 1.0, 1000.0))):
        for i in range(200):
            lines.append(f"{t * 1000 + i},{name},{i},{i * 1.0},{y},{t0 + i}")
    path.write_text("\n".join(lines) + "\n")


def place_descriptor(xy, rng, noise):
    """A descriptor that varies smoothly with position (random Fourier features), plus noise."""
    freqs = np.random.default_rng(42).normal(0, 0.05, (2, 32))
    phase = xy @ freqs
    d = np.concatenate([np.cos(phase), np.sin(phase)], axis=1) + rng.normal(0, noise, (len(xy), 64))
    return d.astype(np.float32)


def test_split_then_score(tmp_path):
    runner = CliRunner()
    frames = tmp_path / "frames.csv"
    write_frames(frames)
    split_path = tmp_path / "split.npz"
    res = runner.invoke(app, ["split", str(frames), "--out", str(split_path), "--time-cutoff", "500", "--name", "toy"])
    assert res.exit_code == 0, res.output
    split = Split.load_npz(split_path)
    # database: day1 x = 1..198 every 4 m (50 frames); queries: day2 x = 1..198 thinned at 9 m (every 10 m, 20)
    assert split.num_database == 50 and split.num_queries == 20
    rng = np.random.default_rng(0)
    np.save(tmp_path / "db.npy", place_descriptor(split.database_xy, rng, 0.01))
    np.save(tmp_path / "q.npy", place_descriptor(split.query_xy, rng, 0.01))
    np.save(tmp_path / "rand_db.npy", rng.normal(size=(50, 64)).astype(np.float32))
    np.save(tmp_path / "rand_q.npy", rng.normal(size=(20, 64)).astype(np.float32))
    out = tmp_path / "report"
    res = runner.invoke(
        app,
        ["score", str(split_path), "--out", str(out), "--method", f"fourier={tmp_path / 'db.npy'},{tmp_path / 'q.npy'}",
         "--method", f"random={tmp_path / 'rand_db.npy'},{tmp_path / 'rand_q.npy'}"],
    )
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    by_name = {m["name"]: m for m in report["methods"]}
    assert by_name["fourier"]["recall"]["9"]["1"] == 100.0
    assert by_name["random"]["recall"]["9"]["1"] < 50.0
    assert "| fourier | 100.00 |" in (out / "table.md").read_text()


def test_score_rejects_misaligned_descriptors(tmp_path):
    runner = CliRunner()
    frames = tmp_path / "frames.csv"
    write_frames(frames)
    runner.invoke(app, ["split", str(frames), "--out", str(tmp_path / "s.json"), "--time-cutoff", "500"])
    np.save(tmp_path / "db.npy", np.zeros((3, 8), np.float32))
    res = runner.invoke(app, ["score", str(tmp_path / "s.json"), "--out", str(tmp_path / "r"), "--method", f"x={tmp_path / 'db.npy'},{tmp_path / 'db.npy'}"])
    assert res.exit_code != 0 and "database descriptors" in res.output
