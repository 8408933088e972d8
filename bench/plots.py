"""Plots of the shared-workspace benchmark in the form of thesis fig. 3.8 (matplotlib).

Two figures:

- ``sharedspace_separation.png``: body-to-body separation over time for each mode (one
  seed), with the protective separation distance ``S_p`` dotted and the 5 cm line;
- ``sharedspace_bars.png``: robot pieces, human idle time and robot idle time per mode as
  bars (median over seeds, whiskers from the best to the worst seed), as fig. 3.8 shows
  pieces and idle times per mode.

matplotlib is an optional dependency (``pip install kobo[bench]``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from kobo.bench.sharedspace import SharedSpaceResult, Trace

__all__ = ["plot_sharedspace"]


def plot_sharedspace(
    directory: Path, results: list[SharedSpaceResult], traces: dict[str, Trace]
) -> list[Path]:
    """Write the two figures into ``directory``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    written = []
    if traces:
        fig, axes = plt.subplots(len(traces), 1, figsize=(9, 2.2 * len(traces)), sharex=True)
        for ax, (mode, trace) in zip(np.atleast_1d(axes), traces.items(), strict=True):
            t = np.asarray(trace.times_s)
            ax.plot(t, trace.separation_m, lw=1.0, label="separation")
            ax.plot(t, trace.protective_m, ":", lw=1.0, label="S_p")
            ax.axhline(0.05, color="k", lw=0.5, ls="--")
            ax.set_ylim(-0.1, 0.8)
            ax.set_ylabel(f"{mode}\n[m]")
        np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=7)
        np.atleast_1d(axes)[-1].set_xlabel("time [s]")
        fig.tight_layout()
        path = directory / "sharedspace_separation.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    modes = list(dict.fromkeys(r.mode for r in results))
    fig, axes = plt.subplots(1, 3, figsize=(10, 3))
    for ax, name, label in zip(
        axes,
        ("robot_pieces", "human_idle_s", "robot_idle_s"),
        ("robot pieces", "human idle [s]", "robot idle [s]"),
        strict=True,
    ):
        values = [[float(getattr(r, name)) for r in results if r.mode == m] for m in modes]
        med = [float(np.median(v)) for v in values]
        lo = [med[i] - min(v) for i, v in enumerate(values)]
        hi = [max(v) - med[i] for i, v in enumerate(values)]
        ax.bar(modes, med, yerr=[lo, hi], capsize=3, color="0.7", edgecolor="k")
        ax.set_title(label, fontsize=9)
        ax.tick_params(labelsize=8)
    fig.tight_layout()
    path = directory / "sharedspace_bars.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written
