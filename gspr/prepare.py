"""Stage: datasets -> MGS scenes -> voxel rows in a SceneCache, the input of training and evaluation.

Fitting is the expensive step (seconds per window), so it runs once per window and pipeline preset, in a pool
of single-threaded worker processes, and is cached on disk keyed by window. Re-running skips what the cache
already holds, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from gspr.data.collection import open_dataset, without_boxes
from gspr.data.dataset import Dataset
from gspr.gdg.cache import SceneCache
from gspr.gdg.config import VoxelConfig
from gspr.gdg.identity import fingerprint
from gspr.pipeline import PipelineConfig


@dataclass(frozen=True)
class WindowJob:
    data: str  # dataset directory
    traversal: str
    centre: int
    key: str
    lidar_to_ego: str | None = None  # extrinsic file for a directory of LiDAR sequences (gspr.data.collection)
    #: False: the recording's annotated boxes are left out, as a vehicle's query has none (no box erasing)
    boxes: bool = True


@dataclass
class PrepareSummary:
    windows: int
    done_before: int
    computed: int
    seconds: float
    mean_window_seconds: float
    stage_seconds: dict[str, float] = field(default_factory=dict)


def cache_key(dataset: str, traversal: str, centre: int) -> str:
    return f"{dataset}.{traversal}.{centre:06d}"


def window_jobs(data_dirs: Iterable[Path], window_size: int, stride: int = 1) -> list[WindowJob]:
    jobs = []
    for root in data_dirs:
        ds = Dataset(root)
        for t in ds.traversals:
            for c in ds.window_centres(t, window_size)[::stride]:
                jobs.append(WindowJob(str(root), t, c, cache_key(ds.name, t, c)))
    return jobs


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _describe_rows(job: WindowJob, pipeline: PipelineConfig, window_size: int, voxel: VoxelConfig):
    """Runs in a worker: one window -> (voxel rows, ground-truth xy, stage seconds)."""
    from gspr.gdg.voxelize import voxelize
    from gspr.pipeline import build_scene

    ds = open_dataset(job.data, job.lidar_to_ego)
    window = ds.window(job.traversal, job.centre, window_size)
    if not job.boxes:
        window = without_boxes(window)
    result = build_scene(window, pipeline)
    t = time.perf_counter()
    rows = voxelize(result.scene, voxel).rows
    timings = {**result.timings, "voxelize": time.perf_counter() - t}
    xy = ds.traversals[job.traversal].records[job.centre].gt_pose[:2, 3]
    return job, rows, (float(xy[0]), float(xy[1])), timings


def prepare_jobs(
    jobs: list[WindowJob],
    cache_dir: Path,
    pipeline: PipelineConfig,
    workers: int = 2,
    window_size: int = 3,
    voxel: VoxelConfig = VoxelConfig(),
    progress: bool = True,
) -> PrepareSummary:
    """Fit and cache every job's window that the cache at ``cache_dir`` does not hold yet."""
    from tqdm import tqdm

    cache = SceneCache.create(cache_dir)
    cache.claim(dataclasses.replace(pipeline.record(window_size), voxel_sha256=fingerprint(voxel)))
    todo = [j for j in jobs if j.key not in cache]
    start = time.perf_counter()
    totals: dict[str, float] = {}
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=f"MGS {pipeline.name}", unit="window",
               disable=not progress or not todo)
    if todo:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker) as pool:
            pending: set = set()
            queue = list(todo)
            while queue or pending:
                while queue and len(pending) < 2 * workers:
                    pending.add(pool.submit(_describe_rows, queue.pop(0), pipeline, window_size, voxel))
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    job, rows, xy, timings = fut.result()
                    cache.put(job.key, rows, xy, f"{Path(job.data).name}/{job.traversal}")
                    for k, v in timings.items():
                        totals[k] = totals.get(k, 0.0) + v
                    bar.update(1)
    bar.close()
    n = len(todo)
    return PrepareSummary(len(jobs), len(jobs) - n, n, time.perf_counter() - start,
                          float(np.sum(list(totals.values())) / n) if n else 0.0,
                          {k: v / n for k, v in totals.items()} if n else {})


def prepare_cache(
    data_dirs: list[Path],
    cache_dir: Path,
    pipeline: PipelineConfig,
    workers: int = 2,
    window_size: int = 3,
    stride: int = 1,
    voxel: VoxelConfig = VoxelConfig(),
    progress: bool = True,
) -> PrepareSummary:
    """Every ``stride``-th window of the datasets, fitted and cached (resuming what is already there)."""
    return prepare_jobs(window_jobs(data_dirs, window_size, stride), cache_dir, pipeline, workers, window_size,
                        voxel, progress)
