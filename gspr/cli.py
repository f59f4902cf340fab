"""The ``gspr`` console command. Each job is a subcommand; heavy imports happen inside the commands so that
``gspr --help`` stays fast."""

from __future__ import annotations

import os
from collections import Counter
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

# Idle OpenMP threads sleep instead of spinning; spinning made torch and the MGS kernels 3-20x slower on a busy
# two-core machine. Must be set before torch starts its OpenMP runtime.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True, help="GSPR place recognition: data, MGS, descriptors, service.")
console = Console()
err_console = Console(stderr=True, soft_wrap=True)
eval_app = typer.Typer(add_completion=False, no_args_is_help=True,
                       help="Evaluation: run (AR@N of every method on a dataset), table, split, score.")


#: --debug: expected failures show their traceback instead of one line
_DEBUG = {"on": False}


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="show the traceback of an expected error")) -> None:
    """GSPR place recognition: data, MGS, descriptors, service."""
    _DEBUG["on"] = debug


@contextmanager
def reading(path: Path) -> Iterator[None]:
    """Expected failures while reading or describing ``path`` (a corrupt image, a truncated scan, cut JSON, a
    window without cameras) as one line naming the file, exit status 2; ``gspr --debug`` shows the traceback."""
    try:
        yield
    except (ValueError, OSError, KeyError, EOFError) as exc:  # JSON, codec, loader and calibration errors
        if _DEBUG["on"]:
            raise
        message = str(exc) or type(exc).__name__
        if isinstance(exc, KeyError):
            message = f"missing {message}"
        from rich.markup import escape

        named = str(path) in message
        err_console.print(f"[red]error:[/red] {escape(message if named else f'{path}: {message}')}", highlight=False)
        raise typer.Exit(2) from None


@app.command()
def info(
    path: Path = typer.Argument(..., exists=True, help="a recording (gspr dataset, nuScenes frame/devkit dir, KITTI or "
                                                      "LiDAR sequence) or a window file (.msgpack/.json)"),
    window_size: int = typer.Option(1, "--window-size", "-w", min=1, help="frames per window"),
    limit: int = typer.Option(3, help="windows to summarise"),
) -> None:
    """Summarise the windows of a recording: cameras, image sizes, LiDAR points, boxes by class."""
    from gspr.data.loaders import detect_format, open_windows

    with reading(path):
        if path.is_file():  # one window in the wire format, as gspr describe and the service read it
            console.print(f"[bold]{path}[/bold]: wire window")
            _print_window(load_window(path, 0, window_size))
            return
        fmt = detect_format(path)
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
    without: str = typer.Option("", help="MGS strategies switched off, comma-separated (the paper's ablations): "
                                         "lidar-init, dome, static-mask, dynamic-mask"),
) -> None:
    """Fit every window's Gaussians (MGS) and cache its voxel rows for training and evaluation; resumable."""
    from gspr.pipeline import PRESETS, without_strategies
    from gspr.prepare import prepare_cache

    if preset not in PRESETS:
        err_console.print(f"[red]error:[/red] --preset: unknown {preset!r}; one of {sorted(PRESETS)}")
        raise typer.Exit(2)
    try:
        pipeline = without_strategies(PRESETS[preset], tuple(w for w in without.split(",") if w))
    except ValueError as exc:
        err_console.print(f"[red]error:[/red] --{exc}")
        raise typer.Exit(2) from None
    try:
        s = prepare_cache(list(data), cache, pipeline, workers, window_size, stride)
    except ValueError as exc:  # a cache of another pipeline
        err_console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    stages = ", ".join(f"{k} {v:.2f}s" for k, v in s.stage_seconds.items())
    console.print(f"{s.windows} windows: {s.done_before} cached before, {s.computed} computed in {s.seconds:.0f}s "
                  f"({s.mean_window_seconds:.2f}s of worker time per window: {stages})")


