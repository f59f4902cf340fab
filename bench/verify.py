"""Cost of geometric verification (gspr.verify): one query's local map, registration of k candidates, and the
bytes a place's geometry takes in the map.

    PYTHONPATH=. OMP_WAIT_POLICY=PASSIVE python bench/verify.py --data data/val-s7 --json out/verify.json

Database: every ``--db-step``-th frame of the first traversal; queries: frames of the other traversals, each
verified against its ``--k`` database frames nearest by true position (retrieval's candidates for a place
that is in the map; the cost does not depend on how they were found). Reported per query: geometry
extraction of the query window, the whole verification of k candidates (wall and CPU seconds of this
process; candidates on VerifyConfig.workers threads; each candidate prepared from its stored bytes), per
candidate, and the same verification when an earlier query left its places prepared
(``VerifyConfig.prepared_places``); per place: encoded geometry bytes.

``--pair DB_SEQ QUERY_SEQ`` instead registers each frame of a LiDAR sequence (gspr.data.loaders.lidar_sequence,
e.g. the real nuScenes scenes) to the frame of another nearest by the dataset's poses, for pairs within
``--pair-radius`` metres, and reports fitness and the error against the dataset's relative pose.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

from bench._machine import command, load_average, machine, write_report
from gspr.data.dataset import Dataset
from gspr.data.window import SensorWindow
from gspr.verify import Candidate, VerifyConfig, encode_geometry, extract_geometry, verify
from gspr.verify.verify import prepared_places


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _cpu_flags() -> list[str]:
    try:
        flags = next(line for line in open("/proc/cpuinfo") if line.startswith("flags")).split(":")[1].split()
    except (OSError, StopIteration):
        return []
    return sorted(f for f in flags if f.startswith(("avx", "sse4", "fma")))


def _stats_ms(seconds: list[float]) -> dict:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "n": int(a.size)}


def pair_probe(args) -> int:
    from gspr.data.loaders.lidar_sequence import LidarSequence
    from gspr.verify import register
    from gspr.verify.verify import relative_pose_error

    db_seq, q_seq = (LidarSequence(p) for p in args.pair)
    db = [db_seq.load_frame(i) for i in range(len(db_seq))]
    db_xy = np.array([f.ego_pose[:2, 3] for f in db])
    rows = []
    for i in range(len(q_seq)):
        q = q_seq.load_frame(i)
        d = np.linalg.norm(db_xy - q.ego_pose[:2, 3], axis=1)
        j = int(np.argmin(d))
        if d[j] > args.pair_radius:
            continue
        r = register(extract_geometry(SensorWindow([q], 0, "global")),
                     extract_geometry(SensorWindow([db[j]], 0, "global")))
        truth = np.linalg.inv(db[j].ego_pose) @ q.ego_pose
        t_err, yaw_err = relative_pose_error(r.transform, truth)
        rows.append({"query": i, "database": j, "apart_m": float(d[j]), "fitness": r.fitness, "rmse_m": r.rmse,
                     "translation_error_m": t_err, "yaw_error_deg": yaw_err,
                     "true_yaw_deg": float(np.degrees(np.arctan2(truth[1, 0], truth[0, 0])))})
        print(" ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in rows[-1].items()))
    te = [r["translation_error_m"] for r in rows]
    ye = [r["yaw_error_deg"] for r in rows]
    fit = [r["fitness"] for r in rows]
    summary = {"pairs": len(rows), "translation_error_m": {"median": float(np.median(te)), "max": float(np.max(te))},
               "yaw_error_deg": {"median": float(np.median(ye)), "max": float(np.max(ye))},
               "fitness": {"median": float(np.median(fit)), "min": float(np.min(fit))}} if rows else {"pairs": 0}
    print(summary)
    write_report(args.json, {"machine": machine(), "command": command(), "pair": [str(p) for p in args.pair],
                             "summary": summary, "rows": rows})
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, help="a gspr dataset with several traversals")
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--db-step", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--pair", type=Path, nargs=2, default=None, metavar=("DB_SEQ", "QUERY_SEQ"))
    ap.add_argument("--pair-radius", type=float, default=9.0)
    args = ap.parse_args(argv)
    if args.pair is not None:
        return pair_probe(args)

    if args.data is None:
        ap.error("--data is required (or --pair)")
    ds = Dataset(args.data)
    names = sorted(ds.traversals)
    db_refs = [(names[0], i) for i in range(0, len(ds.traversals[names[0]].records), args.db_step)]
    db_xy = np.array([ds.traversals[t].records[i].gt_pose[:2, 3] for t, i in db_refs])
    rng = np.random.default_rng(0)
    q_all = [(t, i) for t in names[1:] for i in range(len(ds.traversals[t].records))]
    q_refs = [q_all[j] for j in sorted(rng.choice(len(q_all), min(args.queries, len(q_all)), replace=False))]

    def local(ref):
        return extract_geometry(SensorWindow([ds.load_frame(*ref)], 0, "global"))

    db_maps, db_bytes = [], []
    for ref in db_refs:
        blob = encode_geometry(local(ref))
        db_bytes.append(len(blob))
        db_maps.append(blob)
    cold, warm = VerifyConfig(top_k=args.k, prepared_places=0), VerifyConfig(top_k=args.k)
    extract_s, verify_s, verify_cpu, per_candidate, warm_s = [], [], [], [], []
    for ref in q_refs:
        t0 = time.perf_counter()
        q = local(ref)
        extract_s.append(time.perf_counter() - t0)
        xy = ds.traversals[ref[0]].records[ref[1]].gt_pose[:2, 3]
        nearest = np.argsort(np.linalg.norm(db_xy - xy, axis=1))[: args.k]
        cands = [Candidate(int(j), float(r), ds.traversals[names[0]].records[db_refs[j][1]].pose, db_maps[j])
                 for r, j in enumerate(nearest)]
        c0, t0 = _cpu(), time.perf_counter()
        verify(q, cands, cold)  # every candidate prepared from its stored bytes
        verify_s.append(time.perf_counter() - t0)
        verify_cpu.append(_cpu() - c0)
        per_candidate.append(verify_s[-1] / len(cands))
        prepared_places.clear()
        verify(q, cands, warm)  # prepares them, as a first query of this place would
        t0 = time.perf_counter()
        verify(q, cands, warm)  # the next query that retrieves the same places
        warm_s.append(time.perf_counter() - t0)
        prepared_places.clear()
    report = {
        "machine": machine(), "cpu_flags": _cpu_flags(), "command": command(), "load_average": load_average(),
        "data": str(args.data), "database_places": len(db_refs), "queries": len(q_refs), "k": args.k,
        "query_geometry": _stats_ms(extract_s),
        "verify_k": _stats_ms(verify_s), "verify_k_cpu": _stats_ms(verify_cpu),
        "per_candidate": _stats_ms(per_candidate),
        "verify_k_prepared_places": _stats_ms(warm_s),
        "geometry_bytes": {"median": float(np.median(db_bytes)), "max": int(np.max(db_bytes)),
                           "budget": 64 * 1024},
    }
    print(f"{len(q_refs)} queries x {args.k} candidates ({args.data}); load {report['load_average']}")
    print(f"query geometry: median {report['query_geometry']['median_ms']:.0f} ms")
    print(f"verification of k={args.k}: median {report['verify_k']['median_ms']:.0f} ms wall, "
          f"{report['verify_k_cpu']['median_ms']:.0f} ms CPU; p90 {report['verify_k']['p90_ms']:.0f} ms; "
          f"per candidate {report['per_candidate']['median_ms']:.1f} ms")
    print(f"verification of k={args.k} with its places prepared by an earlier query: median "
          f"{report['verify_k_prepared_places']['median_ms']:.0f} ms")
    print(f"geometry per place: median {report['geometry_bytes']['median']:.0f} B, max "
          f"{report['geometry_bytes']['max']} B (budget 65536)")
    write_report(args.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
