"""Training curves: tuple loss per step with its epoch means, and validation AR@N per epoch."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_curves(history: dict[str, Any], path: str | Path) -> Path:
    """Write a two-panel PNG from a trainer history (``step_loss`` and ``epochs`` lists)."""
    fig, (ax_loss, ax_recall) = plt.subplots(1, 2, figsize=(11, 4))
    steps = history.get("step_loss", [])
    if steps:
        ax_loss.plot([s for s, _ in steps], [v for _, v in steps], lw=0.6, alpha=0.5, label="tuple")
    epochs = history.get("epochs", [])
    initial = history.get("initial_recall", {})
    if epochs:
        ax_loss.plot([e["global_step"] for e in epochs], [e["loss"] for e in epochs], "o-", label="epoch mean")
        for n in sorted({int(k) for e in epochs for k in e.get("recall", {})}):
            start = [(0, initial[str(n)])] if str(n) in initial else []
            points = start + [(e["epoch"], e["recall"].get(str(n), float("nan"))) for e in epochs]
            ax_recall.plot([p[0] for p in points], [p[1] for p in points], "o-", label=f"AR@{n}")
    ax_loss.set(xlabel="step", ylabel="lazy triplet loss", title="training loss")
    ax_recall.set(xlabel="epoch", ylabel="% of validation queries", title="validation recall", ylim=(0, 100))
    for ax in (ax_loss, ax_recall):
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
