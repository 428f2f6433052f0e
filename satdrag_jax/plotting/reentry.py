"""A re-entry prediction as a picture: the observed decay, the ensemble's fan, the dates (matplotlib)."""

from __future__ import annotations

import warnings

import numpy as np

from ..reentry.predict import ReentryPrediction, from_days


def plot_reentry(pred: ReentryPrediction, path: str, truth_utc=None) -> None:
    """The observed perigee height, the ensemble as a fan chart to re-entry, the date histogram (PNG).

    Left: the mean perigee height of the sets up to the as-of date (the fit's sets
    highlighted), then the ensemble's 5-95 % and 25-75 % bands and median down to the re-entry
    height. Right: the histogram of the members' re-entry dates with the 5, 50 and 95 %
    marks. Times in UTC.

    Args:
        pred: a [`ReentryPrediction`][satdrag_jax.reentry.predict.ReentryPrediction] made with ``plot_data=True`` and status
            ``predicted``.
        path: output PNG file.
        truth_utc: the actual re-entry (ISO 8601 or ``datetime64``), drawn where given.

    Raises:
        ValueError: a prediction without plot data.
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.dates as mdates
    import matplotlib.pyplot as plt

    from ..reentry.predict import parse_utc

    d = pred.plot_data
    if d is None:
        raise ValueError("plot_reentry: the prediction has no plot data (predict_reentry(..., plot_data=True))")

    def dates(days):
        return np.array([from_days(float(x)) for x in np.atleast_1d(days)], dtype="datetime64[us]")

    fig, (ax, hx) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [2.2, 1]},
                                 constrained_layout=True)
    t_as_of = d["t_as_of"]
    shown = d["t_obs"] >= min(d["used"][0], t_as_of) - max(3.0 * (d["used"][-1] - d["used"][0]), 5.0)
    ax.plot(dates(d["t_obs"][shown]), d["hp_obs"][shown], ".", ms=3, color="0.55",
            label="sets (mean perigee)")
    ax.plot(dates(d["used"]), d["hp_used"], "o", ms=4, mfc="none", color="C0", label="sets fitted")
    hp = np.where(np.isfinite(d["hp_members"]), d["hp_members"], np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all members down: an all-NaN column
        alive = np.mean(np.isfinite(hp), axis=0) >= 0.5
        bands = np.nanpercentile(hp, [5, 25, 50, 75, 95], axis=0)
    tm = dates(d["t_members"])
    ax.fill_between(tm, bands[0], bands[4], color="C1", alpha=0.2, lw=0, label="ensemble 5-95 %")
    ax.fill_between(tm, bands[1], bands[3], color="C1", alpha=0.35, lw=0, label="25-75 %")
    ax.plot(tm[alive], bands[2][alive], color="C1", lw=1.5, label="median member")
    ax.axvline(from_days(t_as_of), color="k", lw=0.8, ls=":", label="as of")
    q = [r for r in pred.reentry if r is not None and not np.isnat(r)]
    for r in q:
        ax.axvline(r, color="C3", lw=0.8, ls="--")
    if truth_utc is not None:
        ax.axvline(parse_utc(truth_utc, "truth"), color="k", lw=1.5, label="actual re-entry")
    ax.set_ylabel("mean perigee height, km")
    ax.set_title(f"as of {str(pred.as_of)[:16]} UTC: re-entry {_short(pred.reentry[1])} "
                 f"(5-95 %: {_short(pred.reentry[0])} to {_short(pred.reentry[2])})", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(alpha=0.3)
    members = d["members"][np.isfinite(d["members"])]
    hx.hist(dates(t_as_of + members), bins=40, color="C1", alpha=0.8)
    for r, lab in zip(pred.reentry, ("5 %", "50 %", "95 %")):
        if r is not None and not np.isnat(r):
            hx.axvline(r, color="C3", lw=1.0, ls="--" if lab != "50 %" else "-")
    if truth_utc is not None:
        hx.axvline(parse_utc(truth_utc, "truth"), color="k", lw=1.5)
    hx.set_xlabel("re-entry (UTC)")
    hx.set_ylabel("members")
    for a in (ax, hx):
        a.xaxis.set_major_formatter(mdates.ConciseDateFormatter(a.xaxis.get_major_locator()))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _short(t) -> str:
    if t is None or np.isnat(t):
        return "beyond the horizon"
    return str(np.datetime64(t, "m")).replace("T", " ")
