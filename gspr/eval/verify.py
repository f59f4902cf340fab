"""``gspr eval run --verify``: geometric verification of a method's top-k, scored against ground truth.

For every query of the split the method's top-k database windows are registered (gspr.verify) and re-ranked.
Reported: AR@1/5/10 before and after, the pose error of the top-1 verified hit (median and 95th percentile of
translation and yaw) for hits within the true-match radius, precision and recall of ``confident``, and how
often queries from a town that is not in the map (``--unmapped-data``) are answered ``unknown``.

The query's estimated global pose is the database window's pose composed with the registration. Two figures:
with the database's true poses (a map built from a good trajectory: the registration's own error) and with its
recorded, GNSS-like poses (what a map of recorded poses would answer).

Calibration (``--calibrate``, on validation data only) follows a rule fixed before any held-out town is scored:
``unknown_fitness`` is the 97.5th percentile of the unmapped queries' best fitness plus 0.01 (so >= 97.5 % of
them fall below); ``confident_fitness`` is the lowest fitness (not below ``unknown_fitness``) above which the
mapped queries' top-1 is right for >= 99 % of them; the other thresholds keep their defaults.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gspr.data.dataset import Dataset
from gspr.data.window import SensorWindow
from gspr.verify import (
    Candidate,
    GeometryConfig,
    LocalMap,
    Nearby,
    VerifyConfig,
    VerifyThresholds,
    extract_geometry,
    verify,
)
from gspr.verify.verify import Verification, relative_pose_error


@dataclass(frozen=True)
class VerifyEvalConfig:
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    radius_m: float = 9.0
    ns: tuple[int, ...] = (1, 5, 10)
    #: thresholds file (verify_thresholds.json of a calibration run); None: VerifyConfig's
    thresholds: Path | None = None
    #: write calibrated thresholds (validation data only)
    calibrate: bool = False
    #: queries of an unmapped town: (dataset, its MGS cache root)
    unmapped: tuple[Path, Path] | None = None


@dataclass
class QueryOutcome:
    mapped: bool
    verification: Verification
    before_rows: list[int]  # descriptor ranking (database rows)
    after_rows: list[int]  # re-ranked


def geometry_of(ds: Dataset, ref: tuple[str, int], config: GeometryConfig) -> LocalMap:
    frame = ds.load_frame(*ref)
    return extract_geometry(SensorWindow([frame], 0, "global"), config)


def database_nearby(db_maps: list[LocalMap], db_poses: np.ndarray, db_desc: np.ndarray,
                    query_desc: np.ndarray, place_ids: np.ndarray | None = None) -> Nearby:
    """The neighbour search's lookup over the database arrays, with each place's descriptor distance to this
    query; place ids are ``place_ids[row]`` (default: the rows themselves)."""
    db_xy = db_poses[:, :2, 3]
    ids = np.arange(len(db_maps)) if place_ids is None else np.asarray(place_ids)

    def nearby(xy: np.ndarray, radius_m: float) -> list[Candidate]:
        rows = np.flatnonzero(np.linalg.norm(db_xy - xy, axis=1) <= radius_m)
        return [Candidate(int(ids[r]), float(((db_desc[r] - query_desc) ** 2).sum()), db_poses[r], db_maps[r])
                for r in rows]
    return nearby


def verify_queries(query_maps: list[LocalMap], ranked: np.ndarray, dist: np.ndarray, db_maps: list[LocalMap],
                   db_poses: np.ndarray, config: VerifyConfig, desc: str, query_desc: np.ndarray | None = None,
                   db_desc: np.ndarray | None = None) -> list[Verification]:
    """Verification of each query's ranked database rows; with descriptors given, with the neighbour search."""
    out = []
    queries = tqdm(list(zip(query_maps, ranked, dist, strict=True)), desc=desc, unit="query")
    for i, (q, rows, d) in enumerate(queries):
        cands = [Candidate(int(r), float(x), db_poses[r], db_maps[r]) for r, x in zip(rows, d, strict=True) if r >= 0]
        nearby = None if query_desc is None or db_desc is None else database_nearby(db_maps, db_poses, db_desc,
                                                                                  query_desc[i])
        out.append(verify(q, cands[: config.top_k], config, nearby))
    return out


