"""Writing a simulated town's traversals as a gspr dataset (``gspr.data.dataset`` format) with true poses.

Output is a function of the configuration only: frames are rendered in a fixed order from seeded streams, and
nothing time- or machine-dependent is written, so the same command gives byte-identical files.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from gspr.data.dataset import DatasetWriter
from gspr.sim.config import SimConfig, config_to_dict
from gspr.sim.preview import choose_preview_frames, contact_sheet
from gspr.sim.traversal import revisit_fraction
from gspr.sim.world import SimFrame, SimWorld

PREVIEW_NAME = "preview.png"


@dataclass
class GenerationSummary:
    root: Path
    traversals: list[dict]  # name, frames, condition, reversed, revisit fraction
    preview: Path | None


def prepare_output(out: Path, overwrite: bool) -> None:
    """Refuse to mix datasets: ``out`` must be empty or missing, or (with ``overwrite``) a gspr dataset."""
    if not out.exists():
        return
    if not out.is_dir():
        raise FileExistsError(f"--out {out} exists and is not a directory")
    entries = sorted(out.iterdir())
    if not entries:
        return
    manifest = out / "dataset.json"
    if not overwrite:
        raise FileExistsError(f"--out {out} is not empty; pass --overwrite to replace the dataset there")
    if not manifest.is_file():
        raise FileExistsError(f"--out {out} is not empty and holds no gspr dataset; refusing to overwrite it")
    doc = json.loads(manifest.read_text())
    for t in doc.get("traversals", []):
        shutil.rmtree(out / t["name"], ignore_errors=True)
    manifest.unlink()
    (out / PREVIEW_NAME).unlink(missing_ok=True)


def generate(cfg: SimConfig, out: Path | str, progress: bool = True, preview: bool = False, preview_scale: float = 1.0,
             overwrite: bool = False, console: Console | None = None) -> GenerationSummary:
    """Render every traversal of ``cfg`` into ``out``; optionally a contact sheet of one revisited place
    (``preview_scale`` resizes it, e.g. 0.5 for a small picture)."""
    out = Path(out)
    prepare_output(out, overwrite)
    world = SimWorld(cfg)
    wanted = choose_preview_frames(world.plans) if preview else {}
    kept: dict[int, SimFrame] = {}
    writer = DatasetWriter(out, f"sim-seed{cfg.seed}", meta={"generator": "gspr.sim", "config": config_to_dict(cfg)})
    total = cfg.traversals * cfg.frames
    console = console or Console(stderr=True)
    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   console=console, disable=not progress)
    summary = []
    with bar:
        task = bar.add_task("sim", total=total)
        for k, plan in enumerate(world.plans):
            bar.update(task, description=f"{plan.name} ({plan.condition.name})")
            meta = plan.meta()
            if k > 0:
                meta["revisit_fraction"] = round(revisit_fraction(world.plans, k), 4)
            tw = writer.traversal(plan.name, meta)
            with world.traversal(k) as sim:
                for i in range(len(sim)):
                    f = sim.frame(i)
                    tw.add(f.frame, f.gt_pose)
                    if wanted.get(k) == i:
                        kept[k] = f
                    bar.advance(task)
            tw.close()
            summary.append({"name": plan.name, "frames": len(plan.timestamps), **meta})
    writer.close()
    sheet = None
    if preview:
        sheet = out / PREVIEW_NAME
        contact_sheet([(world.plans[k], kept[k]) for k in sorted(kept)], sheet, preview_scale)
    return GenerationSummary(out, summary, sheet)
