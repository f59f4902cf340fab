"""Command-line tools of the MGS stage, mounted under ``gspr mgs``: prior, masks, compiled kernels, .ply files.

Heavy libraries (OpenCV, NumPy, torch) are imported inside the commands, so that ``gspr --help`` stays quick."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

app = typer.Typer(help="Multimodal Gaussian Splatting tools: prior, masks, compiled kernels, .ply files.",
                  no_args_is_help=True)

DEFAULT_CAMERAS = "CAM_FRONT,CAM_FRONT_RIGHT,CAM_BACK"


@app.command("prior")
def prior_command(
    frame_dir: Path = typer.Argument(..., exists=True, file_okay=False, help="nuScenes keyframe directory"),
    code_parity: bool = typer.Option(False, help="the public GSPR code's behaviour instead of the defaults"),
    json_out: Path | None = typer.Option(None, "--json", help="write the step counts and timing here"),
) -> None:
    """Build the Gaussian initialisation of a keyframe and print its step counts."""
    from gspr.data.loaders.nuscenes_frame import load_frame_window
    from gspr.mgs.prior import PriorConfig, build_prior

    window = load_frame_window(frame_dir)
    config = PriorConfig.code_parity() if code_parity else PriorConfig()
    start = time.perf_counter()
    prior = build_prior(window, config)
    report = {"seconds": time.perf_counter() - start, **prior.stats}
    typer.echo(json.dumps(report, indent=1))
    if json_out is not None:
        json_out.write_text(json.dumps(report, indent=1))


@app.command("masks-figure")
def masks_figure_command(
    frame_dir: Path = typer.Argument(..., exists=True, file_okay=False, help="nuScenes keyframe directory"),
    out: Path = typer.Option(..., help="PNG to write"),
    cameras: str = typer.Option(DEFAULT_CAMERAS, help="comma-separated camera names, one row each"),
    panel_width: int = typer.Option(400, min=64, help="width of each panel in pixels"),
    ego_body: bool = typer.Option(True, help="detach the nuScenes CAM_BACK ego-body region"),
) -> None:
    """Draw the LiDAR segmenter's static and dynamic masks over the keyframe's images."""
    import cv2

    from gspr.data.loaders.nuscenes_frame import load_frame_window
    from gspr.mgs.masks import NUSCENES_EGO_BODY, LidarGeometricSegmenter, MaskConfig
    from gspr.mgs.masks.figure import render_mask_figure

    window = load_frame_window(frame_dir)
    config = MaskConfig(ego_body=NUSCENES_EGO_BODY if ego_body else {})
    grid = render_mask_figure(window, LidarGeometricSegmenter(), cameras.split(","), panel_width=panel_width,
                              config=config)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
        raise typer.BadParameter(f"could not write {out}", param_hint="--out")
    typer.echo(f"wrote {out} ({grid.shape[1]}x{grid.shape[0]})")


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
    import numpy as np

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


if __name__ == "__main__":  # after every command, so that ``python -m gspr.mgs.cli ply-info`` finds them all
    app()
