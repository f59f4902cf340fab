"""``gspr serve`` and ``gspr demo``: typer commands, wired into the main ``gspr`` app as subcommands."""

from __future__ import annotations

import secrets
import tempfile
import time
from pathlib import Path
from typing import Optional

import typer

#: camera resolution of the demo's simulated drive (small, so that describing a window is quick on a CPU).
DEMO_IMAGE_SIZE = (320, 180)

app = typer.Typer(add_completion=False, no_args_is_help=True, help="The gspr retrieval service.")


def _settings(**overrides):
    """Settings from the environment, overridden by the options given; bad values name the setting."""
    from pydantic import ValidationError

    from gspr_service.core.config import Settings

    try:
        return Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        first = exc.errors()[0]
        name = ".".join(str(p) for p in first["loc"])
        raise typer.BadParameter(f"{name} (option or GSPR_{name.upper()}): {first['msg']}") from None


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", help="interface to listen on"),
    port: int = typer.Option(8000, help="TCP port"),
    data_dir: Optional[Path] = typer.Option(None, help="where the embedded SQLite database lives [GSPR_DATA_DIR]"),
    database_url: Optional[str] = typer.Option(None, help="SQLAlchemy URL, e.g. postgresql+psycopg://... "
                                                          "[GSPR_DATABASE_URL]"),
    executor: Optional[str] = typer.Option(None, help="local (process pool) or ray [GSPR_EXECUTOR]"),
    workers: Optional[int] = typer.Option(None, min=1, help="worker processes / concurrent Ray tasks"),
    preset: Optional[str] = typer.Option(None, help="pipeline preset: paper, fast-cpu, lidar-only [fast-cpu]"),
    model: Optional[Path] = typer.Option(None, help="model weights (default: the shipped model)"),
    index: Optional[str] = typer.Option(None, help="auto, exact, hnsw or pgvector"),
    log_level: str = typer.Option("info", help="uvicorn log level"),
) -> None:
    """Run the HTTP API with its dispatcher and workers. Defaults: SQLite under ./data, a local process pool."""
    import uvicorn

    from gspr_service.main import create_app

    settings = _settings(data_dir=data_dir, database_url=database_url, executor=executor, workers=workers,
                         pipeline_preset=preset, model_path=model, index_kind=index)
    if not settings.client_keys and not settings.admin_keys:
        typer.echo("warning: no GSPR_CLIENT_KEYS / GSPR_ADMIN_KEYS set: every request will get 401", err=True)
    uvicorn.run(create_app(settings), host=host, port=port, log_level=log_level)


