"""An observed decay against its fit, and the fitted density history (matplotlib).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..atmosphere.laws import FactorHistory
from ..estimation.decay import DecayFit
from ..estimation.density_history import DensityHistory, f107_81d

_TITLE_CHARS = 90
"""Longest line of a fit plot's title, in characters (fontsize 9 across 8 inches)."""


def plot_fit(result: DecayFit, path: str) -> None:
    """Observed against fitted decay: eccentricity and perigee height against time (PNG).

    Needs matplotlib (imported here, with the non-interactive Agg backend). Observations as
    points, the fitted trajectory as a line, the prediction from the last observation to
    re-entry dashed. Time axis in UTC (or days from the first observation), perigee height in
    km. With a density history a third panel shows the fitted factor (the spline, and its
    knots with 1-sigma bars) beside the 81-day mean F10.7 (right axis; the file's forecast
    dashed).

    Args:
        result: a [`DecayFit`][satdrag_jax.estimation.decay.DecayFit].
        path: output PNG file.

    Raises:
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    from matplotlib.figure import Figure  # not pyplot: leaves the caller's backend alone

    obs, c = result.observations, result.curves
    if obs.has_epochs:
        t0 = obs.epoch[0]

        def axis(days):
            return t0 + (np.asarray(days) * 86400e6).astype("timedelta64[us]")
    else:

        def axis(days):
            return np.asarray(days)

    dh = result.density_history
    fig = Figure(figsize=(8.0, 6.5 if dh is None else 9.0))
    axes = fig.subplots(2 if dh is None else 3, 1, sharex=True)
    for ax, q, label in ((axes[0], "e", "eccentricity"), (axes[1], "hp_km", "perigee height, km")):
        ax.plot(axis(obs.t_days), getattr(obs, q), ".", ms=4, color="k", label="observed")
        ax.plot(axis(c["t_days"]), c[q], "-", color="C0", label=f"fitted ({result.model})")
        if c["pred_t_days"].size:
            ax.plot(axis(c["pred_t_days"]), c[f"pred_{q}"], "--", color="C3",
                    label="prediction")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    # One line per ~90 characters: a figure 8 inches wide at fontsize 9 holds no more, and a
    # fit of three or more parameters would otherwise run past both edges.
    lines = [f"{obs.source}:"]
    for k, v in result.params.items():
        part = f"{k.split('.')[-1]} = {v:.4g} ± {result.stderr[k]:.2g}"
        if len(lines[-1]) + len(part) + 2 > _TITLE_CHARS:
            lines[-1] += ","
            lines.append(part)
        else:
            lines[-1] += (" " if lines[-1].endswith(":") else ", ") + part
    title = "\n".join(lines)
    if result.predicted_reentry_utc:
        title += f"\nre-entry (perigee {result.scenario['stop.perigee_altitude_km']:g} km) "
        title += f"{result.predicted_reentry_utc} ± {result.reentry_stderr_days:.0f} d"
    axes[0].set_title(title, fontsize=9)
    axes[0].legend(fontsize=8)
    if dh is not None:
        _plot_density_history(axes[2], dh, obs, axis)
    axes[-1].set_xlabel("UTC" if obs.has_epochs else "days since the first observation")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _plot_density_history(ax, dh: DensityHistory, obs, axis) -> None:
    """The density factor over time, with the 81-day mean F10.7 on a second axis."""
    t = np.linspace(dh.t_days[0], dh.t_days[-1], 1200)
    law = FactorHistory(None, jnp.asarray(dh.log_factor), dh.t_days[0], dh.t_days[1] - dh.t_days[0])
    ax.plot(axis(t), np.exp(np.asarray(law.log_factor(jnp.asarray(t)))), "-", color="C2",
            label="density factor (fitted)")
    ax.errorbar(axis(dh.t_days), dh.factor, yerr=dh.stderr, fmt="o", ms=3, color="C2",
                capsize=2, lw=0.8, label="knots, ±1σ")
    ax.axhline(1.0, color="C2", lw=0.5, alpha=0.5)
    ax.set_ylabel("density factor", color="C2")
    ax.grid(alpha=0.3)
    ax.plot(axis(obs.t_days), np.full(obs.t_days.shape, 0.03), "|", ms=8, color="k",
            transform=ax.get_xaxis_transform(), label="TLE epochs")
    text = f"density history: {dh.t_days.shape[0]} knots, smoothing {dh.smoothing:.3g}"
    if dh.correlation_f107_81d is not None:
        text += (f"\ncorrelation of ln factor with ln F10.7a (observed flux): "
                 f"{dh.correlation_f107_81d:+.3f} at the knots")
    if dh.correlation_f107_81d_intervals is not None:
        text += (f", {dh.correlation_f107_81d_intervals:+.3f} over the "
                 f"{int(np.sum(dh.interval_observed))} spans between TLEs")
    ax.set_title(text, fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    flux, observed = f107_81d(obs, t)
    if flux is not None:
        twin = ax.twinx()
        for mask, style, label in ((observed, "-", "81-day mean F10.7"),
                                   (~observed, "--", "81-day mean F10.7 (forecast)")):
            if np.any(mask):
                twin.plot(axis(t[mask]), flux[mask], style, color="C1", lw=1.0, label=label)
        twin.set_ylabel("F10.7a, sfu", color="C1")
        h2, l2 = twin.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, fontsize=8, loc="upper center", ncol=2)
