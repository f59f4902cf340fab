"""Command-line tools of the MGS stage (mounted under ``gspr mgs`` by the top-level app)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer

app = typer.Typer(help="Multimodal Gaussian Splatting: compiled kernels and .ply files.", no_args_is_help=True)


@app.command("build-kernels")
def build_kernels() -> None:
    """Compile the C++ rasteriser and loss kernels now (once per machine), e.g. while building an image, so that
    the first fit does not pay the build."""
    from gspr.mgs.raster import native

    t = time.perf_counter()
    native.load()
    typer.echo(f"kernels ready in {native.build_directory()} ({time.perf_counter() - t:.1f} s)")


@app.command("ply-info")
def ply_info(path: Path = typer.Argument(..., exists=True, dir_okay=False, help="a 3D-GS .ply")) -> None:
    """Summarise a 3D-GS .ply: Gaussian count, extent, opacity and scale ranges, SH bands in use."""
    from gspr.mgs.ply import read_ply

    scene = read_ply(path)
    n = len(scene)
    typer.echo(f"{path}: {n} Gaussians")
    if n == 0:
        return
    lo, hi = scene.means.min(0), scene.means.max(0)
    opacity = 1 / (1 + np.exp(-scene.opacity_logits.astype(np.float64)))
    scale = np.exp(scene.log_scales.astype(np.float64))
    bands = [k for k in range(4) if np.any(scene.sh[:, k * k : (k + 1) ** 2] != 0)]
    typer.echo(f"  extent  min {[round(float(v), 2) for v in lo]}  max {[round(float(v), 2) for v in hi]}")
    typer.echo(f"  opacity median {np.median(opacity):.3f}  [{opacity.min():.3f}, {opacity.max():.3f}]")
    typer.echo(f"  scale   median {np.median(scale):.3g} m  [{scale.min():.3g}, {scale.max():.3g}]")
    typer.echo(f"  SH degrees with non-zero coefficients: {bands}")
