"""Command-line entry points of the descriptor generator (to be mounted on the ``gspr`` typer app)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(help="Global descriptor generator: synthetic caches, validation, inference settings, describing scenes.")


@app.command("synth-cache")
def synth_cache(
    out: Path = typer.Argument(..., help="scene cache directory to create or extend"),
    traversals: int = typer.Option(3, min=2, help="drives around the loop; the last is held out for validation"),
    windows: int = typer.Option(48, min=4, help="windows per drive"),
    radius_m: float = typer.Option(60.0, help="loop radius in metres"),
    seed: int = typer.Option(0, help="world seed"),
) -> None:
    """Fill a scene cache from the synthetic town: drives around one loop, shifted along and across the road."""
    import numpy as np

    from gspr.gdg.cache import SceneCache
    from gspr.gdg.synthetic import SyntheticWorld, loop_poses
    from gspr.gdg.voxelize import voxelize

    world = SyntheticWorld(seed)
    cache = SceneCache.create(out)
    centre = (world.config.extent_m / 2, world.config.extent_m / 2)
    for t in range(traversals):
        poses = loop_poses(windows, centre, radius_m, phase=0.37 * t / windows * 2 * np.pi, lateral_m=1.5 * t)
        for i, (x, y, yaw) in enumerate(poses):
            rows = voxelize(world.scene_at(x, y, yaw, seed=seed * 1_000_003 + t * 10_007 + i)).rows
            cache.put(f"synth{seed}-t{t}-{i:04d}", rows, (x, y), f"t{t}")
    typer.echo(f"{out}: {len(cache)} windows")


def train_command(  # mounted as `gspr train`
    cache: Path = typer.Argument(..., help="scene cache directory"),
    out: Path = typer.Argument(..., help="run directory (checkpoint.pt, model.pt, history.json, curves.png)"),
    preset: str = typer.Option("fast-cpu", "--network",
                               help="network size: gspr | gspr-l | fast-cpu (the scenes' pipeline is the cache's)"),
    epochs: int = typer.Option(10, min=1),
    lr: float = typer.Option(1e-5, help="Adam learning rate (paper 1e-5)"),
    tuples_per_epoch: int = typer.Option(0, min=0, help="0: one tuple per training query"),
    dataset: Optional[list[str]] = typer.Option(None, help="use only these datasets of the cache (the traversal "
                                                "name before '/', e.g. train-s1); default: all"),
    val_traversal: Optional[list[str]] = typer.Option(None, help="held-out traversal(s); default: the last by name"),
    val_database: str = typer.Option("first", help="validation database: first (each dataset's first training "
                                     "traversal, as gspr eval run) | all (every training window)"),
    device: str = typer.Option("auto", help="auto | cpu | cuda"),
    threads: int = typer.Option(0, min=0, help="torch CPU threads (0: torch default)"),
    seed: int = typer.Option(0),
    positive: str = typer.Option("hardest", help="positive in the loss: hardest (paper) | best (PointNetVLAD)"),
    loss: str = typer.Option("triplet", help="triplet (the paper's lazy triplet) | infonce (softmax over the "
                             "tuple; a collapsed embedding does not satisfy it)"),
    margin: Optional[float] = typer.Option(None, help="triplet margin on squared distances (default: the paper's 0.5)"),
    temperature: Optional[float] = typer.Option(None, help="infonce temperature on squared distances (default 0.1)"),
    train_draws: int = typer.Option(1, min=1, max=64, help="pooling draws averaged into each training descriptor "
                                    "(1: the paper; inference averages the model's pool_draws)"),
    augment_yaw: float = typer.Option(0.0, min=0.0, max=180.0,
                                      help="largest random yaw (deg) per training cloud; 0 none (paper), 180 any"),
    augment_light: bool = typer.Option(False, help="random lighting change per training cloud (gamma, exposure, "
                                       "white balance, headlight fall-off, haze; gspr.gdg.photometric)"),
    augment_opacity: bool = typer.Option(False, help="random strength of the fit's opacity change per training "
                                         "cloud (gspr.gdg.opacity)"),
    color_norm: bool = typer.Option(False, help="model standardises each cloud's colours per channel "
                                    "(ModelConfig.color_norm)"),
    ablate: str = typer.Option("", help="feature ablation: comma-separated groups withheld "
                                        "(position, scale, rotation, sh, opacity)"),
    checkpoint_every: int = typer.Option(25, min=1, help="steps between mid-epoch checkpoints"),
    keep_epochs: bool = typer.Option(False, help="also write model-ep<N>.pt after every epoch (to select one later)"),
    fresh: bool = typer.Option(False, help="ignore an existing checkpoint in OUT instead of resuming"),
    progress: bool = typer.Option(True, help="show a progress bar"),
) -> None:
    """Train (or resume training) the descriptor on a scene cache."""
    import dataclasses

    from gspr.gdg.config import preset as model_preset
    from gspr.gdg.opacity import OpacityJitter
    from gspr.gdg.photometric import LightingJitter
    from gspr.gdg.train import TrainConfig, train

    try:
        config = TrainConfig(
            preset=preset, epochs=epochs, learning_rate=lr, tuples_per_epoch=tuples_per_epoch,
            datasets=tuple(dataset or ()), val_traversals=tuple(val_traversal or ()), val_database=val_database,
            device=device, threads=threads,
            seed=seed, positive=positive, loss=loss, train_draws=train_draws, augment_yaw_deg=augment_yaw,
            lighting=LightingJitter() if augment_light else None,
            opacity=OpacityJitter() if augment_opacity else None, checkpoint_every=checkpoint_every,
            keep_epoch_models=keep_epochs, progress=progress,
            **{k: v for k, v in (("margin", margin), ("temperature", temperature)) if v is not None},
        )
        base = model_preset(preset)
        model_config = dataclasses.replace(base, ablate=tuple(a for a in ablate.split(",") if a),
                                           color_norm=color_norm or base.color_norm)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    result = train(cache, out, config, model_config, resume=not fresh)
    last = result.history["epochs"][-1] if result.history["epochs"] else {}
    typer.echo(f"{out}: {result.epoch} epochs; last {last}")


@app.command("validate")
def validate_command(
    model: Path = typer.Argument(..., exists=True, dir_okay=False, help="model file (model.pt or a shipped one)"),
    cache: Path = typer.Argument(..., help="scene cache directory"),
    val_traversal: list[str] = typer.Option(..., help="held-out traversal(s), as for gspr train"),
    dataset: Optional[list[str]] = typer.Option(None, help="use only these datasets, as for gspr train"),
    val_database: str = typer.Option("first", help="first | all, as for gspr train"),
    pool_draws: Optional[int] = typer.Option(None, min=1,
                                             help="score with this many pooling draws (default: the file's)"),
) -> None:
    """A model's validation AR@N on a cache split as training splits it: compares models on one validation set."""
    from gspr.gdg.cache import SceneCache
    from gspr.gdg.checkpoint import load_model
    from gspr.gdg.train import TrainConfig, Validation

    try:
        validation = Validation(SceneCache.open(cache), TrainConfig(val_traversals=tuple(val_traversal),
                                                                     datasets=tuple(dataset or ()),
                                                                     val_database=val_database, progress=False))
        loaded = load_model(model)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    if pool_draws is not None:
        loaded = loaded.with_settings(pool_draws=pool_draws)
    recall = validation.recall(loaded)
    scores = ", ".join(f"AR@{n} {v:.1f}" for n, v in recall.items())
    typer.echo(f"{model} (pool_draws {loaded.config.pool_draws}): {scores}"
               + f" ({len(validation.val_entries)} held-out windows, {len(validation.database())} database)")


