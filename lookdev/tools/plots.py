"""Plots of a fit (matplotlib, Agg backend; written atomically as PNG).

``loss_curve`` draws the loss of every solver step on a log axis, one colour per
coarse-to-fine level, so a reader sees where each level started and whether it settled.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..io.atomic import atomic_path


def loss_curve(losses: Sequence[float], levels: Sequence[int], path: str | Path, level_names: Sequence[str] = (),
               title: str = "", space: str = "sRGB") -> Path:
    """Write ``path`` (PNG): loss per step (log scale), coloured by level.

    ``losses`` (N,) floats, one per solver step (the loss at the accepted point);
    ``levels`` (N,) ints, the coarse-to-fine level of each step (0 = coarsest);
    ``level_names`` optional labels per level (e.g. '0.5x'); ``space`` the residual's colour space
    (the y label). Non-finite losses are skipped.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loss = np.asarray(losses, np.float64)
    lev = np.asarray(levels, np.int64)
    fig, ax = plt.subplots(figsize=(5.0, 3.2), dpi=100)
    steps = np.arange(1, len(loss) + 1)
    for i in (np.unique(lev) if len(lev) else []):
        sel = (lev == i) & np.isfinite(loss) & (loss > 0)
        if not sel.any():
            continue
        label = level_names[i] if i < len(level_names) else f"level {i}"
        ax.plot(steps[sel], loss[sel], marker="o", markersize=2.5, linewidth=1.2, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("solver step")
    ax.set_ylabel(f"loss (robust, {space})")
    ax.grid(True, which="both", alpha=0.3)
    if len(lev):
        ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path