@app.command()
def demo(
    dataset: Optional[Path] = typer.Option(None, exists=True, file_okay=False,
                                           help="a gspr dataset with two traversals of one route; default: "
                                                "simulate a small one with gspr.sim"),
    map_traversal: Optional[str] = typer.Option(None, help="traversal that becomes the map (default: the first)"),
    query_traversal: Optional[str] = typer.Option(None, help="traversal to query with (default: the second)"),
    frames: int = typer.Option(12, min=3, help="key frames per simulated traversal (without --dataset)"),
    seed: int = typer.Option(0, min=0, help="simulator seed (without --dataset)"),
    queries: int = typer.Option(3, min=1, help="windows to query one by one and print"),
    k: int = typer.Option(5, min=1, help="places per query"),
    preset: str = typer.Option("fast-cpu", help="pipeline preset (the shipped model is trained on fast-cpu scenes: "
                                                 "400 fit iterations at 160 px, about 4-8 s per window here)"),
    model: Optional[Path] = typer.Option(None, exists=True, dir_okay=False, help="model weights (default: shipped)"),
    workers: int = typer.Option(2, min=1, help="worker processes"),
    timeout: float = typer.Option(3600.0, help="give up after this many seconds"),
    keep_serving: bool = typer.Option(False, help="keep the server up afterwards to open the dashboard"),
) -> None:
    """Start a server, ingest one traversal as the map, query another, print top-k places and AR@1/5/10."""
    import numpy as np

    from gspr.client import ApiError, Client
    from gspr.data.dataset import Dataset
    from gspr_service.background import BackgroundServer
    from gspr_service.main import create_app

    root = Path(tempfile.mkdtemp(prefix="gspr-demo-"))
    if dataset is None:
        dataset = simulate_demo_town(root / "sim", frames, seed)
    ds = Dataset(dataset)
    names = list(ds.traversals)
    db_name = map_traversal or names[0]
    q_name = query_traversal or next((n for n in names if n != db_name), None)
    if q_name is None or db_name not in ds.traversals or q_name not in ds.traversals:
        raise typer.BadParameter(f"need two traversals; the dataset has {names}")
    admin_key, client_key = secrets.token_hex(8), secrets.token_hex(8)
    settings = _settings(data_dir=root, admin_keys=[admin_key], client_keys=[client_key], workers=workers,
                         pipeline_preset=preset, model_path=model, dataset_roots=[dataset.resolve()])
    deadline = time.monotonic() + timeout
    with BackgroundServer(create_app(settings)) as server, Client(server.url, admin_key) as admin, \
            Client(server.url, client_key) as client:
        ready = client.ready()
        if not ready["ready"]:
            failing = {k: c["detail"] for k, c in ready["checks"].items() if not c["ok"]}
            typer.echo(f"the service is not ready: {failing}", err=True)
            raise typer.Exit(1)
        m = admin.create_map("demo")
        typer.echo(f"map demo: model {m.model_id}")
        for name, role in ((db_name, "database"), (q_name, "query")):
            admin.create_traversal("demo", name, role, source={"path": str(dataset.resolve())})
        for name in (db_name, q_name):
            shown = None
            while True:
                t = admin.get_traversal("demo", name)
                if t.places != shown:
                    shown = t.places
                    typer.echo(f"ingest {name}: {shown}/{t.expected_windows} windows described")
                if t.pending == 0:
                    break
                if time.monotonic() > deadline:
                    typer.echo("timed out", err=True)
                    raise typer.Exit(1)
                time.sleep(1.0)
            for failed in t.failed_windows:
                typer.echo(f"  window {failed['window_index']} failed: {failed['error']}", err=True)
        gt = ds.traversals[q_name].records
        for window in list(ds.windows(q_name))[:queries]:
            centre = int(window.meta["frame"])
            try:
                job = client.query("demo", window, k=k, timeout=max(1.0, deadline - time.monotonic()))
            except (ApiError, TimeoutError) as exc:
                typer.echo(f"query {window.window_id}: {exc}")
                continue
            truth = gt[centre].gt_pose[:2, 3]
            typer.echo(f"query {window.window_id} (true position {truth[0]:.1f}, {truth[1]:.1f}):")
            for rank, hit in enumerate(job.places, 1):
                typer.echo(f"  {rank}. place {hit.place_id:>5} {hit.traversal}[{hit.window_index}] "
                           f"descriptor distance^2 {hit.descriptor_distance_sq:.4f}  "
                           f"{np.linalg.norm(hit.xy - truth):6.1f} m away")
        rec = client.recall("demo", q_name)
        typer.echo(f"{q_name} against {db_name}: " + ", ".join(f"AR@{n} {v:.1f} %" for n, v in rec.recall.items())
                   + f" ({rec.evaluated} of {rec.queries} queries evaluated at {rec.radius_m:g} m)")
        if keep_serving:
            typer.echo(f"dashboard: {server.url}/v1/maps/demo/dashboard?traversal={q_name}&api_key={client_key} "
                       "(Ctrl-C to stop)")
            try:
                while True:
                    time.sleep(1.0)
            except KeyboardInterrupt:
                pass


def simulate_demo_town(out: Path, frames: int, seed: int) -> Path:
    """A small town driven twice (day, then night along the same route) at a low resolution."""
    from dataclasses import replace

    from gspr.sim.config import TOWN_PRESETS, SimConfig
    from gspr.sim.generate import generate

    base = SimConfig()
    cfg = SimConfig(seed=seed, traversals=2, frames=frames, town=TOWN_PRESETS["tiny"],
                    rig=replace(base.rig, width=DEMO_IMAGE_SIZE[0], height=DEMO_IMAGE_SIZE[1]),
                    traversal=replace(base.traversal, conditions=("day_clear", "night"))).validate()
    typer.echo(f"simulating 2 traversals of {frames} frames into {out}")
    generate(cfg, out, progress=False)
    return out


if __name__ == "__main__":
    app()
