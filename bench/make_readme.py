"""Render the measured figures of ``bench/README.md`` from the JSON reports in ``bench/results/``.

Figures typed by hand drift from the runs that produced them, so the tables between the README's
``<!-- begin generated: NAME -->`` and ``<!-- end generated: NAME -->`` markers are written by this script
from the committed reports: each row names the report it came from, and its command and machine columns are
read from the report itself. ``--check`` exits non-zero when the README differs from what the reports give
(``tests/bench/test_readme_figures.py`` runs it), so a new report without a regenerated README fails CI.

    python bench/make_readme.py            # rewrite the generated blocks in place
    python bench/make_readme.py --check    # exit 1 and print the difference when they are stale
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

BENCH = Path(__file__).resolve().parent
RESULTS = BENCH / "results"
README = BENCH / "README.md"

Report = dict[str, Any]


@dataclass(frozen=True)
class Row:
    """One row of the "Latest figures" table: which report it reads and how its figure is phrased."""

    report: str  # file name under bench/results/
    benchmark: str
    what: str
    figure: Callable[[Report], str]
    part: str | None = None  # a key of the report holding the run (a report of several runs)
    command: Callable[[Report], str] | None = None  # default: the report's own "command"


# --- reading reports -------------------------------------------------------------------------------------

def load(name: str) -> Report:
    return json.loads((RESULTS / name).read_text())


def _one_minute(value: Any) -> float | None:
    if isinstance(value, dict) and isinstance(value.get("1m"), (int, float)):
        return float(value["1m"])
    if isinstance(value, list) and value and isinstance(value[0], (int, float)):
        return float(value[0])
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return None


def load_averages(report: Any) -> list[float]:
    """Every one-minute load average a report recorded, wherever it put them (keys starting ``load``)."""
    found: list[float] = []
    if isinstance(report, dict):
        for key, value in report.items():
            one = _one_minute(value) if key.startswith("load") else None
            if one is not None:
                found.append(one)
            else:
                found.extend(load_averages(value))
    elif isinstance(report, list):
        for item in report:
            found.extend(load_averages(item))
    return found


def cores(report: Report) -> int | None:
    machine = report.get("machine")
    if isinstance(machine, dict):
        return machine.get("cpus") or machine.get("cores")
    if isinstance(machine, str):
        match = re.search(r"(\d+) cores", machine)
        return int(match.group(1)) if match else None
    return None


def machine_cell(report: Report) -> str:
    """``idle`` when the load never reached the core count (nothing else competed for the cores), else
    ``shared``; the recorded load range beside it so a reader can judge the wall times."""
    n = cores(report)
    loads = load_averages(report)
    where = f"{n} cores" if n else "cores not recorded"
    machine = report.get("machine")
    if isinstance(machine, dict) and machine.get("cpu"):
        where = f"{where} ({machine['cpu']})"
    if not loads:
        return f"{where}, load not recorded"
    low, high = min(loads), max(loads)
    span = f"{low:.1f}" if round(low, 1) == round(high, 1) else f"{low:.1f}-{high:.1f}"
    busy = "idle" if n and high < n else "shared"
    return f"{where}, {busy} (load {span})"


# --- formatting ------------------------------------------------------------------------------------------

def num(value: float, digits: int = 2) -> str:
    return f"{value:,.{digits}f}"


def ms(seconds: float, digits: int = 0) -> str:
    return num(seconds * 1000.0, digits)


# --- the rows --------------------------------------------------------------------------------------------

def _sim_units(r: Report) -> str:
    runs = r["runs"]
    cpu = " / ".join(f"{run['render_cpu_ms_per_frame']:.0f}" for run in runs)
    fps = " / ".join(f"{1000.0 / run['render_cpu_ms_per_frame']:.1f}" for run in runs)
    wall = [run["render_fps"] for run in runs]
    return (f"{cpu} ms CPU per frame ({fps} frames/s of CPU); wall {min(wall):.1f}-{max(wall):.1f} frames/s")


def _sim_vs_real(r: Report) -> str:
    return f"table and figure in docs/sim.md (\"Simulated and real scans side by side\"); {r['wall_s']:.0f} s"


def _descriptor_fast(r: Report) -> str:
    f = r["presets"]["fast-cpu"]["fused"]
    return (f"{f['window_s']:.3f} s (voxelise {f['voxelize_s']:.3f}, forward {f['forward_s']:.3f}); "
            f"peak {f['describe_peak_rss_mb']:.0f} MB; training tuple {f['train_tuple_s']:.2f} s")


def _baselines(r: Report) -> str:
    sc, pano = r["methods"]["scancontext"], r["methods"]["panorama"]
    sizes = list(sc["search"])
    search = ", ".join(f"{sc['search'][s]['median_ms']:.2f}" for s in sizes)
    search_p = ", ".join(f"{pano['search'][s]['median_ms']:.3g}" for s in sizes)
    return (f"descriptor median {sc['descriptor']['median_ms']:.1f} / {pano['descriptor']['median_ms']:.1f} ms; "
            f"top-{r['top_k']} search per query against {', '.join(sizes)} entries: {search} ms / {search_p} ms")


def _index_rows(r: Report, size: int) -> dict[tuple[str, Any], Report]:
    return {(row["backend"], row.get("ef_search")): row for row in r["results"] if row["size"] == size}


def _index_1m(r: Report) -> str:
    rows = _index_rows(r, 1_000_000)
    exact, hnsw, pg = rows[("exact", None)], rows[("hnsw", 128)], rows[("pgvector", None)]
    return (f"p50 {exact['p50_ms']:.0f} / {hnsw['p50_ms']:.2f} / {pg['p50_ms']:.0f} ms, recall@10 "
            f"{exact['recall_at_k']:.3g} / {hnsw['recall_at_k']:.3f} / {pg['recall_at_k']:.3g}; "
            f"FAISS HNSW build {hnsw['build_s']:.0f} s")


def _index_100k(r: Report) -> str:
    rows = _index_rows(r, 100_000)
    pg, hnsw = rows[("pgvector-hnsw", 128)], rows[("hnsw", 128)]
    return (f"p50 {pg['p50_ms']:.2f} / {hnsw['p50_ms']:.2f} ms, recall@10 {pg['recall_at_k']:.3f} / "
            f"{hnsw['recall_at_k']:.3f}; build {pg['build_s']:.0f} / {hnsw['build_s']:.0f} s")


def _load_scenario(index: int) -> Callable[[Report], str]:
    def figure(r: Report) -> str:
        run = r["results"][index]
        lat = run["latency"]
        return (f"{run['requests']} requests, **{run['errors']} errors**, {run['throughput_rps']:.0f} req/s; "
                f"p50 {lat['p50_ms']:.0f}, p90 {lat['p90_ms']:.0f}, p99 {lat['p99_ms']:.0f}, "
                f"max {lat['max_ms']:.0f} ms")
    return figure


def _ingest(r: Report) -> str:
    runs = r["results"]
    walls = " / ".join(f"{run['wall_s']:.1f}" for run in runs)
    rates = " / ".join(f"{run['windows_per_hour']:.0f}" for run in runs)
    execs = " / ".join(f"{run['executor_s_per_window']:.1f}" for run in runs)
    speedup = runs[0]["wall_s"] / runs[-1]["wall_s"]
    return (f"{walls} s: **{rates} windows/hour** ({speedup:.2f}x); {execs} s executor time per window")


def _cli_startup(r: Report) -> str:
    run = r["runs"]["gspr --help"]
    cli = next(i["cumulative_ms"] for i in r["imports"] if i["module"] == "gspr.cli")
    met = "met" if run["median_s"] <= r["target_s"] else "not met on this machine"
    return (f"median {run['median_s']:.3f} s, min {run['min_s']:.3f} s ({r['params']['repeats']} runs; "
            f"interpreter alone {r['runs']['python -c pass']['median_s']:.3f} s): the {r['target_s']} s target "
            f"is {met}; `import gspr.cli` {cli / 1000:.2f} s of it")


def _verify(r: Report) -> str:
    g = r["geometry_bytes"]
    warm = r.get("verify_k_prepared_places")
    warm = (f"; **{warm['median_ms']:.0f} ms** when an earlier query left the places prepared "
            f"(p90 {warm['p90_ms']:.0f} ms)") if warm else ""
    return (f"**median {r['verify_k']['median_ms']:.0f} ms wall, {r['verify_k_cpu']['median_ms']:.0f} ms CPU** "
            f"from stored bytes (p90 {r['verify_k']['p90_ms']:.0f} ms wall){warm}; per candidate "
            f"{r['per_candidate']['median_ms']:.0f} ms; "
            f"query geometry {r['query_geometry']['median_ms']:.0f} ms; geometry per place median "
            f"{g['median'] / 1000:.1f} kB, max {g['max'] / 1000:.1f} kB (budget {g['budget'] // 1024} KiB)")


def _verify_pair(r: Report) -> str:
    s = r["summary"]
    return (f"{s['pairs']} pairs: error against the dataset's relative pose median "
            f"{s['translation_error_m']['median']:.2f} m (max {s['translation_error_m']['max']:.2f}), yaw "
            f"{s['yaw_error_deg']['median']:.2f} deg (max {s['yaw_error_deg']['max']:.2f}); fitness "
            f"{s['fitness']['min']:.2f}-{max(row['fitness'] for row in r['rows']):.2f}")


def _e2e_verify(r: Report) -> str:
    on, off = r["with_verification"], r["without_verification"]
    text = (f"median **{on['client_s']['median']:.2f} s with verification** (stages verify "
            f"{on['median_stages_s']['verify']:.2f} s, descriptor {on['median_stages_s']['descriptor']:.2f} s) / "
            f"**{off['client_s']['median']:.2f} s without** (descriptor {off['median_stages_s']['descriptor']:.2f} s);"
            f" p90 {on['client_s']['p90']:.2f} / {off['client_s']['p90']:.2f} s")
    plain = r.get("without_neighbour_search")
    if plain is not None:
        text += (f"; without the neighbour search {plain['client_s']['median']:.2f} s (verify "
                 f"{plain['median_stages_s']['verify']:.2f} s, descriptor {plain['median_stages_s']['descriptor']:.2f}"
                 " s)")
    descriptor = [run["median_stages_s"]["descriptor"] for run in (on, off, plain) if run is not None]
    return text + (f"; the descriptor stage's median moves {min(descriptor):.2f}-{max(descriptor):.2f} s between "
                   "these runs of one code, so the totals' difference is not verification's cost alone")


def _e2e_verify_command(r: Report) -> str:
    runs = [r["with_verification"], r["without_verification"]] + [r[k] for k in ("without_neighbour_search",) if k in r]
    return " and ".join(f"`{run['command']}`" for run in runs)


def _attack(r: Report) -> str:
    s = r["summary"]
    refused = [c for c in r["cases"] if c.get("hostile") and all(k.startswith("4") for k in c["statuses"])]
    worst = max(refused, key=lambda c: c["rss_growth_mb"])
    k9 = s["kill_9"]
    return (f"{s['requests']} requests in {len(r['cases'])} cases: **{s['server_errors_5xx']} 5xx**; server RSS "
            f"growth per refused hostile request <= {worst['rss_growth_mb']:.0f} MB ({worst['case']}), "
            f"{s['max_rss_growth_mb_per_hostile_request']:.0f} MB for the worst accepted one; /healthz p99 "
            f"{s['healthz_p99_ms_while_hostile_bodies_arrive']:.1f} ms while unauthenticated large bodies arrive; "
            f"unauthenticated bodies refused within {s['max_ms_to_refuse_unauthenticated_body']:.1f} ms; kill -9: "
            f"{k9['orphans_after_10s']} of {k9['children_before_kill']} child processes left after 10 s, the "
            f"retry {'replayed' if k9['retry_replayed'] else 'not replayed'}, job {k9['job_final_status']} "
            f"after {k9['job_attempts']} attempt(s)")


def _e2e(r: Report) -> str:
    c, st = r["client_s"], r["median_stages_s"]
    stages = ", ".join(f"{k} {v:.2f}" for k, v in sorted(st.items(), key=lambda kv: -kv[1]))
    return (f"**median {c['median']:.2f} s, p90 {c['p90']:.2f} s, max {c['max']:.2f} s**; median stages: "
            f"{stages} s")


def _loaders(r: Report) -> str:
    seq = r["lidar_sequence"]
    return f"{seq['windows']} windows of {seq['scene']} in {seq['seconds']:.2f} s ({seq['windows_per_s']:.0f} windows/s)"


def _stability(r: Report) -> str:
    parts = [f"{name} {v['jitter_median']:.4f} / {v['next_median']:.4f} (ratio {v['ratio']:.2f})"
             for name, v in r["variants"].items()]
    boxes = "with" if r.get("boxes") else "without"
    return (f"median squared descriptor distance under 1 cm jitter / to the next keyframe, windows {boxes} "
            "annotated boxes (target ratio <= 0.1): " + "; ".join(parts))


def _heading_pooling(r: Report) -> str:
    pooled = " / ".join(f"{v['recall']['1']:.1f}" for v in r["pooled"].values())
    return (f"recall@1 pooled over {' / '.join(r['pooled'])} headings: {pooled} % "
            f"({r['queries']} queries, {r['database']} places)")


def _codec(r: Report) -> str:
    f, raw = r["formats"], r["payload_bytes"]
    return " / ".join(f"{v['bytes'] / 1e6:.3f} MB ({v['bytes'] / raw:.3f}x the raw LiDAR + JPEG payload), encode "
                      f"{v['encode']['median_ms']:.1f} ms, decode {v['decode']['median_ms']:.0f} ms"
                      for v in (f["msgpack"], f["json"])) + f" (medians of {r['repeats']})"


def _mgs_prior(r: Report) -> str:
    return (f"3-frame window default / code-parity {r['prior 3-frame default s']:.2f} / "
            f"{r['prior 3-frame code-parity s']:.2f} s, 1-frame {r['prior 1-frame default s']:.2f} / "
            f"{r['prior 1-frame code-parity s']:.2f} s; LiDAR segmenter "
            f"{r['geometric segmenter s/frame (6 cameras)']:.2f} s per frame (6 cameras); training views "
            f"{r['build_views width 160 s/frame (6 cameras, labels given)']:.3f} s at 160 px wide (medians of "
            f"{r['repeats']})")


ROWS: tuple[Row, ...] = (
    Row("codec.json", "`codec.py`", "real nuScenes frame on the wire, msgpack / JSON + base64", _codec),
    Row("mgs_prior.json", "`mgs_prior.py`",
        f"MGS prior of the real nuScenes keyframe ({load('mgs_prior.json')['points_per_frame']:,} points; the "
        "3-frame window is the frame moved -5 / 0 / +5 m), its LiDAR segmenter and view builder", _mgs_prior),
    Row("sim_one_thread.json", "`sim.py --threads 1`",
        "simulator per LiDAR unit (`hdl32e` / `nuscenes` / `kitti` / `os128`), 6 x 320x180 cameras, one thread",
        _sim_units),
    Row("sim.json", "`sim.py`", "same, default threads", _sim_units),
    Row("sim_vs_real.json", "`sim_vs_real.py`",
        "simulated vs real LiDAR scans (points per scan, range, height, ground fraction, returns per ring, "
        "intensity)", _sim_vs_real),
    Row("descriptor_fast_cpu.json", "`descriptor.py`",
        "descriptor per window (voxelise + forward), fast-cpu: 2 headings x 4 pooling draws", _descriptor_fast),
    Row("heading_pooling.json", "`heading_pooling.py`", "shipped fast-cpu model, heading pooling on train-s3",
        _heading_pooling),
    Row("stability.json", "`stability.py`",
        "what moves the shipped lidar-only descriptor under 1 cm of real LiDAR jitter, scene 0001 (real)", _stability),
    Row("loaders.json", "`loaders.py`", "reading a LiDAR-sequence recording into windows", _loaders),
    Row("baselines.json", "`baselines.py`",
        "training-free baselines of `gspr eval run`, one current frame, Scan Context / panorama", _baselines),
    Row("index_search.json", "`index_search.py`",
        "top-10 of 1M clustered 256-d vectors, exact / FAISS HNSW ef 128 / pgvector exact scan", _index_1m),
    Row("index_search.json", "`index_search.py`", "top-10 of 100k, pgvector HNSW ef 128 / FAISS HNSW ef 128",
        _index_100k),
    Row("service_load.json", "`service_load.py`", "50 clients x 60 s, descriptor fast path, 10k places",
        _load_scenario(0)),
    Row("service_load.json", "`service_load.py`", "50 clients x 60 s, mixed workload (below)", _load_scenario(1)),
    Row("service_ingest.json", "`service_ingest.py`",
        "dataset ingest over HTTP, fast-cpu, shipped model, 10 windows, 1 / 2 workers", _ingest),
    Row("service_query_e2e.json", "`service_query_e2e.py`",
        "window query, msgpack upload to answer, fast-cpu, shipped model, 5 queries", _e2e),
    Row("service_query_e2e_verify.json", "`service_query_e2e.py --verify-k 10` / `--verify-k 0` / `--neighbours 0`",
        "window query upload to answer, lidar-only preset and model, k = 10, 8 queries each", _e2e_verify,
        part="with_verification", command=_e2e_verify_command),
    Row("verify.json", "`verify.py`",
        "geometric verification (gspr.verify) of one query against k = 10 candidates, validation town 7",
        _verify),
    Row("verify_previous.json", "`verify.py` at 21cc5a5",
        "the same before the refinement cascade (every candidate got the fine ICP and full-resolution normals), "
        "run side by side with the row above on one machine", _verify),
    Row("verify_pair_nuscenes.json", "`verify.py --pair`",
        "registration of the real nuScenes revisit (scene 0004 to its nearest scene-0002 frame)", _verify_pair),
    Row("cli_startup.json", "`cli_startup.py`", "`gspr --help`, a fresh interpreter each run", _cli_startup),
    Row("attack.json", "`attack.py`", "the issue-20 attack against `gspr serve` (lidar-only, 1 worker)", _attack),
)


def cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def latest_figures() -> str:
    lines = ["| benchmark | what | figure | machine | command | report |", "| --- | --- | --- | --- | --- | --- |"]
    for row in ROWS:
        report = load(row.report)
        run = report[row.part] if row.part else report
        command = row.command(report) if row.command else f"`{run['command']}`"
        lines.append("| " + " | ".join(cell(c) for c in (
            row.benchmark, row.what, row.figure(report), machine_cell(run), command,
            f"bench/results/{row.report}")) + " |")
    return "\n".join(lines)


def sim_units() -> str:
    one, default = load("sim_one_thread.json"), load("sim.json")
    by_unit = {run["lidar_model"]: run for run in default["runs"]}
    lines = ["| unit | beams x rays | LiDAR points / frame | CPU ms / frame, one thread | frames/s wall, one thread "
             "| CPU ms / frame, default threads | frames/s wall, default threads |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for run in one["runs"]:
        other = by_unit[run["lidar_model"]]
        cfg = run["config"]
        lines.append(f"| `{run['lidar_model']}` | {cfg['lidar_beams']} x {cfg['lidar_rays'] // cfg['lidar_beams']} "
                     f"| {run['lidar_points_mean']:,.0f} | {run['render_cpu_ms_per_frame']:.0f} | "
                     f"{run['render_fps']:.2f} | {other['render_cpu_ms_per_frame']:.0f} | {other['render_fps']:.2f} |")
    lines.append("")
    lines.append(f"Machines: one thread {machine_cell(one)}, `{one['command']}`; default threads "
                 f"{machine_cell(default)}, `{default['command']}`.")
    return "\n".join(lines)


def sim_notes() -> str:
    one, default = load("sim_one_thread.json"), load("sim.json")
    cfg = one["runs"][0]["config"]
    cpu = {run["lidar_model"]: run["render_cpu_ms_per_frame"] for run in one["runs"]}
    thin = [cpu[u] for u in ("hdl32e", "nuscenes") if u in cpu]
    dense = [cpu[u] for u in ("kitti", "os128") if u in cpu]
    loads = load_averages(one) + load_averages(default)
    return (f"One process, the {cfg['town']} town ({cfg['static_triangles']:,} static triangles), {cfg['cameras']} x "
            f"{cfg['width']}x{cfg['height']} cameras, {cfg['frames']} timed frames per unit after a warm-up, both "
            f"runs at load {min(loads):.1f}-{max(loads):.1f} on the two cores: wall times are upper bounds and swing "
            f"with the other jobs; the CPU time per frame of the one-thread run (`--threads 1`) is the figure they "
            f"disturb least. On one thread the 32-beam units need {min(thin):.0f}-{max(thin):.0f} ms CPU a frame "
            f"({1000 / max(thin):.1f} frames/s of CPU); the 64- and 128-beam units {min(dense) - max(thin):.0f}-"
            f"{max(dense) - min(thin):.0f} ms more ({1000 / max(dense):.1f}-{1000 / min(dense):.1f} frames/s of CPU).")


_BACKENDS = {"exact": "exact (numpy, `ExactIndex`)", "hnsw": "FAISS HNSW (`HNSWIndex`)",
             "pgvector": "pgvector exact scan (`PgVectorIndex`)", "pgvector-hnsw": "pgvector HNSW"}


def _size(n: int) -> str:
    return f"{n // 1_000_000}M" if n >= 1_000_000 else f"{n // 1000}k"


def _finite(value: float, digits: int) -> str:
    return "" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def index_backends() -> str:
    r = load("index_search.json")
    lines = ["| size | backend | ef_search | queries | build / load | MiB | p50 ms | p99 ms | recall@10 |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for row in r["results"]:
        build = f"{row['build_s']:.3g} s" + (" COPY" if row["backend"] == "pgvector" else "")
        recall = f"{row['recall_at_k']:.3f}" if row["recall_at_k"] < 1 else "1"
        lines.append(f"| {_size(row['size'])} | {_BACKENDS[row['backend']]} | {row.get('ef_search') or ''} | "
                     f"{row['queries']} | {build} | {_finite(row['index_mib'], 0)} | {row['p50_ms']:.3g} | "
                     f"{row['p99_ms']:.3g} | {recall} |")
    for skip in r.get("skipped", []):
        lines.append(f"| {_size(skip['size'])} | {_BACKENDS[skip['backend']]} | | | skipped | | | | |")
    lines.append("")
    lines.append(f"Machine: {machine_cell(r)}, {r['wall_s']:.0f} s; `{r['command']}`.")
    return "\n".join(lines)


def mixed_by_kind() -> str:
    run = load("service_load.json")["results"][1]
    parts = [f"{kind} {v['requests'] - v['errors']}, {v['p50_ms']:.0f} / {v['p99_ms']:.0f}"
             for kind, v in run["by_kind"].items()]
    return "Per request kind in the mixed run (ok, p50 / p99 ms): " + "; ".join(parts) + "."


def load_notes() -> str:
    r = load("service_load.json")
    runs = r["results"]
    server = [run["server_cpu_s"] for run in runs]
    client = [run["client_cpu_s"] for run in runs]
    first = runs[0]
    wait_s = first["clients"] / first["throughput_rps"]  # Little's law: L = lambda W
    exact = _index_rows(load("index_search.json"), 10_000)[("exact", None)]
    cores = (max(server) / first["seconds"])
    return (f"The server is one uvicorn process: it used {min(server):.0f}-{max(server):.0f} CPU seconds per "
            f"{first['seconds']:.0f} s scenario, the client {min(client):.0f}-{max(client):.0f}, and the other jobs "
            f"the rest of the two cores, so the figures are the server's throughput on about {cores:.1f} core. By "
            f"Little's law {first['clients']} clients at {first['throughput_rps']:.0f} req/s wait {wait_s:.2f} s "
            f"per request: the latencies are queueing behind the one process, not slow searches (one 10k exact "
            f"search is {exact['p50_ms']:.1f} ms, `index_search.py`).")


def ingest_notes() -> str:
    runs = load("service_ingest.json")["results"]
    one, two = runs[0], runs[-1]
    return (f"With {two['workers']} workers both fits run at once on the two shared cores, so each fit is slower "
            f"({two['executor_s_per_window']:.1f} against {one['executor_s_per_window']:.1f} s of executor time per "
            f"window) and the speed-up is {one['wall_s'] / two['wall_s']:.2f}x, not {two['workers']}x.")


def index_notes() -> str:
    r = load("index_search.json")
    parts = []
    for size in (1_000_000, 10_000):
        rows = _index_rows(r, size)
        exact, pg = rows[("exact", None)], rows[("pgvector", None)]
        parts.append((exact["p50_ms"], pg["p50_ms"]))
    (e1, p1), (e2, p2) = parts
    return (f"- At 1M the exact numpy search ({e1:.0f} ms) is {p1 / e1:.1f}x faster than pgvector's scan "
            f"({p1:.0f} ms) on the same machine in the same run; at 10k, {p2 / e2:.1f}x ({e2:.2f} against "
            f"{p2:.2f} ms).")


BLOCKS: dict[str, Callable[[], str]] = {
    "latest figures": latest_figures,
    "simulator notes": sim_notes,
    "simulator units": sim_units,
    "index backends": index_backends,
    "mixed by kind": mixed_by_kind,
    "load notes": load_notes,
    "ingest notes": ingest_notes,
    "index notes": index_notes,
}


def render(text: str) -> str:
    """``text`` with every generated block replaced by what the reports give now."""
    for name, make in BLOCKS.items():
        begin, end = f"<!-- begin generated: {name} -->", f"<!-- end generated: {name} -->"
        pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
        if not pattern.search(text):
            raise SystemExit(f"bench/README.md has no block {begin!r} ... {end!r}")
        body = make()
        text = pattern.sub(lambda _: f"{begin}\n{body}\n{end}", text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when bench/README.md is stale")
    args = parser.parse_args(argv)
    current = README.read_text()
    fresh = render(current)
    if args.check:
        if fresh != current:
            sys.stdout.writelines(difflib.unified_diff(current.splitlines(True), fresh.splitlines(True),
                                                       "bench/README.md", "generated"))
            print("bench/README.md is stale: run python bench/make_readme.py", file=sys.stderr)
            return 1
        return 0
    if fresh != current:
        README.write_text(fresh)
        print("wrote bench/README.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