def load_window(path: Path, index: int, window_size: int):
    """A window from a wire file (.msgpack / .json) or the ``index``-th window of a recording."""
    from itertools import islice

    from gspr.data.codec import decode_window
    from gspr.data.loaders import open_windows

    if path.is_file():
        fmt = "json" if path.suffix == ".json" else "msgpack"
        return decode_window(path.read_bytes(), fmt)
    window = next(islice(open_windows(path, size=window_size), index, None), None)
    if window is None:
        raise ValueError(f"{path} has no window number {index} (of size {window_size})")
    return window.validate()


def _progress_bar(description: str):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                   TimeElapsedColumn(), console=console)
    task = bar.add_task(description, total=1.0)
    return bar, lambda fraction, message: bar.update(task, completed=fraction, description=message)


WINDOW_HELP = "a window file (.msgpack/.json wire format) or a recording directory"


@app.command()
def fit(
    window_path: Path = typer.Argument(..., exists=True, help=WINDOW_HELP),
    out: Path = typer.Option(..., "--out", help="the fitted scene, a standard 3D-GS .ply"),
    preset: str = typer.Option("fast-cpu", help="pipeline preset: fast-cpu, paper"),
    index: int = typer.Option(0, "--window", min=0, help="which window of a recording (its number)"),
    window_size: int = typer.Option(3, min=1, help="frames per window when reading a recording"),
    views_png: Path | None = typer.Option(None, "--png", help="rendered vs real views (default: OUT with .png)"),
) -> None:
    """Fit a window's Gaussians (MGS) and write them as .ply, with a PNG of rendered vs real views."""
    from gspr.mgs.ply import write_ply
    from gspr.mgs.render_views import masked_l1, write_comparison
    from gspr.pipeline import PRESETS, build_scene, to_train_views

    if preset not in PRESETS or PRESETS[preset].fit is None:
        err_console.print(f"[red]error:[/red] --preset: {preset!r} is not a fitting preset (fast-cpu, paper)")
        raise typer.Exit(2)
    config = PRESETS[preset]
    bar, update = _progress_bar("fit")
    with reading(window_path):
        window = load_window(window_path, index, window_size)
        with bar:
            result = build_scene(window, config, update)
    write_ply(out, result.scene)
    png = views_png or out.with_suffix(".png")
    views = to_train_views(window, config)
    write_comparison(png, result.scene, views, config.fit)
    before, after = masked_l1(result.initial, views), masked_l1(result.scene, views)
    console.print(f"{out}: {len(result.scene)} Gaussians; masked L1 over all {len(views)} views {before:.4f} -> "
                  f"{after:.4f} ({before / after:.2f}x lower); "
                  f"{', '.join(f'{k} {v:.2f}s' for k, v in result.timings.items())}; views: {png}")


@app.command()
def describe(
    window_path: Path = typer.Argument(..., exists=True, help=WINDOW_HELP),
    model: Path | None = typer.Option(None, "--model", help="descriptor model (default: the shipped one)"),
    preset: str = typer.Option("fast-cpu", help="pipeline preset: fast-cpu, paper, lidar-only"),
    index: int = typer.Option(0, "--window", min=0, help="which window of a recording (its number)"),
    window_size: int = typer.Option(3, min=1, help="frames per window when reading a recording"),
    out: Path | None = typer.Option(None, "--out", help="write the descriptor as .npy (else print it)"),
) -> None:
    """Compute a window's 256-d descriptor (MGS + GDG)."""
    import numpy as np

    from gspr.pipeline import Pipeline

    try:
        pipeline = Pipeline.load(preset, model)
    except ValueError as exc:
        err_console.print(f"[red]error:[/red] --{exc}")
        raise typer.Exit(2) from None
    bar, update = _progress_bar("describe")
    with reading(window_path):
        window = load_window(window_path, index, window_size)
        with bar:
            result = pipeline.describe(window, update)
    if out is not None:
        np.save(out, result.descriptor)
        console.print(f"{out}: descriptor ({result.descriptor.shape[0]},)")
    else:
        console.print(np.array2string(result.descriptor, precision=5, separator=", ", max_line_width=120))
    console.print(f"{result.n_gaussians} Gaussians; " + ", ".join(f"{k} {v:.2f}s" for k, v in result.timings.items()))
    console.print(f"model {pipeline.model_id} (send it as model_id with the descriptor)")


