"""How the MGS fit changes with the weather and light: per condition of a dataset's traversals, the mean DC
colour, opacity and scale of its cached scenes' voxel rows, fitted (pipeline preset ``fast-cpu``) beside the
LiDAR prior alone (preset ``lidar-only``, whose colours come from the images and whose opacity and scale are the
initial values). With ``--model``, a probe of whether the descriptor is sensitive to the opacity shift found:
the split's queries are ranked as fitted and again with each query cloud's opacity moved to the database's mean.

    PYTHONPATH=. python bench/scene_conditions.py --data data/val-s7 --fitted cache/val-s7/fast-cpu \
        --prior cache/val-s7/lidar-only [--model gspr/models/gspr-fast-cpu.pt \
        --split runs/light/val-s7/NAME/split.json] --json out/conditions.json

Rows are read from the caches ``gspr eval run`` / ``gspr prepare`` filled (``--data`` may repeat, e.g. every training
town with ``--fitted cache/train-fast-cpu --prior cache/train-lidar-only``); each preset's means are over the
windows its cache holds. Run it on validation data when a result is
to steer a choice: the held-out towns are for the final figures only.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from bench._machine import command, machine, write_report
from gspr.data.dataset import Dataset
from gspr.gdg.cache import SceneCache
from gspr.gdg.config import FEATURE_GROUPS
from gspr.gdg.photometric import DC_COLUMNS
from gspr.mgs.raster.sh import SH_C0
from gspr.prepare import cache_key

RADIUS_M = 9.0
OPACITY = FEATURE_GROUPS["opacity"][0]
SCALE = slice(*FEATURE_GROUPS["scale"])


def conditions(ds: Dataset) -> dict[str, str]:
    """traversal -> its condition, with ``-reversed`` for drives the other way round."""
    return {name: t.meta.get("condition", "unknown") + ("-reversed" if t.meta.get("reversed") else "")
            for name, t in ds.traversals.items()}


def condition_stats(datasets: list[Dataset], cache_dir: Path) -> dict[str, dict]:
    """condition -> windows and the mean over its windows of each window's mean colour (display units, 0-1),
    opacity logit and log-scale."""
    cache = SceneCache.open(cache_dir)
    by_condition = {ds.name: conditions(ds) for ds in datasets}
    values: dict[str, list] = defaultdict(list)
    for entry in cache.entries():
        dataset, traversal = entry.key.split(".", 1)[0], entry.traversal.rsplit("/", 1)[-1]
        condition = by_condition.get(dataset, {}).get(traversal)
        if condition is None:
            continue
        rows = cache.load(entry.key).astype(np.float64)
        colour = 0.5 + SH_C0 * rows[:, DC_COLUMNS]
        values[condition].append([colour.mean(), rows[:, OPACITY].mean(), rows[:, SCALE].mean()])
    return {c: {"windows": len(v), **dict(zip(("colour", "opacity_logit", "log_scale"), np.mean(v, 0).tolist(),
                                              strict=True))}
            for c, v in sorted(values.items())}


def opacity_probe(ds: Dataset, cache_dir: Path, model_path: Path, split_path: Path) -> dict:
    """Top-1 hits per query condition with the rows as fitted and with each query's opacity column offset so
    that its mean is the database's."""
    from gspr.eval.metrics import search_topk
    from gspr.eval.run import frame_table
    from gspr.gdg.checkpoint import load_model

    model = load_model(model_path)
    cache = SceneCache.open(cache_dir)
    table, refs = frame_table(ds)
    split = json.loads(split_path.read_text())
    db_ids, q_ids = split["database_ids"], split["query_ids"]

    def rows(ids: list[int]) -> np.ndarray:
        return np.stack([cache.load(cache_key(ds.name, *refs[i]))[: model.config.input_rows] for i in ids])

    def describe(r: np.ndarray) -> np.ndarray:
        return np.concatenate([model.describe(r[s:s + 8]) for s in range(0, len(r), 8)])

    db_rows, q_rows = rows(db_ids), rows(q_ids)
    db = describe(db_rows)
    shifted = q_rows.copy()
    shifted[:, :, OPACITY] += db_rows[:, :, OPACITY].mean() - q_rows[:, :, OPACITY].mean(axis=1, keepdims=True)
    by_condition = conditions(ds)
    q_cond = [by_condition[refs[i][0]] for i in q_ids]
    db_xy, q_xy = table.xy[db_ids], table.xy[q_ids]
    out = {}
    for name, q in (("as fitted", q_rows), ("query opacity moved to the database mean", shifted)):
        ranked, _ = search_topk(db, describe(q), 1)
        hit = np.linalg.norm(db_xy[ranked[:, 0]] - q_xy, axis=1) <= RADIUS_M
        out[name] = {c: f"{int(hit[[k == c for k in q_cond]].sum())}/{q_cond.count(c)}" for c in sorted(set(q_cond))}
        out[name]["all"] = f"{int(hit.sum())}/{len(hit)}"
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, action="append", required=True, help="a gspr dataset (repeatable)")
    parser.add_argument("--fitted", type=Path, required=True, help="scene cache of the fast-cpu preset")
    parser.add_argument("--prior", type=Path, help="scene cache of the lidar-only preset")
    parser.add_argument("--model", type=Path, help="run the opacity probe with this model (needs --split and one --data)")
    parser.add_argument("--split", type=Path, help="split.json of a gspr eval run report on --data")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if (args.model is None) != (args.split is None) or (args.model and len(args.data) != 1):
        sys.exit("--model and --split go together, with one --data")
    datasets = [Dataset(d) for d in args.data]
    report = {"command": command(), "machine": machine(), "data": [str(d) for d in args.data], "presets": {}}
    for preset, cache_dir in (("fast-cpu", args.fitted), ("lidar-only", args.prior)):
        if cache_dir is None:
            continue
        report["presets"][preset] = stats = condition_stats(datasets, cache_dir)
        print(f"{preset}: condition, windows, mean colour, opacity logit, log-scale")
        for c, s in stats.items():
            print(f"  {c:22s} {s['windows']:4d}  {s['colour']:.3f}  {s['opacity_logit']:+.3f}  {s['log_scale']:+.3f}")
    if args.model:
        report["opacity_probe"] = probe = opacity_probe(datasets[0], args.fitted, args.model, args.split)
        for name, hits in probe.items():
            print(f"top-1 hits, {name}: {hits}")
    write_report(args.json, report)


if __name__ == "__main__":
    main()
