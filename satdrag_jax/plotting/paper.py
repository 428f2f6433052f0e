"""Figures (matplotlib, imported lazily): the paper's Figures 1 and 2 redrawn from the models.

Only the command line and the notebooks import this module; the numerics never do.
"""

from __future__ import annotations

import numpy as np

from ..runner import run

FIGURE_CASES = (
    ("paper-2-raise", "control (2.1): perigee raised", "tab:blue"),
    ("paper-2-lower", "control (2.9): perigee lowered", "tab:red"),
    ("paper-2-ballistic", "ballistic", "k"),
)
"""The section 2 cases of Figures 1 and 2: control (2.1), control (2.9), ballistic."""
FIGURES = ("paper-fig1", "paper-fig2")


def _finite(history: dict) -> dict:
    keep = np.isfinite(np.asarray(history["t_hours"]))
    return {k: np.asarray(v)[keep] for k, v in history.items()}


def figure_histories(models_to_run=("exact", "averaged")) -> dict:
    """Histories of the three section 2 cases for each model: ``{(case, model): history}``.

    Each history is [`history`][satdrag_jax.results.Result.history] (``t_hours`` in hours,
    ``hp_km`` in km, ``e``, ...) with the unused (NaN) rows dropped.
    """
    out = {}
    for name, _, _ in FIGURE_CASES:
        for model in models_to_run:
            out[(name, model)] = _finite(run(name, model=model, history=True).history)
    return out


def paper_figure(which: str, path: str, histories: dict | None = None) -> dict:
    """Draw the paper's Figure 1 (duration against e) or Figure 2 (perigee height against e).

    Args:
        which: ``"paper-fig1"`` (time in days against e) or ``"paper-fig2"`` (perigee
            altitude in km against e). Not checked: any other value draws Figure 2.
        path: output PNG.
        histories: from [`figure_histories`][satdrag_jax.plotting.paper.figure_histories] (computed when not given).

    Returns:
        The end points drawn: ``{case: {model: (e_end, days_end, hp_end_km)}}``.

    Raises:
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    from matplotlib.figure import Figure  # not pyplot: leaves the caller's backend alone

    if histories is None:
        histories = figure_histories()
    fig = Figure(figsize=(7.0, 4.6), dpi=120)
    ax = fig.subplots()
    ends: dict = {}
    for name, label, color in FIGURE_CASES:
        for model, style in (("exact", "-"), ("averaged", "--")):
            h = histories.get((name, model))
            if h is None:
                continue
            y = h["t_hours"] / 24.0 if which == "paper-fig1" else h["hp_km"]
            ax.plot(h["e"], y, style, color=color, lw=1.6 if model == "exact" else 1.2,
                    label=f"{label} ({model})")
            ends.setdefault(name, {})[model] = (float(h["e"][-1]), float(h["t_hours"][-1] / 24.0),
                                                float(h["hp_km"][-1]))
    ax.invert_xaxis()  # time runs as e falls
    ax.set_xlabel("eccentricity e")
    if which == "paper-fig1":
        ax.set_ylabel("time since start, days")
        ax.set_title("Figure 1: duration against eccentricity (e0 = 0.4, Cx = |Cy| = 1)")
    else:
        ax.set_ylabel("perigee altitude, km")
        ax.set_title("Figure 2: perigee height against eccentricity")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5)
    fig.tight_layout()
    fig.savefig(path)
    return ends