@app.command()
def export(
    window_path: Path = typer.Argument(..., exists=True, help=WINDOW_HELP),
    out: Path = typer.Option(..., "--out", help="the window in the wire format: .msgpack (reference) or .json"),
    index: int = typer.Option(0, "--window", min=0, help="which window of a recording (its number)"),
    window_size: int = typer.Option(3, min=1, help="frames per window when reading a recording"),
    query: bool = typer.Option(False, "--query", help="poses relative to the current frame, as a query sends them"),
) -> None:
    """Write a window in the reference wire encoding, so that an integrator can compare bytes with their own."""
    from gspr.data.codec import encode_window

    with reading(window_path):
        window = load_window(window_path, index, window_size)
    if query:
        window = window.as_query()
    fmt = "json" if out.suffix == ".json" else "msgpack"
    out.write_bytes(encode_window(window, fmt))
    console.print(f"{out}: window {window.window_id} ({len(window.frames)} frames, {window.pose_kind} poses, "
                  f"{fmt}, {out.stat().st_size} bytes)")


@app.command()
def ingest(
    path: Path = typer.Argument(..., exists=True, file_okay=False,
                                help="a recording: gspr dataset, nuScenes devkit dir, KITTI or LiDAR sequence"),
    server: str = typer.Option(..., "--server", help="the service's URL, e.g. http://127.0.0.1:8000"),
    map_name: str = typer.Option(..., "--map", help="map to ingest into (created if missing)"),
    traversal: str = typer.Option(..., "--traversal", help="traversal of the map (created, or resumed)"),
    api_key: str = typer.Option(..., "--api-key", envvar="GSPR_API_KEY", help="an admin key [GSPR_API_KEY]"),
    source_traversal: str | None = typer.Option(None, help="which traversal or scene of a recording with several"),
    role: str = typer.Option("database", help="database (searchable places) or query (kept to evaluate recall)"),
    window_size: int = typer.Option(3, min=1, help="frames per window"),
    wait: bool = typer.Option(True, help="follow the server describing the windows until all are done"),
    jobs: Path | None = typer.Option(None, help="append each window's job id to this JSON-lines file"),
) -> None:
    """Upload a recording's windows into a traversal; resumable (windows already received are skipped)."""
    import json

    import httpx
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from gspr.client import ApiError, Client
    from gspr.ingest import IngestPlan, upload, wait_described

    plan = IngestPlan(path, map_name, traversal, source_traversal, window_size, role)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("ETA"),
               TimeRemainingColumn())
    log = open(jobs, "a") if jobs is not None else None
    try:
        with Client(server, api_key) as client:
            client.create_map(map_name, exist_ok=True)
            with Progress(*columns, console=console) as bar:
                task = bar.add_task(f"upload {traversal}", total=None)

                def uploaded(done: int, total: int, accepted) -> None:
                    bar.update(task, completed=done, total=total)
                    if accepted is not None:
                        note = "" if accepted.created else " (received before)"
                        bar.console.print(f"window {accepted.window_index}: job {accepted.job_id}{note}")
                        if log is not None:
                            log.write(json.dumps({"window_index": accepted.window_index,
                                                  "job_id": accepted.job_id}) + "\n")

                report = upload(client, plan, uploaded)
            console.print(f"{traversal}: {report.windows} windows, {report.skipped} received before, "
                          f"{len(report.uploaded)} uploaded")
            if wait:
                with Progress(*columns, console=console) as bar:
                    task = bar.add_task(f"describe {traversal}", total=None)
                    final = wait_described(client, plan,
                                           lambda done, total, _: bar.update(task, completed=done, total=total))
                for failed in final.failed_windows:
                    err_console.print(f"window {failed['window_index']} failed: {failed['error']}")
                console.print(f"{traversal}: {final.places} places described, {final.windows['failed']} failed")
                if final.windows["failed"]:
                    raise typer.Exit(1)
    except (ApiError, ValueError, httpx.HTTPError) as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    finally:
        if log is not None:
            log.close()


