"""Command-line entry points of the MGS prior and masks (to be mounted under ``gspr mgs``)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import typer

app = typer.Typer(help="MGS prior and masks on a nuScenes keyframe directory.", no_args_is_help=True)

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


if __name__ == "__main__":
    app()
