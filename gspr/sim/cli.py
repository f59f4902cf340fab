"""``gspr sim``: generate a synthetic multi-traversal driving dataset (also ``python -m gspr.sim``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import typer
from rich.console import Console

app = typer.Typer(add_completion=False, help="Synthetic multi-traversal driving data.")
err_console = Console(stderr=True, soft_wrap=True)


def sim(
    out: Path = typer.Option(..., "--out", help="dataset directory to write (must be empty unless --overwrite)"),
    seed: int = typer.Option(0, "--seed", min=0, help="town and traversal seed; the same seed gives the same files"),
    traversals: int = typer.Option(3, "--traversals", min=1, help="drives through the town"),
    frames: int = typer.Option(40, "--frames", min=1, help="key frames per traversal (0.5 s apart)"),
    width: int = typer.Option(320, "--width", help="camera image width (nuScenes 1600)"),
    height: int = typer.Option(180, "--height", help="camera image height (nuScenes 900)"),
    town: str = typer.Option("default", "--town", help="town size preset: tiny, small, default, large"),
    conditions: str = typer.Option("", "--conditions",
                                   help="comma-separated conditions cycled over traversals (default: day_clear,night,"
                                        "rain,dusk,fog,day_overcast)"),
    lidar: str = typer.Option("", "--lidar",
                              help="comma-separated LiDAR models cycled over traversals (hdl32e, nuscenes, kitti, "
                                   "os128) or 'mix' for nuscenes,kitti,os128; default: the original hdl32e for all"),
    streets: bool = typer.Option(False, "--streets", help="real-street options: 15 cm kerbs, medians, 3 % slopes"),
    encoding: str = typer.Option("jpeg", "--encoding", help="image storage: jpeg, png or raw"),
    preview: bool = typer.Option(False, "--preview", help="also write DIR/preview.png: one place in several traversals"),
    preview_scale: float = typer.Option(1.0, "--preview-scale", min=0.1, max=1.0, help="size of the preview picture"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace a gspr dataset already in --out"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Render a procedural town's traversals (six cameras, a LiDAR, boxes, labels, poses) to DIR."""
    from gspr.sim.config import SENSOR_MIX, TOWN_PRESETS, SimConfig, SimConfigError, with_real_streets
    from gspr.sim.generate import generate

    if town not in TOWN_PRESETS:
        _fail(f"--town: unknown preset {town!r}; one of {', '.join(TOWN_PRESETS)}")
    base = SimConfig()
    trav = base.traversal
    if conditions:
        trav = replace(trav, conditions=tuple(c.strip() for c in conditions.split(",") if c.strip()))
    if lidar:
        models = SENSOR_MIX if lidar.strip() == "mix" else tuple(m.strip() for m in lidar.split(",") if m.strip())
        trav = replace(trav, lidar_models=models)
    town_cfg = with_real_streets(TOWN_PRESETS[town]) if streets else TOWN_PRESETS[town]
    cfg = SimConfig(seed=seed, traversals=traversals, frames=frames, town=town_cfg,
                    rig=replace(base.rig, width=width, height=height, image_encoding=encoding), traversal=trav)
    try:
        cfg.validate()
    except SimConfigError as exc:
        option = {"rig.width": "--width", "rig.height": "--height", "rig.image_encoding": "--encoding",
                  "traversal.conditions": "--conditions", "traversal.lidar_models": "--lidar"}.get(exc.field, exc.field)
        _fail(f"{option}: {exc.message}")
    try:
        summary = generate(cfg, out, progress=not quiet, preview=preview, preview_scale=preview_scale,
                           overwrite=overwrite, console=err_console)
    except FileExistsError as exc:
        _fail(str(exc))
    for t in summary.traversals:
        revisit = f"  revisits traversal_00: {t['revisit_fraction']:.0%} of frames within 9 m" if "revisit_fraction" in t else ""
        typer.echo(f"{t['name']}: {t['frames']} frames, {t['condition']}, {t['lidar']}, "
                   f"{'reversed' if t['reversed'] else 'forward'}{revisit}")
    typer.echo(f"wrote {summary.root}" + (f" and {summary.preview}" if summary.preview else ""))


def _fail(message: str) -> None:
    err_console.print(f"[red]error:[/red] {message}")
    raise typer.Exit(2)


app.command("sim")(sim)


def main() -> None:
    typer.run(sim)


if __name__ == "__main__":
    main()