@eval_app.command("run")
def eval_command(
    data: Path = typer.Option(..., "--data", exists=True, file_okay=False,
                              help="gspr dataset with several traversals, or a directory of real drives (one "
                                   "recording per sub-directory: LiDAR sequence, KITTI odometry, nuScenes devkit)"),
    out: Path = typer.Option(..., "--out", help="report directory (report.json, table.md, PNGs, split.json)"),
    cache: Path = typer.Option(..., "--cache", help="scene cache root for this dataset (one cache per preset)"),
    methods: str = typer.Option("gspr,scancontext", help="comma-separated: gspr, gspr-l, lidar-only, scancontext, panorama (image-only)"),
    model: Path | None = typer.Option(None, "--model", help="gspr descriptor model (default: the shipped one)"),
    lidar_model: Path | None = typer.Option(None, "--lidar-model",
                                            help="model for the lidar-only method (default: the shipped one)"),
    gspr_l_model: Path | None = typer.Option(None, "--gspr-l-model", help="model for the gspr-l method (none is "
                                             "shipped: train one with gspr train --network gspr-l)"),
    db_traversals: str | None = typer.Option(None, help="comma-separated database traversals (default: the first)"),
    query_traversals: str | None = typer.Option(None, help="comma-separated query traversals (default: all others)"),
    lidar_to_ego: Path | None = typer.Option(None, "--lidar-to-ego", exists=True, dir_okay=False,
                                             help="LiDAR -> ego extrinsic for drives that carry none (12/16 numbers, "
                                                  "or a JSON with lidar_to_ego / lidar.lidar2ego)"),
    boxes: bool = typer.Option(True, "--boxes/--no-boxes",
                               help="use the recording's annotated boxes (box erasing); --no-boxes describes windows "
                                    "as a vehicle uploads them, without ground-truth annotations"),
    db_spacing: float = typer.Option(3.0, min=0.01, help="database thinning, metres (GSPR: 3; 0.1 keeps every keyframe)"),
    query_spacing: float = typer.Option(9.0, min=0.01, help="query thinning, metres (GSPR: 9; 0.1 keeps every keyframe)"),
    workers: int = typer.Option(2, min=1, help="MGS worker processes for windows not yet cached"),
    without: str = typer.Option("", help="fit the learned methods' scenes with these MGS strategies off, as "
                                         "gspr prepare --without (an ablation row)"),
    verify: bool = typer.Option(False, "--verify", help="register the first (learned) method's top-k geometrically "
                                "and report recall before/after, pose error and the match verdicts (verify.md)"),
    verify_k: int = typer.Option(10, "--verify-k", min=1, help="candidates verified per query"),
    neighbours: int = typer.Option(4, "--neighbours", min=0, help="map places near the best verified poses "
                                   "registered too (gspr.verify's neighbour search; 0: off)"),
    verify_thresholds: Path | None = typer.Option(None, "--verify-thresholds", exists=True, dir_okay=False,
                                                  help="verify_thresholds.json of a calibration run"),
    calibrate: bool = typer.Option(False, "--calibrate", help="write verify_thresholds.json calibrated on this "
                                   "dataset (validation data only)"),
    unmapped_data: Path | None = typer.Option(None, "--unmapped-data", exists=True, file_okay=False,
                                              help="a town not in the map: its queries should come back unknown"),
    unmapped_cache: Path | None = typer.Option(None, "--unmapped-cache", help="scene cache root of --unmapped-data"),
) -> None:
    """AR@1/5/10 (9 m and 18 m) and max F1 of each method on a dataset, in the paper's table layout."""
    import shlex
    import sys

    from gspr.eval.run import EvalRunConfig, evaluate_dataset
    from gspr.eval.report import markdown_table
    from gspr.eval.splits import SplitConfig
    from gspr.pipeline import DEFAULT_MODELS

    models = {"gspr": model or DEFAULT_MODELS["fast-cpu"], "lidar-only": lidar_model or DEFAULT_MODELS["lidar-only"]}
    if gspr_l_model is not None:
        models["gspr-l"] = gspr_l_model
    config = EvalRunConfig(
        methods=tuple(m.strip() for m in methods.split(",") if m.strip()), models=models,
        database_traversals=tuple(db_traversals.split(",")) if db_traversals else None,
        query_traversals=tuple(query_traversals.split(",")) if query_traversals else None,
        lidar_to_ego=lidar_to_ego, boxes=boxes, workers=workers,
        split=SplitConfig(db_spacing_m=db_spacing, query_spacing_m=query_spacing),
        without=tuple(w for w in without.split(",") if w),
        verify=_verify_eval_config(verify, verify_k, neighbours, verify_thresholds, calibrate, unmapped_data,
                                   unmapped_cache),
    )
    command = "gspr " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    try:
        run = evaluate_dataset(data, out, cache, config, command)
    except ValueError as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    console.print(f"{run.split.name}: {run.split.num_database} database, {run.split.num_queries} queries")
    typer.echo(markdown_table(run.result))
    console.print(f"report: {run.files.json.parent}")


