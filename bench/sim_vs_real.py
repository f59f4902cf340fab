"""Simulated LiDAR scans beside real ones: the statistics a place-recognition model sees.

    python bench/sim_vs_real.py --json out/sim_vs_real.json --figure docs/images/sim_vs_real.png \\
        --markdown bench/results/sim_vs_real.md [--frames 8 --town small --shared ../shared/data]

Real: the 40 keyframes of nuScenes scene-0001 (HDL-32E, mounted as nuscenes_mini_frame's lidar2ego) and the four
KITTI sequence-07 HDL-64E scans (1.73 m above the road), read from ``--shared``, never copied. Simulated: one
traversal per LiDAR model (``nuscenes``, ``kitti``, ``os128``) of a town with the real-street options (kerbs,
medians, slopes), and the simulator's original setting (``hdl32e`` on the flat town) for comparison.

Per set: points per scan, range and height (ego frame, z up from the road) histograms, ground fraction (points
labelled road, sidewalk, other ground or terrain) and road fraction, returns per ring (each point's ring is the
beam table's elevation nearest its own, the same rule for real and simulated scans; the fraction of a ring's
firings that return), intensity percentiles on the unit's scale. Real nuScenes sweeps also store a placeholder
within 1 m of the sensor for every firing that returned nothing; those are counted apart and left out.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gspr.data.semantics import NUSCENES_LIDARSEG, SEMANTIC_KITTI, Label
from gspr.sim.config import LIDAR_MODELS, SENSOR_MIX, TOWN_PRESETS, LidarConfig, SimConfig, with_real_streets
from gspr.sim.world import SimWorld

from bench._machine import command, load_average, machine

#: ground and road in gspr's classes; real labels are mapped to them by gspr.data.semantics (nuScenes-lidarseg:
#: 24 driveable surface -> road, 25 other flat and 27 terrain -> terrain, 26 sidewalk; SemanticKITTI: 40 road,
#: 44 parking and 60 lane marking -> road, 48 sidewalk, 49 other ground and 72 terrain -> terrain).
GROUND, ROAD = (Label.ROAD, Label.SIDEWALK, Label.TERRAIN), (Label.ROAD,)
#: real nuScenes keeps a placeholder point within this range (m) for firings without a return.
PLACEHOLDER_RANGE = 1.0
RANGE_BINS = np.arange(0.0, 102.0, 2.0)
HEIGHT_BINS = np.arange(-1.0, 8.01, 0.1)


@dataclass
class Scan:
    xyz: np.ndarray  # (N, 3) LiDAR frame
    intensity: np.ndarray  # (N,) on the unit's scale
    ground: np.ndarray  # (N,) bool
    road: np.ndarray  # (N,) bool
    lidar_to_ego: np.ndarray  # (4, 4)
    placeholders: int = 0  # real nuScenes: no-return firings stored near the sensor (dropped from xyz)


def _drop_placeholders(xyz, inten, labels):
    keep = np.linalg.norm(xyz, axis=1) >= PLACEHOLDER_RANGE
    return xyz[keep], inten[keep], labels[keep], int((~keep).sum())


def real_nuscenes(shared: Path, scene: str = "scene-0001") -> list[Scan]:
    mount = np.array(json.loads((shared / "nuscenes_mini_frame" / "frame.json").read_text())["lidar"]["lidar2ego"])
    root = shared / "real_nuscenes_lidar" / scene
    out = []
    for f in sorted((root / "velodyne").glob("*.bin")):
        pts = np.fromfile(f, np.float32).reshape(-1, 4)
        lab = NUSCENES_LIDARSEG.to_gspr(np.fromfile(root / "labels" / f.name.replace(".bin", ".label"), np.uint8))
        xyz, inten, lab, n0 = _drop_placeholders(pts[:, :3].astype(np.float64), pts[:, 3], lab)
        out.append(Scan(xyz, inten, np.isin(lab, GROUND), np.isin(lab, ROAD), mount, n0))
    return out


def real_kitti(shared: Path) -> list[Scan]:
    root = shared / "real_kitti_seq07_start"
    mount = np.eye(4)
    mount[2, 3] = 1.73  # the Velodyne above the road: ego on the road below it
    out = []
    for f in sorted((root / "velodyne").glob("*.bin")):
        pts = np.fromfile(f, np.float32).reshape(-1, 4)
        lab = SEMANTIC_KITTI.to_gspr(np.fromfile(root / "labels" / f.name.replace(".bin", ".label"), np.uint32))
        out.append(Scan(pts[:, :3].astype(np.float64), pts[:, 3], np.isin(lab, GROUND), np.isin(lab, ROAD), mount))
    return out


def simulated(cfg: SimConfig, frames: int) -> dict[str, tuple[list[Scan], float]]:
    """Scans of every traversal of ``cfg`` keyed by its LiDAR model name, with the mean seconds per frame."""
    world = SimWorld(cfg)
    out = {}
    for k in range(cfg.traversals):
        scans, t0 = [], time.perf_counter()
        with world.traversal(k) as sim:
            for i in range(frames):
                sf = sim.frame(i)
                pts = sf.frame.lidar
                out_lab = sf.lidar.label
                scans.append(Scan(pts[:, :3].astype(np.float64), pts[:, 3], np.isin(out_lab, GROUND),
                                  np.isin(out_lab, ROAD), sf.frame.lidar_to_ego))
            name = sim.lidar_cfg.name
        out[name] = (scans, (time.perf_counter() - t0) / frames)
    return out


def rings_of(xyz: np.ndarray, table_deg: np.ndarray) -> np.ndarray:
    """Nearest beam of each point by its elevation in the LiDAR frame."""
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    mid = (table_deg[1:] + table_deg[:-1]) / 2
    return np.searchsorted(mid, el)


def statistics(scans: list[Scan], unit: LidarConfig) -> dict:
    table = np.asarray(unit.elevations())
    xyz = np.concatenate([s.xyz for s in scans])
    ego = np.concatenate([s.xyz @ s.lidar_to_ego[:3, :3].T + s.lidar_to_ego[:3, 3] for s in scans])
    inten = np.concatenate([s.intensity for s in scans]).astype(np.float64) / unit.intensity_max
    rng = np.linalg.norm(xyz, axis=1)
    ground = np.concatenate([s.ground for s in scans])
    road = np.concatenate([s.road for s in scans])
    per_ring = np.bincount(rings_of(xyz, table), minlength=len(table)) / (len(scans) * unit.azimuth_steps)
    counts = np.array([len(s.xyz) for s in scans])
    return {
        "scans": len(scans),
        "points_per_scan": float(counts.mean()),
        "points_per_scan_range": [int(counts.min()), int(counts.max())],
        "no_return_placeholders_per_scan": float(np.mean([s.placeholders for s in scans])),
        "firings_per_scan": len(table) * unit.azimuth_steps,
        "return_rate": float(counts.mean() / (len(table) * unit.azimuth_steps)),
        "range_m_percentiles_10_50_90": [round(float(v), 2) for v in np.percentile(rng, [10, 50, 90])],
        "share_beyond_40m": float(np.mean(rng > 40)),
        "height_m_percentiles_5_50_95": [round(float(v), 2) for v in np.percentile(ego[:, 2], [5, 50, 95])],
        "ground_fraction": float(ground.mean()),
        "road_fraction": float(road.mean()),
        "road_height_m_median": float(np.median(ego[road, 2])) if road.any() else None,
        "intensity_percentiles_5_50_95": [round(float(v) * unit.intensity_max, 3) for v in np.percentile(inten, [5, 50, 95])],
        "range_hist": np.histogram(rng, RANGE_BINS)[0].tolist(),
        "height_hist": np.histogram(ego[:, 2], HEIGHT_BINS)[0].tolist(),
        "intensity_unit": inten.tolist()[:: max(1, len(inten) // 20000)],
        "returns_per_ring": [round(float(v), 4) for v in per_ring],
        "ring_elevation_deg": [round(float(v), 3) for v in table],
    }


#: the sets compared, in table order: (key, label, unit whose beam table assigns rings, real counterpart)
SETS = (
    ("real_nuscenes", "real nuScenes scene-0001 (HDL-32E)", "nuscenes", None),
    ("sim_nuscenes", "sim `nuscenes` (HDL-32E), real streets", "nuscenes", "real_nuscenes"),
    ("sim_hdl32e_flat", "sim `hdl32e`, flat town (the original setting)", "hdl32e", "real_nuscenes"),
    ("real_kitti", "real KITTI seq 07 (HDL-64E)", "kitti", None),
    ("sim_kitti", "sim `kitti` (HDL-64E), real streets", "kitti", "real_kitti"),
    ("sim_os128", "sim `os128` (128 beams), real streets", "os128", None),
)


def markdown(stats: dict, cmd: str) -> str:
    rows = ["| set | scans | points / scan | return rate | range p10 / p50 / p90 (m) | beyond 40 m | height p5 / p50 / p95 (m) "
            "| ground | road | road z (m) | intensity p5 / p50 / p95 |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, label, _, _ in SETS:
        s = stats[key]
        pts = f"{s['points_per_scan']:,.0f}"
        if s["no_return_placeholders_per_scan"]:
            pts += f" (+{s['no_return_placeholders_per_scan']:,.0f} no-return)"
        rz = "-" if s["road_height_m_median"] is None else f"{s['road_height_m_median']:+.3f}"
        rows.append(f"| {label} | {s['scans']} | {pts} | {s['return_rate']:.2f} | "
                    f"{' / '.join(f'{v:.1f}' for v in s['range_m_percentiles_10_50_90'])} | {s['share_beyond_40m']:.1%} | "
                    f"{' / '.join(f'{v:.2f}' for v in s['height_m_percentiles_5_50_95'])} | {s['ground_fraction']:.1%} | "
                    f"{s['road_fraction']:.1%} | {rz} | {' / '.join(f'{v:g}' for v in s['intensity_percentiles_5_50_95'])} |")
    return "\n".join([f"Written by `{cmd}`.", "", *rows, ""])


def figure(stats: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    style = {"real_nuscenes": ("k", "-"), "sim_nuscenes": ("tab:blue", "-"), "sim_hdl32e_flat": ("tab:blue", ":"),
             "real_kitti": ("tab:red", "-"), "sim_kitti": ("tab:orange", "-"), "sim_os128": ("tab:green", "-")}
    fig, ax = plt.subplots(2, 3, figsize=(16, 9))
    centres_r = (RANGE_BINS[1:] + RANGE_BINS[:-1]) / 2
    centres_h = (HEIGHT_BINS[1:] + HEIGHT_BINS[:-1]) / 2
    for key, label, _, _ in SETS:
        s, (c, ls) = stats[key], style[key]
        r = np.asarray(s["range_hist"], float)
        ax[0, 0].plot(centres_r, r / r.sum() / np.diff(RANGE_BINS), color=c, ls=ls, label=label)
        h = np.asarray(s["height_hist"], float)
        ax[0, 1].plot(centres_h, h / h.sum() / np.diff(HEIGHT_BINS), color=c, ls=ls, label=label)
        ax[0, 2].plot(s["ring_elevation_deg"], s["returns_per_ring"], color=c, ls=ls, marker=".", ms=3, label=label)
        v = np.sort(np.asarray(s["intensity_unit"]))
        ax[1, 0].plot(v, np.linspace(0, 1, len(v)), color=c, ls=ls, label=label)
    ax[0, 0].set(xlabel="range (m)", ylabel="density", title="range", yscale="log", ylim=(1e-4, None))
    ax[0, 1].set(xlabel="height above the road, ego frame (m)", ylabel="density", title="height", yscale="log", ylim=(1e-4, None))
    ax[0, 2].set(xlabel="beam elevation (deg)", ylabel="share of firings that return", title="returns per ring", ylim=(0, 1.05))
    ax[1, 0].set(xlabel="intensity / unit maximum (nuScenes 255, KITTI 0.99)", ylabel="CDF", title="intensity",
                 xscale="symlog", xlim=(0, 1))
    keys = [k for k, *_ in SETS]
    colours = [style[k][0] for k in keys]
    y = np.arange(len(keys))
    ax[1, 1].barh(y, [stats[k]["points_per_scan"] for k in keys], color=colours)
    ax[1, 1].set(yticks=y, yticklabels=[k.replace("_", " ") for k in keys], xlabel="points per scan", title="points per scan")
    ax[1, 1].invert_yaxis()
    ax[1, 2].barh(y - 0.2, [stats[k]["ground_fraction"] for k in keys], 0.4, color=colours, label="ground")
    ax[1, 2].barh(y + 0.2, [stats[k]["road_fraction"] for k in keys], 0.4, color=colours, alpha=0.45, label="road")
    ax[1, 2].set(yticks=y, yticklabels=[k.replace("_", " ") for k in keys], xlabel="share of points",
                 title="ground (solid) and road (light) fraction", xlim=(0, 1))
    ax[1, 2].invert_yaxis()
    ax[0, 0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path("../shared/data"), help="the shared real data")
    ap.add_argument("--frames", type=int, default=8, help="simulated scans per LiDAR model")
    ap.add_argument("--town", default="small", choices=sorted(TOWN_PRESETS))
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--figure", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args()

    load_before = load_average()
    base = SimConfig()
    town = TOWN_PRESETS[args.town]
    streets = with_real_streets(town)
    tiny_cameras = replace(base.rig, width=32, height=18)  # the LiDAR is what is compared
    real_cfg = SimConfig(seed=args.seed, traversals=3, frames=args.frames, town=streets, rig=tiny_cameras,
                         traversal=replace(base.traversal, lidar_models=SENSOR_MIX,
                                           conditions=("day_clear",)))
    flat_cfg = SimConfig(seed=args.seed, traversals=1, frames=args.frames, town=town, rig=tiny_cameras,
                         traversal=replace(base.traversal, conditions=("day_clear",)))
    t0 = time.perf_counter()
    sim = simulated(real_cfg, args.frames)
    sim_flat = simulated(flat_cfg, args.frames)
    scans = {"real_nuscenes": real_nuscenes(args.shared), "real_kitti": real_kitti(args.shared),
             "sim_nuscenes": sim["nuscenes"][0], "sim_kitti": sim["kitti"][0], "sim_os128": sim["os128"][0],
             "sim_hdl32e_flat": sim_flat["hdl32e"][0]}
    stats = {key: statistics(scans[key], LIDAR_MODELS[unit]) for key, _, unit, _ in SETS}
    wall = time.perf_counter() - t0

    cmd = command()
    for key, label, _, _ in SETS:
        s = stats[key]
        print(f"{label:52s} {s['points_per_scan']:9,.0f} pts  range p50 {s['range_m_percentiles_10_50_90'][1]:5.1f} m  "
              f"ground {s['ground_fraction']:.1%}  road {s['road_fraction']:.1%}  intensity p50 "
              f"{s['intensity_percentiles_5_50_95'][1]:g}")
    print(f"{wall:.1f} s in all")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown(stats, cmd))
    if args.figure:
        figure(stats, args.figure)
    if args.json:
        report = {"command": cmd, "machine": machine(), "load_average_before": load_before,
                  "load_average_after": load_average(), "wall_s": round(wall, 1),
                  "sim_seconds_per_frame": {k: round(v[1], 3) for k, v in {**sim, **sim_flat}.items()},
                  "config": {"town": args.town, "seed": args.seed, "frames": args.frames,
                             "streets": {k: getattr(streets.roads, k) for k in ("kerb_height", "boulevard_fraction", "road_crown",
                                                                                 "slope_grade")}},
                  "sets": {k: {kk: vv for kk, vv in v.items() if kk != "intensity_unit"} for k, v in stats.items()}}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