@app.command("set-inference")
def set_inference_command(
    model: Path = typer.Argument(..., exists=True, dir_okay=False, help="model file to read"),
    out: Path = typer.Argument(..., help="model file to write (may be MODEL itself)"),
    pool_draws: int = typer.Option(..., min=1, help="eval-time pooling subsets averaged per descriptor"),
) -> None:
    """Change a model file's inference-only setting (pool_draws); the weights are copied bit for bit."""
    from gspr.gdg.checkpoint import load_model, save_model

    try:
        loaded = load_model(model)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    tuned = loaded.with_settings(pool_draws=pool_draws)
    tuned.meta["inference"] = {"pool_draws": pool_draws, "was": loaded.config.pool_draws}
    save_model(out, tuned, meta=tuned.meta)
    typer.echo(f"{out}: pool_draws {loaded.config.pool_draws} -> {pool_draws}")


@app.command("describe")
def describe_command(
    rows: Path = typer.Argument(..., help=".npy of GaussianScene rows, (N, 59) float32"),
    model: Path = typer.Option(..., "--model", help="model file written by training (model.pt)"),
    out: Path = typer.Option(..., "--out", help=".npy to write the (256,) descriptor to"),
) -> None:
    """Descriptor of one fitted scene."""
    import numpy as np

    from gspr.gdg.checkpoint import load_model
    from gspr.gdg.describe import describe_scene
    from gspr.mgs.scene import GaussianScene

    descriptor = describe_scene(GaussianScene.from_rows(np.load(rows)), load_model(model))
    np.save(out, descriptor)
    typer.echo(f"{out}: descriptor {descriptor.shape}")
