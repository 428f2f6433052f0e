"""Space weather: the daily F10.7 and Ap that drive NRLMSIS, read from the space-weather file.

[`space_weather_activity`][satdrag_jax.atmosphere.space_weather.space_weather_activity] gives the activity of one date, [`flux_history`][satdrag_jax.atmosphere.space_weather.flux_history] the
81-day mean flux as a function of time from a start date, [`daily_ap`][satdrag_jax.atmosphere.space_weather.daily_ap] the daily Ap.
Observed values are used where the file has them, its forecast after that.
"""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def space_weather_table():
    import csv
    from importlib import resources

    text = (resources.files("satdrag_jax") / "data" / "space_weather.csv").read_text()
    rows = sorted(csv.DictReader(text.splitlines()), key=lambda row: row["date"])
    return [row["date"] for row in rows], rows


def space_weather_activity(date: str) -> dict[str, float | None]:
    """F10.7 (of the day before), its 81-day mean and Ap on ``date`` from the packaged file.

    Reads ``satdrag_jax/data/space_weather.csv`` (CelesTrak SW-All: observed to 2023-05-15,
    then daily and monthly forecasts). NRLMSIS takes the F10.7 of the previous day and the
    81-day mean and daily Ap of the day itself; a day without its own row (in the monthly
    forecast) takes the latest row before it. A missing value (Ap in the monthly forecast) is ``None``.

    Args:
        date: ISO date ``YYYY-MM-DD``.

    Returns:
        ``{"f107": ..., "f107a": ..., "ap": ...}``, sfu and Ap.

    Raises:
        ValueError: for a malformed date or one outside the file.
    """
    import bisect
    import datetime

    day = datetime.date.fromisoformat(date)
    dates, rows = space_weather_table()
    last = datetime.date.fromisoformat(dates[-1])
    end = datetime.date(last.year + (last.month == 12), last.month % 12 + 1, 1)  # its month

    def row(d):
        # The latest row on or before d: a monthly row holds for its whole month.
        j = bisect.bisect_right(dates, d.isoformat()) - 1
        if j < 0 or d >= end:
            raise ValueError(f"no space weather on {d.isoformat()}; the file covers {dates[0]} "
                             f"to {(end - datetime.timedelta(days=1)).isoformat()}")
        return rows[j]

    def num(text):
        return float(text) if text.strip() else None

    today, before = row(day), row(day - datetime.timedelta(days=1))
    return {"f107": num(before["f107_obs"]), "f107a": num(today["f107_obs_center81"]),
            "ap": num(today["ap_avg"])}


@functools.lru_cache(maxsize=8)
def flux_history(date: str):
    """Daily 81-day mean F10.7 (sfu) from ``date`` to the end of the packaged space-weather file.

    The file's ``f107_obs_center81`` (observed to 2023-05-15, then the forecast made then:
    daily, later monthly) at each day from ``date`` on, read at the day's centre; the
    monthly rows (dated the first of their month) are interpolated linearly in time between
    them, and the last row's value holds to the end of its month.

    Args:
        date: ISO date ``YYYY-MM-DD``, day 0 of the history.

    Returns:
        A read-only NumPy array, one value per day from ``date``.

    Raises:
        ValueError: for a malformed date, or one outside the file.
    """
    import datetime

    import numpy as np

    dates, rows = space_weather_table()
    day0 = datetime.date.fromisoformat(date)
    first = datetime.date.fromisoformat(dates[0])
    last = datetime.date.fromisoformat(dates[-1])
    end = datetime.date(last.year + (last.month == 12), last.month % 12 + 1, 1)
    if not first <= day0 < end:
        raise ValueError(f"no space weather on {date}; the file covers {dates[0]} to "
                         f"{(end - datetime.timedelta(days=1)).isoformat()}")
    known = [(datetime.date.fromisoformat(d).toordinal(), float(r["f107_obs_center81"]))
             for d, r in zip(dates, rows) if r["f107_obs_center81"].strip()]
    t = np.array([k[0] for k in known] + [end.toordinal() - 1], dtype=np.float64)
    f = np.array([k[1] for k in known] + [known[-1][1]])
    days = np.arange(day0.toordinal(), end.toordinal(), dtype=np.float64)
    out = np.interp(days, t, f)
    out.setflags(write=False)
    return out


def daily_ap(first, n_days):
    """The file's daily Ap on ``n_days`` days from the ordinal ``first`` (NaN where none)."""
    import datetime

    import numpy as np

    dates, rows = space_weather_table()
    out = np.full(n_days, np.nan)
    for d, r in zip(dates, rows):
        k = datetime.date.fromisoformat(d).toordinal() - first
        if 0 <= k < n_days and r["ap_avg"].strip() and r["type"] in ("OBS", "INT", "PRD"):
            out[k] = float(r["ap_avg"])
    return out
