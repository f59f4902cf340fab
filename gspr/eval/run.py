"""Stage: evaluate methods on a gspr dataset with the paper's protocol and write a report.

dataset -> frame table (ground-truth xy) -> split (database every 3 m from the database traversals, queries
every 9 m from the others, each with a database frame within 9 m) -> one descriptor per split window and
method -> top-k search -> AR@N / max F1 -> report. Descriptors of the learned methods come from the MGS
scene cache of ``gspr prepare`` (computed there when missing), so re-running an evaluation costs only the
network and the search.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from gspr.data.collection import AnyDataset, open_dataset
from gspr.data.dataset import Dataset
from gspr.data.window import Frame
from gspr.eval.baselines.grid_index import GridIndex
from gspr.eval.baselines.panorama import PanoramaConfig, PanoramaIndex
from gspr.eval.baselines.panorama import make_descriptor as panorama_descriptor
from gspr.eval.baselines.scancontext import ScanContextConfig, ScanContextIndex
from gspr.eval.baselines.scancontext import make_descriptor as scancontext_descriptor
from gspr.eval.metrics import EvalConfig, MethodResult, evaluate_method, search_topk
from gspr.eval.report import EvaluationResult, ReportFiles, write_report
from gspr.eval.splits import FrameTable, Split, SplitConfig, make_split
from gspr.pipeline import PRESETS, check_strategies, without_strategies
from gspr.prepare import WindowJob, cache_key, prepare_jobs

if TYPE_CHECKING:
    from gspr.eval.verify import VerifyEvalConfig
    from gspr.gdg.model import GDGModel

#: learned methods -> the pipeline preset whose scene cache they read. gspr-l is the paper's GSPR-L network on
#: the same scenes as gspr (the cache holds the 4096 voxel rows both use); it ships no model, so it needs one.
LEARNED = {"gspr": "fast-cpu", "gspr-l": "fast-cpu", "lidar-only": "lidar-only"}
#: the gspr eval run option that gives each learned method its model
MODEL_OPTIONS = {"gspr": "--model", "gspr-l": "--gspr-l-model", "lidar-only": "--lidar-model"}
#: training-free baselines -> (their index, one current frame's descriptor): Scan Context on the LiDAR scan,
#: panorama thumbnails of the cameras
BASELINE_PARTS: dict[str, tuple[Callable[[EvalRunConfig], GridIndex], Callable[[Frame, EvalRunConfig], np.ndarray]]] = {
    "scancontext": (lambda c: ScanContextIndex(c.scancontext),
                    lambda frame, c: scancontext_descriptor(frame.lidar_in_ego(), c.scancontext)),
    "panorama": (lambda c: PanoramaIndex(c.panorama), lambda frame, c: panorama_descriptor(frame.cameras, c.panorama)),
}
BASELINES = tuple(BASELINE_PARTS)


@dataclass(frozen=True)
class EvalRunConfig:
    methods: tuple[str, ...] = ("gspr", "scancontext")
    models: dict[str, Path] = field(default_factory=dict)  # method -> model file
    database_traversals: tuple[str, ...] | None = None  # default: the first traversal by name
    query_traversals: tuple[str, ...] | None = None  # default: every traversal not in the database
    #: extrinsic file for a directory of LiDAR sequences without their own (gspr.data.collection)
    lidar_to_ego: Path | None = None
    #: False: learned methods describe windows without the recording's annotated boxes (no box erasing), the way a
    #: vehicle's query arrives; their scenes get a cache of their own
    boxes: bool = True
    #: MGS strategies switched off for the learned methods' scenes (gspr.pipeline.MGS_STRATEGIES; the paper's
    #: ablations); such scenes get their own cache under the cache root
    without: tuple[str, ...] = ()
    window_size: int = 3
    workers: int = 2
    split: SplitConfig = field(default_factory=SplitConfig)
    metrics: EvalConfig = field(default_factory=EvalConfig)
    scancontext: ScanContextConfig = field(default_factory=lambda: ScanContextConfig(lidar_height_m=0.0))
    panorama: PanoramaConfig = field(default_factory=PanoramaConfig)
    #: geometric verification of the first method's top-k (``gspr eval run --verify``; learned methods only)
    verify: VerifyEvalConfig | None = None

    def __post_init__(self) -> None:
        check_strategies(self.without)
        if self.verify is not None and (not self.methods or self.methods[0] not in LEARNED):
            raise ValueError(f"verify: the first method must be a learned one ({sorted(LEARNED)}), got {self.methods[:1]}")


@dataclass
class EvalRun:
    split: Split
    result: EvaluationResult
    files: ReportFiles
    seconds: dict[str, float]


def frame_table(ds: AnyDataset) -> tuple[FrameTable, list[tuple[str, int]]]:
    """Every frame with its ground-truth xy; row i is frame ``refs[i] = (traversal, index)``."""
    refs, xy, ts, trav, idx = [], [], [], [], []
    for name, info in ds.traversals.items():
        for r in info.records:
            refs.append((name, r.index))
            xy.append(r.gt_pose[:2, 3])
            ts.append(r.timestamp)
            trav.append(name)
            idx.append(r.index)
    table = FrameTable(np.arange(len(refs)), np.array(trav), np.array(idx), np.array(xy).reshape(-1, 2), np.array(ts))
    return table, refs


def _learned_descriptors(method: str, model: GDGModel, ds: AnyDataset, data: Path, refs: list[tuple[str, int]],
                         ids: np.ndarray, cache_root: Path, config: EvalRunConfig) -> np.ndarray:
    from gspr.gdg.cache import SceneCache

    pipeline = without_strategies(PRESETS[LEARNED[method]], config.without)
    cache_dir = cache_root / (pipeline.name + ("" if config.boxes else "-no-boxes"))
    extrinsic = str(config.lidar_to_ego) if config.lidar_to_ego is not None else None
    jobs = [WindowJob(str(data), refs[i][0], refs[i][1], cache_key(ds.name, refs[i][0], refs[i][1]), extrinsic,
                      config.boxes) for i in ids]
    prepare_jobs(jobs, cache_dir, pipeline, config.workers, config.window_size, model.config.voxel)
    cache = SceneCache.open(cache_dir)
    rows = np.stack([cache.load(j.key)[: model.config.input_rows] for j in jobs])
    out = []
    for start in tqdm(range(0, len(rows), 8), desc=f"descriptors {method}", unit="batch"):
        out.append(model.describe(rows[start:start + 8]))
    return np.concatenate(out).astype(np.float32)


def _row_name(method: str, model: GDGModel, config: EvalRunConfig) -> str:
    """The table row of a learned method: its name, what the model adds to the paper's recipe (colour
    standardisation, relit or opacity-jittered training clouds) and what an ablation withheld (MGS strategies
    switched off for the scenes, input features the model was trained without)."""
    train_config = model.meta.get("train_config")
    trained = train_config if isinstance(train_config, dict) else {}
    added = [name for name, on in (("colour-norm", model.config.color_norm), ("relighting", trained.get("lighting")),
                                   ("opacity-jitter", trained.get("opacity"))) if on]
    withheld = [*config.without, *model.config.ablate]
    name = f"{method} with {'+'.join(added)}" if added else method
    return f"{name} without {'+'.join(withheld)}" if withheld else name


def _baseline_ranking(method: str, ds: AnyDataset, refs, split: Split,
                      config: EvalRunConfig) -> tuple[np.ndarray, np.ndarray]:
    """Top-k (database rows, distances) of a training-free baseline, one descriptor per current frame."""
    make_index, describe = BASELINE_PARTS[method]
    index = make_index(config)

    def descriptors(ids: np.ndarray, part: str) -> np.ndarray:
        return np.stack([describe(ds.load_frame(*refs[i]), config)
                         for i in tqdm(ids, desc=f"{method} {part}", unit="frame")])

    index.add(descriptors(split.database_ids, "database"))
    return index.search_many(descriptors(split.query_ids, "queries"), min(config.metrics.top_k, split.num_database))


def evaluate_dataset(data: Path, out: Path, cache_root: Path, config: EvalRunConfig, command: str) -> EvalRun:
    from gspr.gdg.checkpoint import load_model

    ds = open_dataset(data, config.lidar_to_ego)
    table, refs = frame_table(ds)
    db_trav = list(config.database_traversals or sorted(ds.traversals)[:1])
    query_trav = list(config.query_traversals or [t for t in sorted(ds.traversals) if t not in db_trav])
    unknown = sorted(set(db_trav + query_trav) - set(ds.traversals))
    if unknown:
        raise ValueError(f"traversals: {unknown} not in {data} (has {sorted(ds.traversals)})")
    split = make_split(table, config.split, database_traversals=db_trav, query_traversals=query_trav,
                       name=f"{ds.name}: database {','.join(db_trav)}; queries {','.join(query_trav)}")
    k = min(config.metrics.top_k, split.num_database)
    results: list[MethodResult] = []
    seconds: dict[str, float] = {}
    verify_inputs = None
    for method in config.methods:
        t = time.perf_counter()
        if method in LEARNED:
            if method not in config.models:
                raise ValueError(f"methods: {method} needs a model ({MODEL_OPTIONS[method]})")
            model = load_model(config.models[method])
            db = _learned_descriptors(method, model, ds, data, refs, split.database_ids, cache_root, config)
            q = _learned_descriptors(method, model, ds, data, refs, split.query_ids, cache_root, config)
            ranked, dist = search_topk(db, q, k)
            name = _row_name(method, model, config)
            if verify_inputs is None:
                verify_inputs = (method, model, db, q, ranked, dist, name)
        elif method in BASELINES:
            ranked, dist = _baseline_ranking(method, ds, refs, split, config)
            name = method
        else:
            raise ValueError(f"methods: unknown {method!r}; one of {sorted([*LEARNED, *BASELINES])}")
        results.append(evaluate_method(name, split.query_xy, split.database_xy, ranked, dist, config.metrics))
        seconds[method] = time.perf_counter() - t
    result = EvaluationResult(split.name, split.query_xy, split.database_xy, tuple(results))
    files = write_report(result, out, f"Place recognition on {ds.name}", command)
    split.to_json(out / "split.json")
    if config.verify is not None and verify_inputs is not None:
        t = time.perf_counter()
        _verify_stage(ds, refs, split, verify_inputs, out, cache_root, config)
        seconds["verify"] = time.perf_counter() - t
    return EvalRun(split, result, files, seconds)


def _verify_stage(ds: AnyDataset, refs, split: Split, inputs, out: Path, cache_root: Path, config: EvalRunConfig) -> None:
    """Geometric verification of the first learned method's ranking (gspr.eval.verify), with the queries of an
    unmapped town searched against the same map; writes verify.json / verify.md (and calibrated thresholds)."""
    import dataclasses

    from gspr.eval import verify as ev

    vc = config.verify
    assert vc is not None
    method, model, db, q, ranked, dist, name = inputs
    thresholds = ev.load_thresholds(vc.thresholds, vc.verify.thresholds)
    vconf = dataclasses.replace(vc.verify, thresholds=thresholds)
    t = time.perf_counter()
    db_maps = [ev.geometry_of(ds, refs[i], vc.geometry) for i in tqdm(split.database_ids, desc="geometry database")]
    q_maps = [ev.geometry_of(ds, refs[i], vc.geometry) for i in tqdm(split.query_ids, desc="geometry queries")]
    records = {(tname, r.index): r for tname, info in ds.traversals.items() for r in info.records}
    db_gt = np.stack([records[refs[i]].gt_pose for i in split.database_ids])
    db_rec = np.stack([records[refs[i]].pose for i in split.database_ids])
    q_gt = np.stack([records[refs[i]].gt_pose for i in split.query_ids])
    seconds = {"geometry": time.perf_counter() - t}
    t = time.perf_counter()
    mapped = ev.verify_queries(q_maps, ranked, dist, db_maps, db_rec, vconf, "verify queries", q, db)
    seconds["verify_mapped"] = time.perf_counter() - t
    outcomes = [ev.QueryOutcome(True, v, [int(r) for r in rows if r >= 0], [h.place_id for h in v.hits])
                for v, rows in zip(mapped, ranked, strict=True)]
    if vc.unmapped is not None:
        u_data, u_cache = vc.unmapped
        u_ds = Dataset(u_data)
        u_table, u_refs = frame_table(u_ds)
        u_trav = sorted(u_ds.traversals)
        u_split = make_split(u_table, config.split, database_traversals=u_trav[:1], query_traversals=u_trav[1:],
                             name=f"{u_ds.name} (unmapped)")
        u_q = _learned_descriptors(method, model, u_ds, u_data, u_refs, u_split.query_ids, u_cache, config)
        u_ranked, u_dist = search_topk(db, u_q, min(vconf.top_k, split.num_database))
        u_maps = [ev.geometry_of(u_ds, u_refs[i], vc.geometry) for i in u_split.query_ids]
        t = time.perf_counter()
        for v in ev.verify_queries(u_maps, u_ranked, u_dist, db_maps, db_rec, vconf, "verify unmapped", u_q, db):
            outcomes.append(ev.QueryOutcome(False, v, [], [h.place_id for h in v.hits]))
        seconds["verify_unmapped"] = time.perf_counter() - t
    summary = ev.summarise(outcomes, split.query_xy, q_gt, split.database_xy, db_gt, db_rec, vc)
    calibrated = None
    if vc.calibrate:
        best = [(o.verification.hits[0].fitness if o.verification.hits else 0.0,
                 bool(o.after_rows) and float(np.linalg.norm(split.database_xy[o.after_rows[0]] - qxy)) <= vc.radius_m)
                for o, qxy in zip([o for o in outcomes if o.mapped], split.query_xy, strict=True)]
        unmapped_best = [o.verification.hits[0].fitness if o.verification.hits else 0.0
                         for o in outcomes if not o.mapped]
        calibrated = ev.calibrate_thresholds(best, unmapped_best, thresholds,
                                             f"calibrated on {ds.name}" + (f" and unmapped {vc.unmapped[0]}" if vc.unmapped else "")
                                             + " by gspr eval run --calibrate (rule: gspr.eval.verify)")
    seconds["verify_per_query"] = seconds["verify_mapped"] / max(split.num_queries, 1)
    ev.write_verify_report(out, summary, ev.markdown(summary, name, thresholds), thresholds, calibrated, seconds)
