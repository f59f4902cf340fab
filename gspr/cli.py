"""The ``gspr`` console command. Each job is a subcommand; heavy imports happen inside the commands so that
``gspr --help`` stays fast."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="GSPR place recognition: data, MGS, descriptors, service.")
console = Console()
err_console = Console(stderr=True, soft_wrap=True)


@app.callback()
def _root() -> None:
    """GSPR place recognition: data, MGS, descriptors, service."""


@app.command()
def info(
    path: Path = typer.Argument(..., exists=True, help="a recording: gspr dataset, nuScenes frame/devkit dir, KITTI sequence"),
    window_size: int = typer.Option(1, "--window-size", "-w", min=1, help="frames per window"),
    limit: int = typer.Option(3, help="windows to summarise"),
) -> None:
    """Summarise the windows of a recording: cameras, image sizes, LiDAR points, boxes by class."""
    from gspr.data.loaders import detect_format, open_windows

    try:
        fmt = detect_format(path)
    except ValueError as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    console.print(f"[bold]{path}[/bold]: {fmt}")
    for n, window in enumerate(open_windows(path, size=window_size)):
        if n >= limit:
            console.print(f"... (stopped after {limit} windows; --limit to see more)")
            break
        window.validate()
        _print_window(window)


@app.command()
def prepare(
    data: list[Path] = typer.Option(..., "--data", exists=True, file_okay=False, help="gspr dataset(s) to fit"),
    cache: Path = typer.Option(..., "--cache", help="scene cache directory (created; resumed if it exists)"),
    preset: str = typer.Option("fast-cpu", help="pipeline preset: fast-cpu, paper, lidar-only"),
    workers: int = typer.Option(2, min=1, help="worker processes (one thread each)"),
    window_size: int = typer.Option(3, min=1, help="frames per window"),
    stride: int = typer.Option(1, min=1, help="use every STRIDE-th window"),
) -> None:
    """Fit every window's Gaussians (MGS) and cache its voxel rows for training and evaluation; resumable."""
    from gspr.pipeline import PRESETS
    from gspr.prepare import prepare_cache

    if preset not in PRESETS:
        err_console.print(f"[red]error:[/red] --preset: unknown {preset!r}; one of {sorted(PRESETS)}")
        raise typer.Exit(2)
    s = prepare_cache(list(data), cache, preset, workers, window_size, stride)
    stages = ", ".join(f"{k} {v:.2f}s" for k, v in s.stage_seconds.items())
    console.print(f"{s.windows} windows: {s.done_before} cached before, {s.computed} computed in {s.seconds:.0f}s "
                  f"({s.mean_window_seconds:.2f}s of worker time per window: {stages})")


def _print_window(window) -> None:
    cur = window.current_frame
    x, y = window.pose[:2, 3]
    console.print(
        f"\n[bold]window {window.window_id}[/bold]  frames={len(window.frames)}  current={window.current}  "
        f"poses={window.pose_kind}  position=({x:.2f}, {y:.2f})  t={cur.timestamp:.3f}"
    )
    cams = Table("camera", "image (W x H)", "fx", "fy", "cx", "cy", "labels", title="cameras (current frame)")
    for c in cur.cameras:
        cams.add_row(c.name, f"{c.width} x {c.height}", *(f"{v:.1f}" for v in (c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2])),
                     "yes" if c.labels is not None else "no")
    console.print(cams)
    console.print(f"LiDAR: {sum(f.lidar.shape[0] for f in window.frames)} points over the window "
                  f"({cur.lidar.shape[0]} in the current frame, {cur.lidar.shape[1]} columns)")
    counts = Counter(cur.boxes.label)
    moving = Counter(lab for lab, m in zip(cur.boxes.label, cur.boxes.moving) if m)
    boxes = Table("class", "boxes", "moving", title=f"boxes (current frame): {len(cur.boxes)}")
    for label, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
        boxes.add_row(label, str(n), str(moving.get(label, 0)))
    console.print(boxes)


def _mount_subcommands() -> None:
    from gspr.mgs.cli import app as mgs_app
    from gspr.sim.cli import sim

    app.command("sim")(sim)
    app.add_typer(mgs_app, name="mgs")


_mount_subcommands()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
