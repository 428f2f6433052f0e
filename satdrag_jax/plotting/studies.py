"""The distribution of lifetimes of a study (matplotlib).
"""

from __future__ import annotations

import numpy as np


def plot_lifetimes(df, path, title: str | None = None) -> None:
    """Draw the distribution of ``t_hours``, in days, of the ok members to a PNG (matplotlib).

    Raises:
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    from matplotlib.figure import Figure  # not pyplot: leaves the caller's backend alone

    ok = df["status"].isin(["stopped", "reentered"]).to_numpy()
    days = df["t_hours"].to_numpy(dtype=np.float64)[ok] / 24.0
    days = days[np.isfinite(days)]
    fig = Figure(figsize=(7.0, 4.2), dpi=120)
    ax = fig.subplots()
    if days.size:
        ax.hist(days, bins=min(80, max(10, int(np.sqrt(days.size)))), color="#3b6ea8")
        for q, style in zip(np.percentile(days, [5, 50, 95]), (":", "-", ":")):
            ax.axvline(q, color="k", linestyle=style, linewidth=1.0)
    ax.set_xlabel("time to the stop condition, days (lines: p5, p50, p95)")
    ax.set_ylabel("members")
    ax.set_title(title or f"{len(days)} of {len(df)} members ok")
    fig.tight_layout()
    fig.savefig(path)
