"""PNG learning curves in the style of thesis fig. 4.3 and 4.10 (mean +- std over seeds)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kobo.services.learner.evaluation import ExperimentResult

__all__ = ["plot_panels"]


def plot_panels(
    panels: Sequence[tuple[str, Sequence[tuple[str, ExperimentResult]]]],
    path: Path | str,
    title: str = "",
) -> Path:
    """One subplot per panel, one curve per (label, result); returns the written path.

    Each curve is the mean evaluation reward over seeds per episode with a +-1 std band, and
    a dotted line marks the episodes-to-threshold reward.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels), 3.6), squeeze=False)
    for ax, (panel_title, curves) in zip(axes[0], panels, strict=True):
        for label, result in curves:
            mean = result.rewards.mean(axis=0)
            std = result.rewards.std(axis=0)
            x = np.arange(1, mean.size + 1)
            summary = result.summary()
            median, never = summary["median"], summary["never"]
            text = f"{label} (median {median:g}" if median is not None else f"{label} (never"
            if median is not None and never:
                text += f", {never}/{result.rewards.shape[0]} never"
            text += ")"
            (line,) = ax.plot(x, mean, label=text, linewidth=1.5)
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.15)
            ax.axhline(result.threshold, color="grey", linestyle=":", linewidth=0.8)
        ax.set_title(panel_title)
        ax.set_xlabel("episode")
        ax.set_ylabel("average reward")
        ax.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target
