"""When will it come down? A re-entry date with a window, from one object's element history.

[`predict_reentry`][satdrag_jax.reentry.predict.predict_reentry] runs the method the hindcasts on ten re-entered objects measure
(``benchmarks/reentry_hindcast.py``):

1. **Data.** The sets up to the as-of date; the free decay after the last manoeuvre
   ([`detect_manoeuvres`][satdrag_jax.reentry.manoeuvres.detect_manoeuvres]); an object still inside its operated band gets status
   ``manoeuvring`` and no date.
2. **A first fit** of ``ln B`` and the mean semi-major axis at the window's start to the sets
   of the last [`BASE_WINDOW_DAYS`][satdrag_jax.reentry.predict.BASE_WINDOW_DAYS] (at least [`MIN_SETS`][satdrag_jax.reentry.predict.MIN_SETS]), ``e`` taken from the first set:
   the averaged model under NRLMSIS with the space weather known on the as-of date, the
   trailing 81-day mean F10.7 and Ap held after it. It gives a first remaining life ``T``.
3. **The window that suits the horizon.** The fit is redone on the sets of the last
   ``clip(WINDOW_FRACTION T, 1.5 d, 30 d)``: the product of B and the model density drifts
   (season, local time, Cd, the flux proxy), so the most recent stretch, in proportion to
   how far ahead one predicts, measures the bias where the prediction runs.
4. **The ensemble**, vmapped batches of bounded memory: members start at the last set from the fitted orbit
   there; each draws ``ln B`` with the spread [`LN_B_SPREAD`][satdrag_jax.reentry.predict.LN_B_SPREAD] (the hindcasts' own scatter: the
   fit's formal error is ten times smaller, since the misfit is systematic) and a future of the
   solar flux and Ap, ``F81(as-of + k) = F81(as-of) F81(j + k) / F81(j)`` and
   ``Ap81(as-of + k) = Ap81(j + k)`` for a past day ``j`` drawn from the file's rows before the
   as-of date, whose whole path is known then. The spread of these futures grows with the
   horizon as the file's own history says. A member that would have re-entered before the
   as-of date is set to it: the object is known to be in orbit then.

Nothing after the as-of date is seen: later sets are dropped and the space weather is read
through [`SpaceWeather.known_before`][satdrag_jax.atmosphere.space_weather.SpaceWeather.known_before].
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import time
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..atmosphere.activity import ActivitySeries, activity_futures, activity_series
from ..atmosphere.correction import CorrectionError, CorrectionTerm, load_correction
from ..atmosphere.msis_activity import day_of_year_phase
from ..atmosphere.space_weather import load_space_weather
from ..constants import R_E_KM
from ..estimation.histories import load_observations
from ..estimation.observations import Observations
from .fit import LN_B_RANGE, fit_ballistic
from .manoeuvres import Manoeuvre, detect_manoeuvres, free_decay_start
from .model import (
    DRAG_RADIUS_KM,
    ENSEMBLE_RTOL,
    REENTRY_PERIGEE_KM,
    activity_tables,
    batch_function,
    device_count,
    jitted_decay,
    orbit_shape,
)

BASE_WINDOW_DAYS = 30.0
"""The first fit's span: the sets of the last 30 days before the as-of date."""

MIN_SETS = 3
"""Fewest sets in a fit: where the span holds fewer, the last three sets."""

WINDOW_FRACTION = 0.25
"""The final fit's span as a fraction of the first fit's remaining life..."""

WINDOW_CLIP_DAYS = (1.5, 30.0)
"""... clipped to this range, days."""

LN_B_SPREAD = 0.12
"""Standard deviation of ``ln B`` in the ensemble: the 90th percentile of
``|ln(T_true / T_predicted)|`` of the central prediction over the hindcast cases, over 1.645
(``python benchmarks/reentry_hindcast.py`` prints it, per object left out)."""

HORIZON_DAYS = 3650.0
"""Default horizon: a decay not over within ten years is reported as such."""


STATUSES = ("predicted", "no_reentry_within_horizon", "manoeuvring", "insufficient_data")
"""The outcomes of a prediction."""

_UNIX_DAY0 = np.datetime64("1970-01-01T00:00:00", "us")


class ReentryError(ValueError):
    """Bad input to a re-entry prediction (the file, the as-of date, the options)."""


