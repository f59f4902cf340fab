"""Cost of the training-free baselines of ``gspr eval run`` (Scan Context, panorama thumbnails): one current
frame's descriptor, and one query's top-10 search against databases of several sizes, exactly as
``gspr eval run --methods scancontext,panorama`` builds and searches them (``gspr.eval.run.BASELINE_PARTS``).

    PYTHONPATH=. OMP_WAIT_POLICY=PASSIVE python bench/baselines.py --json out/baselines.json [--data DIR]

Frames: every frame of ``--data`` up to ``--frames`` (default: the demo's small town, simulated into a
temporary directory first, 320x180 cameras as the held-out towns). Databases larger than the frames described
repeat those descriptors with a little noise: both searches cost the same whatever the content (the panorama
compares every entry at every shift; Scan Context's ring-key prefilter takes a fixed number of candidates), so
only the size matters. Both run in the calling thread (numpy FFTs, a k-d tree). The first search of an index
(Scan Context builds its ring-key tree then) is timed apart from the per-query figures.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._machine import command, load_average, machine, write_report
from gspr.data.dataset import Dataset
from gspr.eval.run import BASELINE_PARTS, EvalRunConfig

TOP_K = 10


def _frames(data: Path, limit: int) -> list:
    ds = Dataset(data)
    refs = [(t, i) for t in sorted(ds.traversals) for i in range(len(ds.traversals[t].records))][:limit]
    return [ds.load_frame(t, i) for t, i in refs]


def _percentiles_ms(seconds: list[float]) -> dict:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "n": len(a)}


def measure(method: str, frames: list, sizes: list[int], queries: int, config: EvalRunConfig,
            rng: np.random.Generator) -> dict:
    make_index, describe = BASELINE_PARTS[method]
    describe(frames[0], config)  # warm caches (view directions, ring geometry) outside the timing
    times, descriptors = [], []
    for frame in frames:
        t = time.perf_counter()
        descriptors.append(describe(frame, config))
        times.append(time.perf_counter() - t)
    d = np.stack(descriptors)
    row = {"descriptor": _percentiles_ms(times), "descriptor_shape": list(d.shape[1:]), "search": {}}
    for size in sizes:
        reps = -(-size // len(d))
        noise = rng.normal(0.0, 1e-3 * float(np.abs(d).mean() or 1.0), (reps * len(d), *d.shape[1:]))
        database = (np.concatenate([d] * reps) + noise.astype(np.float32))[:size]
        index = make_index(config)
        q = d[rng.integers(0, len(d), queries)]
        t = time.perf_counter()
        index.add(database)
        index.search_many(q[:1], min(TOP_K, size))
        build_s = time.perf_counter() - t
        per_query = []
        for one in q:
            t = time.perf_counter()
            index.search_many(one[None], min(TOP_K, size))
            per_query.append(time.perf_counter() - t)
        row["search"][str(size)] = {**_percentiles_ms(per_query), "add_and_first_search_s": build_s}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, help="a gspr dataset (default: simulate the demo town)")
    parser.add_argument("--frames", type=int, default=40, help="frames described per baseline")
    parser.add_argument("--sizes", default="74,1000,10000", help="database sizes searched")
    parser.add_argument("--queries", type=int, default=20, help="queries timed per size")
    parser.add_argument("--methods", default=",".join(BASELINE_PARTS))
    parser.add_argument("--json", type=Path, help="write the report here")
    args = parser.parse_args()
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in BASELINE_PARTS]
    if unknown:
        sys.exit(f"--methods: unknown {unknown}; one of {list(BASELINE_PARTS)}")
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.frames < 1 or args.queries < 1 or min(sizes) < 1:
        sys.exit("--frames, --queries and every --sizes entry must be >= 1")

    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from gspr_service.cli import simulate_demo_town

            data = simulate_demo_town(Path(tmp) / "town", frames=max(2, -(-args.frames // 2)), seed=0)
        frames = _frames(data, args.frames)
    config = EvalRunConfig(methods=tuple(methods))
    rng = np.random.default_rng(0)
    report = {"command": command(), "machine": machine(), "data": str(args.data or "demo town (simulated)"),
              "frames": len(frames), "top_k": TOP_K, "load_average_start": load_average(), "methods": {}}
    for method in methods:
        row = measure(method, frames, sizes, args.queries, config, rng)
        report["methods"][method] = row
        searches = ", ".join(f"{n}: {s['median_ms']:.2f} ms" for n, s in row["search"].items())
        print(f"{method}: descriptor median {row['descriptor']['median_ms']:.1f} ms "
              f"(p90 {row['descriptor']['p90_ms']:.1f}) over {len(frames)} frames; "
              f"top-{TOP_K} search per query, median by database size: {searches}")
    report["load_average_end"] = load_average()
    print(f"load average 1m: {report['load_average_start']['1m']:.1f} -> {report['load_average_end']['1m']:.1f}")
    write_report(args.json, report)


if __name__ == "__main__":
    main()