def _recall(rows: list[list[int]], query_xy: np.ndarray, db_xy: np.ndarray, ns, radius: float) -> dict[str, float]:
    out = {}
    for n in ns:
        hit = [np.any(np.linalg.norm(db_xy[r[:n]] - q, axis=1) <= radius) if r else False
               for r, q in zip(rows, query_xy, strict=True)]
        out[f"AR@{n}"] = 100.0 * float(np.mean(hit)) if hit else 0.0
    return out


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None}
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}


def calibrate_thresholds(mapped_best: list[tuple[float, bool]], unmapped_best: list[float],
                         base: VerifyThresholds, source: str) -> VerifyThresholds:
    """The module docstring's rule: mapped_best holds (best fitness, top-1 right) per mapped query."""
    unknown = float(np.percentile(unmapped_best, 97.5)) + 0.01 if unmapped_best else base.unknown_fitness
    confident = max(unknown, base.confident_fitness if not mapped_best else 1.01)
    for t in sorted({round(f, 3) for f, _ in mapped_best}):
        if t < unknown:
            continue
        above = [ok for f, ok in mapped_best if f >= t]
        if above and np.mean(above) >= 0.99:
            confident = t
            break
    return VerifyThresholds(unknown_fitness=round(unknown, 3), confident_fitness=round(confident, 3),
                            max_rmse_m=base.max_rmse_m, min_constraint=base.min_constraint,
                            min_margin=base.min_margin, agree_m=base.agree_m, source=source)


def summarise(outcomes: list[QueryOutcome], query_xy: np.ndarray, query_gt: np.ndarray, db_xy: np.ndarray,
              db_gt: np.ndarray, db_recorded: np.ndarray, config: VerifyEvalConfig) -> dict:
    mapped = [o for o in outcomes if o.mapped]
    before = _recall([o.before_rows for o in mapped], query_xy, db_xy, config.ns, config.radius_m)
    after = _recall([o.after_rows for o in mapped], query_xy, db_xy, config.ns, config.radius_m)
    t_true, y_true, t_rec, y_rec = [], [], [], []
    confident_right = confident_wrong = right_top1 = 0
    for o, qxy, qgt in zip(mapped, query_xy, query_gt, strict=True):
        top = o.verification.hits[0] if o.verification.hits else None
        right = bool(o.after_rows) and float(np.linalg.norm(db_xy[o.after_rows[0]] - qxy)) <= config.radius_m
        right_top1 += right
        if o.verification.match == "confident":
            confident_right += right
            confident_wrong += not right
        if top is not None and top.verified and right:
            rel = top.registration.transform
            te, ye = relative_pose_error(db_gt[top.place_id] @ rel, qgt)
            t_true.append(te)
            y_true.append(ye)
            te, ye = relative_pose_error(db_recorded[top.place_id] @ rel, qgt)
            t_rec.append(te)
            y_rec.append(ye)
    n_conf = confident_right + confident_wrong
    unmapped = [o for o in outcomes if not o.mapped]
    per_query = []
    for o, qxy in zip(mapped, query_xy, strict=True):
        top = o.verification.hits[0] if o.verification.hits else None
        per_query.append({
            "match": o.verification.match, "reason": o.verification.reason,
            "top_fitness": None if top is None or not top.verified else round(top.fitness, 4),
            "top_distance_m": (None if not o.after_rows
                               else round(float(np.linalg.norm(db_xy[o.after_rows[0]] - qxy)), 2)),
            "top_from_neighbour_search": top is not None and top.neighbour_of is not None})
    return {
        "queries": len(mapped), "unmapped_queries": len(unmapped),
        "recall_before": before, "recall_after": after,
        "pose_error_true_map": {"translation_m": _percentiles(t_true), "yaw_deg": _percentiles(y_true),
                                "count": len(t_true)},
        "pose_error_recorded_map": {"translation_m": _percentiles(t_rec), "yaw_deg": _percentiles(y_rec)},
        "confident": {"count": n_conf, "precision": confident_right / n_conf if n_conf else None,
                      "recall": confident_right / right_top1 if right_top1 else None},
        "matches_mapped": {m: sum(o.verification.match == m for o in mapped)
                           for m in ("confident", "ambiguous", "unknown")},
        "matches_unmapped": {m: sum(o.verification.match == m for o in unmapped)
                             for m in ("confident", "ambiguous", "unknown")},
        "mapped_answered_unknown": (sum(o.verification.match == "unknown" for o in mapped) / len(mapped)
                                    if mapped else None),
        "unmapped_answered_unknown": (sum(o.verification.match == "unknown" for o in unmapped) / len(unmapped)
                                      if unmapped else None),
        #: each mapped query's verdict and top hit (distance to the query's true position)
        "per_query": per_query,
    }