@dataclasses.dataclass
class ReentryPrediction:
    """The outcome of [`predict_reentry`][satdrag_jax.reentry.predict.predict_reentry].

    Attributes:
        status: one of [`STATUSES`][satdrag_jax.reentry.predict.STATUSES].
        as_of: the as-of time (UTC, ``datetime64[us]``).
        reentry: the 5, 50 and 95 % re-entry times (``datetime64[us]``; NaT where the
            quantile is beyond the horizon or there is no prediction).
        remaining_days: the same as days after the as-of time (``inf`` beyond the horizon).
        n: ensemble members.
        used: the sets of the final fit: ``(first, last, count)``.
        manoeuvres: the manoeuvres found up to the as-of date.
        fit: what was fitted and how well (JSON-ready).
        probability_before: ``{date: probability of re-entry before it}``.
        decay_at: ``{date: {"a_km": {"p5", "p50", "p95"}, "hp_km": {...}}}``: the ensemble's
            mean semi-major axis and perigee height at each asked date (a member already down
            counts at the re-entry height).
        members: each member's re-entry time, days after the as-of time (``inf``: beyond).
        message: why there is no date, where there is none; for a stale prediction, what
            the gap means.
        stale_days: how far the last set lies before the as-of date, days, where that is more
            than a prediction of this reach is normally made from (the ensemble then starts at
            the last set, so its window carries the gap), else 0.
        wall_s: seconds the prediction took.
        plot_data: what [`plot_reentry`][satdrag_jax.plotting.reentry.plot_reentry] draws (observed decay, member histories).
    """

    status: str
    as_of: np.datetime64
    reentry: tuple = (None, None, None)
    remaining_days: tuple = (None, None, None)
    n: int = 0
    used: tuple = (None, None, 0)
    manoeuvres: list = dataclasses.field(default_factory=list)
    fit: dict = dataclasses.field(default_factory=dict)
    probability_before: dict = dataclasses.field(default_factory=dict)
    decay_at: dict = dataclasses.field(default_factory=dict)
    members: np.ndarray | None = None
    message: str = ""
    stale_days: float = 0.0
    wall_s: float = 0.0
    plot_data: dict | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: times as ISO 8601 UTC with ``Z``, days as floats (``null`` where none)."""
        def q(values, conv):
            return {k: conv(v) for k, v in zip(("p5", "p50", "p95"), values)}

        return {
            "status": self.status,
            "as_of_utc": iso_utc(self.as_of),
            "reentry_utc": q(self.reentry, iso_utc),
            "remaining_days": q(self.remaining_days, _finite),
            "probability_before": self.probability_before,
            "decay_at": self.decay_at,
            "n": self.n,
            "used": {"first_utc": iso_utc(self.used[0]), "last_utc": iso_utc(self.used[1]),
                     "count": int(self.used[2])},
            "manoeuvres_utc": [iso_utc(m) for m in self.manoeuvres],
            "fit": self.fit,
            "message": self.message,
            "stale_days": round(float(self.stale_days), 2),
            "wall_s": round(self.wall_s, 2),
        }


def _finite(v):
    return None if v is None or not np.isfinite(v) else round(float(v), 4)


def iso_utc(t) -> str | None:
    """``datetime64`` as ``YYYY-MM-DDTHH:MM:SSZ`` (``None`` for NaT or ``None``)."""
    if t is None or np.isnat(t):
        return None
    return str(np.datetime_as_string(np.datetime64(t, "s"), unit="s")) + "Z"


def parse_utc(text, what: str = "as-of") -> np.datetime64:
    """An ISO 8601 date or date-time (``Z`` or ``+00:00`` allowed; UTC) as ``datetime64[us]``.

    Raises:
        ReentryError: unreadable, or with a time zone other than UTC.
    """
    if isinstance(text, np.datetime64):
        return text.astype("datetime64[us]")
    if isinstance(text, datetime.datetime):
        if text.tzinfo is not None:
            text = text.astimezone(datetime.UTC).replace(tzinfo=None)
        return np.datetime64(text, "us")
    if isinstance(text, datetime.date):
        return np.datetime64(text, "us")
    s = str(text).strip()
    try:
        d = datetime.datetime.fromisoformat(s.replace("Z", "+00:00") if s.endswith("Z") else s)
    except ValueError:
        raise ReentryError(f"{what} = {s!r}: not an ISO 8601 date or date-time "
                           "(e.g. 2025-01-02 or 2025-01-02T12:00:00Z)") from None
    if d.tzinfo is not None:
        if d.utcoffset() != datetime.timedelta(0):
            raise ReentryError(f"{what} = {s!r}: give the time in UTC (Z)")
        d = d.replace(tzinfo=None)
    return np.datetime64(d, "us")


def days_since_unix(t) -> np.ndarray:
    """``datetime64`` to float days since 1970-01-01T00:00 UTC."""
    return (np.asarray(t, dtype="datetime64[us]") - _UNIX_DAY0) / np.timedelta64(86_400_000_000, "us")


def from_days(d: float) -> np.datetime64:
    """Float days since 1970-01-01 to ``datetime64[us]``."""
    return _UNIX_DAY0 + np.timedelta64(round(d * 86_400_000_000), "us")


_ORDINAL_1970 = datetime.date(1970, 1, 1).toordinal()


def _inputs(series: ActivitySeries, f107=None, f107a=None, ap=None, correction=None):
    """The decay model's inputs ``(f107, f107a, ap, phase0, tables, correction)`` of ``series``
    (or of an ensemble's futures of it), with the
    [`DensityCorrection`][satdrag_jax.atmosphere.correction.DensityCorrection] ``correction`` on its days (or none)."""
    tables = activity_tables()
    term = None
    if correction is not None:
        # the law's lead-in day before the first set may precede the correction's span
        term = correction.term(datetime.date.fromordinal(int(series.day0)), series.n_days,
                               np.asarray(tables.alt_km), DRAG_RADIUS_KM, margin_days=2)
        term = CorrectionTerm(*(jnp.asarray(v) for v in term))
    return (series.f107 if f107 is None else f107, series.f107a if f107a is None else f107a,
            series.ap if ap is None else ap, day_of_year_phase(series.day0), tables, term)


ENSEMBLE_CHUNK_BYTES = 512 * 2**20
"""Memory one chunk of the ensemble may take while it runs, bytes: the members run as many at
a time as fit, so memory does not grow with ``n`` (40,000 members in one batch peaked at
9.1 GB)."""

MEMBER_RUN_BYTES = 256 * 2**10
"""Memory a member takes while its chunk runs, beside its flux paths: the vmapped solver's
state (measured on the CPU: 203 kB a member over 256 days, 330 kB over 3840), bytes."""

MEMBER_BYTES = 64
"""Memory the ensemble keeps for each member whatever the chunks (its past day, ``ln B``,
re-entry time and flag, and the quantiles' copies), bytes."""


def _chunk_members(n: int, n_days: int) -> int:
    """Members per chunk of the ensemble: all of them where they fit
    [`ENSEMBLE_CHUNK_BYTES`][satdrag_jax.reentry.predict.ENSEMBLE_CHUNK_BYTES] (the default
    1000 always do), else as many as do; a multiple of the device count (the batch splits
    evenly over the devices)."""
    d = device_count()
    fit = max(ENSEMBLE_CHUNK_BYTES // (MEMBER_RUN_BYTES + 3 * 8 * n_days), 1)
    return -(-min(n, fit) // d) * d


def check_members(n: int) -> None:
    """Refuse an ensemble whose per-member arrays need more than half this machine's memory.

    Raises:
        ReentryError: one line: what ``n`` members need and what the machine has.
    """
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):  # not POSIX: nothing to compare with
        return
    need = int(n) * MEMBER_BYTES
    if need > memory // 2:
        raise ReentryError(
            f"n = {n}: the ensemble keeps {MEMBER_BYTES} bytes a member (its draws and re-entry "
            f"times), {need / 2**30:.3g} GiB, more than half of this machine's "
            f"{memory / 2**30:.3g} GiB of memory: use at most {memory // 2 // MEMBER_BYTES} "
            "members (the window's percentiles hardly move beyond 10^5)")


def _decay_quantiles(dates, a, e) -> dict:
    """``{date: {"a_km": {p5, p50, p95}, "hp_km": {...}}}`` of the members' ``a`` and ``e``
    ``(n, len(dates))`` (NaN after a member's re-entry: it counts at the re-entry height)."""
    down = ~np.isfinite(a)
    a = np.where(down, R_E_KM + REENTRY_PERIGEE_KM, a)
    hp = np.where(down, REENTRY_PERIGEE_KM, a * (1.0 - np.where(down, 0.0, e)) - R_E_KM)
    out = {}
    for k, b in enumerate(dates):
        qa, qh = np.quantile(a[:, k], [0.05, 0.5, 0.95]), np.quantile(hp[:, k], [0.05, 0.5, 0.95])
        out[iso_utc(b)] = {"a_km": {p: round(float(v), 4) for p, v in zip(("p5", "p50", "p95"), qa)},
                           "hp_km": {p: round(float(v), 4) for p, v in zip(("p5", "p50", "p95"), qh)}}
    return out


def _run_ensemble(sw, series: ActivitySeries, seed_rng, ln_b, a1, orbit1, start, stop_days, say,
                  correction=None, samples=None, spread=True):
    """Each member's re-entry time after ``start`` (days) and whether it re-entered, run in
    chunks of ``_chunk_members`` members, each padded to that size: one compiled shape, and
    the same members give the same numbers whatever the chunks. The members' futures of the
    activity ([`activity_futures`][satdrag_jax.atmosphere.activity.activity_futures]) are drawn
    chunk by chunk from one generator, so they do not depend on the chunks either."""
    n = ln_b.size
    size = _chunk_members(n, series.n_days)
    ends, hit = np.empty(n), np.empty(n, dtype=bool)
    samples = np.zeros(0) if samples is None else np.asarray(samples, dtype=np.float64)
    # the solver's sample times (at least two, the padding at 0): the asked ones first
    ts = np.concatenate([samples, np.zeros(max(2 - samples.size, 0))])
    a_at, e_at = np.empty((n, samples.size)), np.empty((n, samples.size))
    fn = batch_function(True, ENSEMBLE_RTOL)
    for lo in range(0, n, size):
        if n > size:
            say(f"running the ensemble: members {lo + 1} to {min(lo + size, n)} of {n}")
        k = min(size, n - lo)
        if spread:
            f, fa, ap = activity_futures(sw, series, k, seed_rng)
        else:  # every member on the series itself
            f, fa, ap = (np.broadcast_to(v, (k, v.size)) for v in (series.f107, series.f107a,
                                                                   series.ap))
        pad = size - k  # the last chunk padded with its last member
        f, fa, ap = (np.pad(v, ((0, pad), (0, 0)), mode="edge") for v in (f, fa, ap))
        idx = np.arange(lo, lo + size).clip(max=n - 1)
        out = fn(jnp.asarray(ln_b[idx]), a1, orbit1,
                 _inputs(series, *map(jnp.asarray, (f, fa, ap)), correction=correction),
                 start, jnp.asarray(ts), stop_days)
        ends[lo:lo + k], hit[lo:lo + k] = np.asarray(out[2])[:k], np.asarray(out[3])[:k]
        if samples.size:
            a_at[lo:lo + k] = np.asarray(out[0])[:k, :samples.size]
            e_at[lo:lo + k] = np.asarray(out[1])[:k, :samples.size]
    return ends, hit, a_at, e_at


def _select(t, t_from, t_last, span):
    """Indices of the sets in ``[max(t_from, t_last - span), t_last]``, at least ``MIN_SETS``."""
    idx = np.flatnonzero(t >= t_from)
    keep = idx[t[idx] >= t_last - span]
    return keep if keep.size >= MIN_SETS else idx[-MIN_SETS:]


def load_history(obs) -> Observations:
    """An [`Observations`][satdrag_jax.estimation.observations.Observations] from a path (TLE, CSV, OMM) or one already read."""
    if isinstance(obs, Observations):
        return obs
    return load_observations(Path(obs))


def predict_reentry(observations, *, as_of=None, space_weather=None, n: int = 1000,
                    seed: int = 0, before=(), horizon_days: float = HORIZON_DAYS,
                    ln_b_spread: float = LN_B_SPREAD, plot_data: bool = False,
                    progress=None, allow_stale: bool | None = None,
                    density_correction=None, decay_at=(),
                    future_activity: str = "forecast",
                    window_fraction: float = WINDOW_FRACTION) -> ReentryPrediction:
    """Predict when one object re-enters, with a 5-95 % window, as one could have on ``as_of``.

    Args:
        observations: the object's history: a path (TLE ``.tle``/``.txt``, the library's CSV,
            OMM as CSV, XML or JSON) or [`Observations`][satdrag_jax.estimation.observations.Observations] with UTC epochs.
        as_of: predict as on this UTC date-time (ISO 8601 string, ``datetime``,
            ``datetime64``): later sets and space weather are not used. Default: the last
            set's epoch.
        space_weather: the SW-All.csv to use (path or [`SpaceWeather`][satdrag_jax.atmosphere.space_weather.SpaceWeather]); default: the lookup
            of [`locate_space_weather`][satdrag_jax.atmosphere.space_weather.locate_space_weather].
        n: ensemble members (at least 20).
        seed: seed of the ensemble's draws.
        before: dates whose probability of re-entry before them is reported.
        horizon_days: a decay not over this long after the as-of date counts as beyond it.
        ln_b_spread: the ensemble's standard deviation of ``ln B``.
        plot_data: also sample member histories for [`plot_reentry`][satdrag_jax.plotting.reentry.plot_reentry].
        progress: ``callable(str)`` told each step, or ``None``.
        allow_stale: predict even where the space-weather file's observations end more than
            [`STALE_DAYS`][satdrag_jax.atmosphere.space_weather.STALE_DAYS] before the as-of
            date (the trailing means then stop there); ``None``: as
            [`use_space_weather`][satdrag_jax.atmosphere.space_weather.use_space_weather] says
            (default: refuse).
        density_correction: a [`DensityCorrection`][satdrag_jax.atmosphere.correction.DensityCorrection] (or its file) that multiplies
            NRLMSIS in the fits and the ensemble (carried forward after its end by its rule);
            the fitted sets must not start before its first day.
        decay_at: dates (after the as-of date, within the horizon) at which to report the
            ensemble's mean semi-major axis and perigee height (5/50/95 %).
        future_activity: ``"forecast"``: after the as-of date the space weather is forecast
            from what was known then (the futures drawn around it); ``"observed"``: a
            hindcast's ceiling, the file's later days as they happened, the same for every
            member (what a perfect forecast of the flux and Ap would give).
        window_fraction: the final fit's span as a fraction of the first fit's remaining life
            (clipped to [`WINDOW_CLIP_DAYS`][satdrag_jax.reentry.predict.WINDOW_CLIP_DAYS]), in ``(0, 1]``.

    Returns:
        A [`ReentryPrediction`][satdrag_jax.reentry.predict.ReentryPrediction]; its status says whether there is a date.

    Raises:
        ReentryError: bad arguments, a history that is not one object's decay
            (eccentricity 0.9 or more, no UTC epochs), or an as-of date after the last set by
            more than ``horizon_days``.
        ObservationError: an unreadable history file.
        SpaceWeatherError: no space-weather file, or one that does not cover the dates
            (StaleSpaceWeatherError: its observations end too long before the as-of date).
    """
    wall0 = time.perf_counter()
    say = progress or (lambda _msg: None)
    if int(n) < 20:
        raise ReentryError(f"n = {n}: at least 20 members are needed for a 5-95 % window")
    check_members(n)
    if not horizon_days > 0:
        raise ReentryError(f"horizon_days = {horizon_days}: must be positive")
    if not 0.0 < window_fraction <= 1.0:
        raise ReentryError(f"window_fraction = {window_fraction}: must be in (0, 1]")
    if future_activity not in ("forecast", "observed"):
        raise ReentryError(f"future_activity = {future_activity!r}: 'forecast' or 'observed'")
    obs = load_history(observations)
    if not obs.has_epochs:
        raise ReentryError(f"{obs.source}: the history needs UTC epochs, not only t_days")
    if np.any(obs.e >= 0.9):
        raise ReentryError(f"{obs.source}: eccentricity {float(obs.e.max()):.3f}: the method covers "
                           "e in [0, 0.9)")
    before_t = [parse_utc(b, "before") for b in before]
    decay_t = [parse_utc(b, "decay_at") for b in decay_at]
    t_all = days_since_unix(obs.epoch)
    as_of_t = parse_utc(as_of) if as_of is not None else obs.epoch[-1]
    t_as_of = float(days_since_unix(as_of_t))
    if t_as_of - t_all[-1] > horizon_days:
        raise ReentryError(f"as-of = {iso_utc(as_of_t)}: {t_as_of - t_all[-1]:.1f} days after the "
                           f"last set ({iso_utc(obs.epoch[-1])}), more than the horizon "
                           f"({horizon_days:g} days): give an as-of date within it")
    for b in decay_t:
        lead = float(days_since_unix(b)) - t_as_of
        if not 0.0 < lead <= horizon_days:
            raise ReentryError(f"decay_at = {iso_utc(b)}: {lead:.1f} days after the as-of date; "
                               f"it must lie after it, within the horizon ({horizon_days:g} days)")
    sw = load_space_weather(space_weather)
    as_of_date = datetime.date.fromordinal(int(np.floor(t_as_of)) + _ORDINAL_1970)
    sw.check_current(as_of_date, f"as-of {as_of_date}", allow_stale)
    keep = t_all <= t_as_of + 1e-9
    t, a, e, hp = t_all[keep], obs.a_km[keep], obs.e[keep], obs.hp_km[keep]
    # the orientation NRLMSIS's geodetic heights need (an equatorial reading without it)
    inc, argp = (np.zeros_like(e) if v is None else v[keep] for v in (obs.i_deg, obs.argp_deg))
    out = ReentryPrediction("insufficient_data", as_of_t, n=int(n))
    if t.size < MIN_SETS:
        out.message = (f"{t.size} sets up to the as-of date; at least {MIN_SETS} are needed: "
                       + _history_span(obs.epoch))
        return _finish(out, wall0)

    say("looking for manoeuvres")
    events = detect_manoeuvres(t, a, hp)
    out.manoeuvres = [from_days(m.t_days) for m in events]
    free = free_decay_start(events, t_as_of, float(a[-1]))
    if free is None:
        last = events[-1]
        out.status = "manoeuvring"
        out.message = (f"the history shows a manoeuvre ({last.kind}) on {iso_utc(from_days(last.t_days))} "
                       "and the object is still in the band it was kept in: it is operated, and a "
                       "free-decay date would mean nothing")
        return _finish(out, wall0)
    usable = np.flatnonzero(t >= free)
    if usable.size < MIN_SETS:
        # a manoeuvre inside the span the prediction needs: no decay to fit after it
        out.status = "manoeuvring"
        out.message = (f"a manoeuvre ({events[-1].kind}) on {iso_utc(from_days(events[-1].t_days))} "
                       f"leaves {usable.size} sets after it, and a free decay needs {MIN_SETS}")
        return _finish(out, wall0)

    horizon = float(horizon_days)
    first_fit = _select(t, free, t[-1], BASE_WINDOW_DAYS)
    day0 = int(np.floor(t[first_fit[0]])) - 1
    corr = _correction(density_correction, int(np.floor(t[first_fit[0]])) + _ORDINAL_1970)
    as_of_day = int(np.floor(t_as_of)) + _ORDINAL_1970
    # the fit's days are before the as-of date either way: only the future differs
    known_on = as_of_day if future_activity == "forecast" else None
    # the inputs cover the data and a first stretch of the future; the law holds their ends
    n_days = _pad(int(np.ceil(t_as_of - day0)) + 120)
    series = activity_series(sw, day0 + _ORDINAL_1970, n_days, as_of=known_on)

    def orbit_at(i, e_i=None):
        return orbit_shape(e[i] if e_i is None else e_i, inc[i], argp[i])

    def fitted(idx, x0=None):
        orbit = orbit_at(idx[0])
        inputs = _inputs(series, correction=corr)
        fit = fit_ballistic(t[idx], a[idx], orbit, inputs, t[idx[0]] - day0, x0, LN_B_RANGE)
        _, _, t_end, hit = _central(fit.x, orbit, inputs, t[idx[0]] - day0, horizon)
        return fit, t[idx[0]] + t_end, hit

    say(f"fitting the last {BASE_WINDOW_DAYS:g} days ({first_fit.size} sets)")
    first = fitted(first_fit)
    x1, t_end1 = first[0].x, first[1]
    remaining1 = max(t_end1 - t_as_of, 0.5)
    span = float(np.clip(window_fraction * remaining1, *WINDOW_CLIP_DAYS))
    final = _select(t, free, t[-1], span)
    _correction(corr, int(np.floor(t[final[0]])) + _ORDINAL_1970)
    say(f"fitting the last {span:.1f} days ({final.size} sets)")
    a_start = float(np.interp(t[final[0]], t[first_fit], a[first_fit]))
    if np.array_equal(final, first_fit):  # the same sets: the same fit
        fit, t_end, reentered = first
    else:
        fit, t_end, reentered = fitted(
            final, (x1[0], a_start) if final[0] >= first_fit[0] else None)
    x, cov, rho = fit.x, fit.cov, fit.rho
    out.used = (obs.epoch[keep][final[0]], obs.epoch[keep][final[-1]], final.size)
    sd_fit = float(np.sqrt(max(cov[0, 0], 0.0) * (1 + rho) / (1 - rho)))
    known = series.known
    out.fit = {
        "ballistic_coefficient_m2_kg": float(np.exp(x[0])),
        "ln_b_sd_fit": sd_fit,
        "ln_b_spread": float(ln_b_spread),
        "a0_km": float(x[1]),
        "e0": float(e[final[0]]),
        "i_deg": float(inc[final[0]]),
        "rms_m": 1e3 * fit.rms_km,
        "residual_lag1_correlation": rho,
        "iterations": fit.iterations,
        "stopped_by": fit.stopped_by,
        "adaptive_check_m": fit.adaptive_check_m,
        "window_days": span,
        "window_fraction": float(window_fraction),
        "sets_in_window": int(np.count_nonzero(t[usable] >= t[-1] - span)),
        "sets": int(fit.n),
        "central_reentry_utc": iso_utc(from_days(t_end)) if reentered else None,
        "f107_as_of": float(series.f107[known][-1]),
        "f107_81d_as_of": float(series.f107a[known][-1]),
        "ap_81d_as_of": float(np.mean(series.ap[known][-81:])),
        "density": "NRLMSIS 2.1 global mean at geodetic heights, daily F10.7, 81-day mean "
                   "and Ap, the season"
                   + ("" if corr is None else f", times the density correction of "
                      f"{corr.day0} to {corr.last_day}"),
        "space_weather": sw.describe(),
    }
    if not LN_B_RANGE[0] <= x[0] <= LN_B_RANGE[1]:
        out.message = (f"the fitted ballistic coefficient {np.exp(x[0]):.3g} m^2/kg is outside "
                       f"{np.exp(LN_B_RANGE[0]):g}-{np.exp(LN_B_RANGE[1]):g}: the data do not "
                       "determine the decay")
        return _finish(out, wall0)
    remaining = t_end - t_as_of
    recent = max(3.0, remaining / 3.0) if reentered else 3.0
    gap = t_as_of - t[-1]
    if gap > recent and reentered:
        if remaining <= 0.0:
            out.message = (f"the last set ({iso_utc(obs.epoch[keep][-1])}) is {gap:.1f} days "
                           f"before the as-of date, and the decay fitted to the sets comes down "
                           f"{-remaining:.1f} days before it: the object may already have "
                           "re-entered")
            return _finish(out, wall0)
        # Predicted from the last set all the same: the ensemble starts there, so its spread
        # grows over the gap as over the rest of the way down.
        out.stale_days = gap
        out.message = (f"stale: the last set ({iso_utc(obs.epoch[keep][-1])}) is {gap:.1f} days "
                       f"before the as-of date; a prediction {remaining:.1f} days ahead is normally "
                       f"made from one within {recent:.1f} days: the window carries the gap")

    # the ensemble, started at the last set from the fitted orbit there
    say(f"running the ensemble ({n} members)")
    t1 = float(t[final[-1]])
    future = remaining if reentered else horizon
    n_days = _pad(int(np.ceil(t_as_of - day0 + min(horizon, 2.0 * future + 30.0))) + 2)
    series = activity_series(sw, day0 + _ORDINAL_1970, n_days, as_of=known_on)
    a_fit, e_at, _, _ = _central(x, orbit_at(final[0]), _inputs(series, correction=corr),
                                 t[final[0]] - day0,
                                 horizon,
                                 t[final] - t[final[0]])
    a1, orbit1 = float(a_fit[-1]), orbit_at(final[0], float(e_at[-1]))
    rng = np.random.default_rng(seed)
    sd = float(np.hypot(ln_b_spread, sd_fit))
    ln_b = x[0] + sd * rng.standard_normal(int(n))
    futures_rng = np.random.default_rng([seed, 1])
    samples = np.array([float(days_since_unix(b)) - t1 for b in decay_t])
    ends, hit, a_at, e_at = _run_ensemble(sw, series, futures_rng, ln_b, a1, orbit1, t1 - day0,
                                          horizon - (t1 - t_as_of), say, corr, samples,
                                          spread=future_activity == "forecast")
    out.decay_at = _decay_quantiles(decay_t, a_at, e_at)
    ends = np.where(hit, t1 + ends, np.inf)
    members = np.maximum(ends, t_as_of) - t_as_of
    out.members = members
    q = np.quantile(members, [0.05, 0.5, 0.95])
    out.remaining_days = tuple(float(v) for v in q)
    out.reentry = tuple(from_days(t_as_of + v) if np.isfinite(v) else np.datetime64("NaT")
                        for v in q)
    out.probability_before = {iso_utc(b): float(np.mean(members < days_since_unix(b) - t_as_of))
                              for b in before_t}
    out.fit["ln_b_sd_ensemble"] = sd
    if np.isfinite(q[1]):
        out.status = "predicted"
    else:
        out.status = "no_reentry_within_horizon"
        out.message = f"more than half the members stay up beyond {horizon:g} days"
    if plot_data:
        m = min(int(n), 200) // device_count() * device_count()  # the fan's members
        paths = activity_futures(sw, series, m, np.random.default_rng([seed, 1]))
        out.plot_data = _plot_data(obs, keep, final, free, t_as_of, ln_b[:m], a1, orbit1,
                                   _inputs(series, *map(jnp.asarray, paths), correction=corr),
                                   t1, day0,
                                   members, horizon)
    return _finish(out, wall0)


def _correction(correction, first_day: int):
    """The correction to use (loaded where a path), checked for a law from ``first_day``
    (an ordinal) on.

    Raises:
        ReentryError: unreadable, fitted with other inputs, or starting after ``first_day``.
    """
    if correction is None:
        return None
    try:
        corr = correction if not isinstance(correction, (str, Path)) else load_correction(correction)
    except CorrectionError as exc:
        raise ReentryError(str(exc)) from None
    if corr.inputs != "daily":
        raise ReentryError(f"density correction: fitted with NRLMSIS inputs {corr.inputs!r}; "
                           "the predictor feeds NRLMSIS its daily inputs ('daily')")
    try:
        corr.check_start(datetime.date.fromordinal(first_day), "the fit's sets start")
    except CorrectionError as exc:
        raise ReentryError(str(exc)) from None
    return corr


def _central(x, orbit, inputs, start, horizon, t=None):
    """The fitted decay from ``start``: ``a`` and ``e`` at ``t`` (days after it), the time of
    re-entry after ``start`` (``horizon`` if none) and whether it re-entered."""
    t = np.zeros(2) if t is None else np.asarray(t, dtype=np.float64)
    inputs = (*(jnp.asarray(v) for v in inputs[:4]), *inputs[4:])
    a, e, t_end, hit = jitted_decay()(x[0], x[1], orbit, inputs, start, jnp.asarray(t), horizon)
    return np.asarray(a), np.asarray(e), float(t_end), bool(hit)


def _history_span(epochs) -> str:
    """Where a history starts, and from when it has enough sets for a prediction."""
    first = f"the history starts {iso_utc(epochs[0])}"
    if epochs.size < MIN_SETS:
        return f"{first} and holds {epochs.size} sets in all"
    return f"{first}, and its set {MIN_SETS} is of {iso_utc(epochs[MIN_SETS - 1])}"


def _pad(n_days: int) -> int:
    """Round a grid length up to a multiple of 256 days: fewer distinct compiled shapes."""
    return int(-(-n_days // 256) * 256)


def _plot_data(obs, keep, final, free, t_as_of, ln_b, a1, orbit1, inputs, t1, day0, members,
               horizon):
    end = t_as_of + float(np.nanquantile(np.where(np.isfinite(members), members, np.nan), 0.99)
                          if np.isfinite(members).any() else horizon)
    grid = np.linspace(0.0, max(end - t1, 0.1) * 1.02, 160)
    a, e, _, _ = batch_function(True, ENSEMBLE_RTOL)(jnp.asarray(ln_b), a1, orbit1, inputs,
                                                     t1 - day0, jnp.asarray(grid), horizon)
    hp = np.asarray(a) * (1.0 - np.asarray(e)) - R_E_KM
    t_obs = days_since_unix(obs.epoch[keep])
    return {"t_obs": t_obs, "hp_obs": obs.hp_km[keep], "used": t_obs[final],
            "hp_used": obs.hp_km[keep][final], "free_from": free, "t_as_of": t_as_of,
            "t_members": t1 + grid, "hp_members": hp, "members": members}


def _finish(out: ReentryPrediction, wall0: float) -> ReentryPrediction:
    out.wall_s = time.perf_counter() - wall0
    return out


__all__ = ["STATUSES", "Manoeuvre", "ReentryError", "ReentryPrediction", "predict_reentry"]