def _verify_eval_config(verify: bool, k: int, neighbours: int, thresholds: Path | None, calibrate: bool,
                        unmapped_data: Path | None, unmapped_cache: Path | None):
    if not verify:
        return None
    from gspr.eval.verify import VerifyEvalConfig
    from gspr.verify import VerifyConfig

    if (unmapped_data is None) != (unmapped_cache is None):
        err_console.print("[red]error:[/red] --unmapped-data and --unmapped-cache go together")
        raise typer.Exit(2)
    unmapped = (unmapped_data, unmapped_cache) if unmapped_data is not None else None
    return VerifyEvalConfig(verify=VerifyConfig(top_k=k, neighbours=neighbours), thresholds=thresholds,
                            calibrate=calibrate, unmapped=unmapped)


@eval_app.command("table")
def eval_table_command(
    reports: list[Path] = typer.Argument(..., exists=True, file_okay=False, help="report directories of gspr eval run"),
    out: Path = typer.Option(..., "--out", help="markdown file to write"),
    title: str = typer.Option("Ablations", help="heading of the table"),
    pool: bool = typer.Option(False, help="reports of different splits (towns): each method's top-1 hits per "
                              "split and its recall pooled over them"),
) -> None:
    """Merge the rows of several gspr eval run reports of one split into one table (an ablation study), or with
    --pool, one method per row over several towns."""
    import json

    from gspr.eval.report import merged_table, pooled_table

    payloads = []
    for report in reports:
        try:
            payloads.append(json.loads((report / "report.json").read_text()))
        except (OSError, ValueError) as exc:
            err_console.print(f"[red]error:[/red] reports: {report} has no readable report.json ({exc})")
            raise typer.Exit(2) from None
    try:
        table = pooled_table(payloads) if pool else merged_table(payloads)
    except (ValueError, KeyError) as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(f"# {title}\n\n{table}")
    typer.echo(table)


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
    from gspr.eval.cli import score_command, split_command
    from gspr.gdg.cli import app as gdg_app
    from gspr.gdg.cli import train_command
    from gspr.mgs.cli import app as mgs_app
    from gspr.sim.cli import sim
    from gspr_service.cli import demo, serve

    app.command("sim")(sim)
    app.command("serve")(serve)
    app.command("demo")(demo)
    app.command("train")(train_command)
    eval_app.command("split")(split_command)
    eval_app.command("score")(score_command)
    app.add_typer(eval_app, name="eval")
    app.add_typer(mgs_app, name="mgs")
    app.add_typer(gdg_app, name="gdg")


_mount_subcommands()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
