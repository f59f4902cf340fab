"""``gspr eval run --verify`` on two tiny simulated towns (one mapped, one not) and the calibration rule."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gspr.eval.run import EvalRunConfig, evaluate_dataset
from gspr.eval.verify import VerifyEvalConfig, calibrate_thresholds, database_nearby
from gspr.pipeline import DEFAULT_MODELS
from gspr.verify import VerifyThresholds


def _town(out, seed: int, frames: int):
    cmd = [sys.executable, "-m", "gspr.sim", "--out", str(out), "--seed", str(seed), "--town", "small",
           "--traversals", "2", "--frames", str(frames), "--width", "96", "--height", "54",
           "--conditions", "day_clear,night", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


def test_calibration_rule():
    unmapped = [0.1, 0.2, 0.3, 0.35, 0.4]
    mapped = [(0.9, True), (0.8, True), (0.6, False), (0.7, True), (0.45, False), (0.2, False)]
    t = calibrate_thresholds(mapped, unmapped, VerifyThresholds(), "test")
    assert t.unknown_fitness == pytest.approx(0.405, abs=1e-3)  # 97.5th percentile (0.395) + 0.01
    assert t.confident_fitness == 0.7  # the lowest fitness above which every top-1 is right
    assert t.source == "test" and t.max_rmse_m == VerifyThresholds().max_rmse_m


@pytest.mark.slow
def test_verify_reports_recall_pose_error_and_unknown_rate(tmp_path):
    mapped = _town(tmp_path / "mapped", 11, 14)
    unmapped = _town(tmp_path / "unmapped", 23, 10)
    verify = VerifyEvalConfig(calibrate=True, unmapped=(unmapped, tmp_path / "cache-unmapped"))
    config = EvalRunConfig(methods=("lidar-only",), models={"lidar-only": DEFAULT_MODELS["lidar-only"]},
                           workers=1, verify=verify)
    run = evaluate_dataset(mapped, tmp_path / "report", tmp_path / "cache", config, "pytest")
    report = json.loads((tmp_path / "report" / "verify.json").read_text())
    print(json.dumps({k: report[k] for k in ("recall_before", "recall_after", "pose_error_true_map",
                                             "matches_mapped", "matches_unmapped")}))
    assert report["queries"] == run.split.num_queries >= 3 and report["unmapped_queries"] >= 2
    # re-ranking keeps the set; the neighbour search can only add right places
    assert report["recall_after"]["AR@10"] >= report["recall_before"]["AR@10"] - 1e-9
    per_query = report["per_query"]
    assert len(per_query) == report["queries"]
    assert sum(q["match"] == "unknown" for q in per_query) == report["matches_mapped"]["unknown"]
    assert 100 * sum(q["top_distance_m"] <= 9.0 for q in per_query) / len(per_query) == pytest.approx(
        report["recall_after"]["AR@1"])
    assert report["recall_after"]["AR@1"] >= report["recall_before"]["AR@1"] - 1e-9
    pe = report["pose_error_true_map"]
    assert pe["count"] >= 1 and pe["translation_m"]["median"] < 0.3 and pe["yaw_deg"]["median"] < 1.0
    calibrated = json.loads((tmp_path / "report" / "verify_thresholds.json").read_text())
    assert 0 < calibrated["unknown_fitness"] <= calibrated["confident_fitness"]
    assert "verified" in (tmp_path / "report" / "verify.md").read_text()


def test_verify_needs_a_learned_first_method():
    with pytest.raises(ValueError, match="verify: the first method must be a learned one"):
        EvalRunConfig(methods=("scancontext",), verify=VerifyEvalConfig())


def test_database_nearby_finds_rows_within_the_radius_under_their_place_ids():
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, 5.0, 20.0]
    desc = np.eye(3, 4, dtype=np.float32)
    query = np.zeros(4, np.float32)
    rows = database_nearby([None] * 3, poses, desc, query)(np.array([1.0, 0.0]), 6.0)
    assert [c.place_id for c in rows] == [0, 1] and [c.distance for c in rows] == [1.0, 1.0]
    named = database_nearby([None] * 3, poses, desc, query, place_ids=np.array([7, 8, 9]))(np.array([19.0, 0.0]), 2.0)
    assert [c.place_id for c in named] == [9]