def markdown(summary: dict, method: str, thresholds: VerifyThresholds) -> str:
    rb, ra = summary["recall_before"], summary["recall_after"]
    cols = list(rb)
    lines = [f"| {method} | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols),
             "| descriptor only | " + " | ".join(f"{rb[c]:.1f}" for c in cols) + " |",
             "| verified | " + " | ".join(f"{ra[c]:.1f}" for c in cols) + " |", ""]

    def fmt(v):
        return "n/a" if v is None else f"{v:.3f}"

    for key, label in (("pose_error_true_map", "true database poses"),
                       ("pose_error_recorded_map", "recorded database poses")):
        pe = summary[key]
        lines.append(f"- pose error, {label}: translation median {fmt(pe['translation_m']['median'])} m, "
                     f"p95 {fmt(pe['translation_m']['p95'])} m; yaw median {fmt(pe['yaw_deg']['median'])} deg, "
                     f"p95 {fmt(pe['yaw_deg']['p95'])} deg")
    c = summary["confident"]
    lines.append(f"- confident: {c['count']} answers, precision {fmt(c['precision'])}, recall {fmt(c['recall'])}")
    lines.append(f"- mapped queries {summary['queries']}: {summary['matches_mapped']}; answered unknown "
                 f"{fmt(summary['mapped_answered_unknown'])}")
    lines.append(f"- unmapped queries {summary['unmapped_queries']}: {summary['matches_unmapped']}; answered "
                 f"unknown {fmt(summary['unmapped_answered_unknown'])}")
    lines.append(f"- thresholds: {thresholds.to_dict()}")
    return "\n".join(lines) + "\n"


def write_verify_report(out: Path, summary: dict, text: str, thresholds: VerifyThresholds,
                        calibrated: VerifyThresholds | None, seconds: dict[str, float]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    payload = {**summary, "thresholds": thresholds.to_dict(), "seconds": seconds}
    if calibrated is not None:
        payload["calibrated"] = calibrated.to_dict()
        (out / "verify_thresholds.json").write_text(json.dumps(calibrated.to_dict(), indent=1) + "\n")
    (out / "verify.json").write_text(json.dumps(payload, indent=1) + "\n")
    (out / "verify.md").write_text(text)


def load_thresholds(path: Path | None, default: VerifyThresholds) -> VerifyThresholds:
    if path is None:
        return default
    return VerifyThresholds.from_dict(json.loads(Path(path).read_text()))


def timed(fn, *args):
    t = time.perf_counter()
    return fn(*args), time.perf_counter() - t


__all__ = ["QueryOutcome", "VerifyEvalConfig", "calibrate_thresholds", "database_nearby", "geometry_of",
           "load_thresholds", "markdown", "summarise", "verify_queries", "write_verify_report"]
