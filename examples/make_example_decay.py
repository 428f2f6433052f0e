"""Make the re-entry example: a simulated satellite's decay as TLEs, and the space weather.

    python examples/make_example_decay.py --space-weather SW-All.csv

writes, beside this script,

- ``example_decay.tle``: two element sets a day of a fictitious satellite (catalogue number
  99999), from its start to its re-entry, as the library itself computes the decay;
- ``sw_excerpt.csv``: the rows of CelesTrak's SW-All.csv that a prediction from this history
  needs, from 700 days before the first set to the day after the last, in the five columns the
  library reads (their values unchanged).

The decay is the model of [`satdrag_jax.reentry.model`][satdrag_jax.reentry.model] (the averaged
equations under the NRLMSIS 2.1 global mean read at geodetic heights for the orbit's
inclination, fed its daily inputs: the F10.7 of the day before, the 81-day mean, the daily Ap,
the season), under the space weather that was then observed,
which a prediction as of a date within the decay does not know after that date. The sets then
carry the scatter of real TLEs: the mean semi-major axis
with ``A_NOISE_KM`` and the eccentricity with ``E_NOISE`` (one standard deviation, Gaussian),
the epochs jittered about two a day. Each set is written with the ``sgp4`` package's
exporter, with the Kozai mean motion whose Brouwer semi-major axis (what
[`read_tle`][satdrag_jax.estimation.tle.read_tle] reads) is the noisy one. The seed
is fixed: the same SW-All.csv gives the same files.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

START = datetime.datetime(2024, 3, 1, 0, 0)
"""Epoch of the first set (UTC)."""
A0_KM, E0 = 6378.137 + 330.0, 0.0009
"""Mean semi-major axis (km) and eccentricity at the start: a 330 km, nearly circular orbit."""
INCLINATION_DEG = 51.6
B_M2_KG = 0.012
"""The ballistic coefficient Cd A / m, m^2/kg (a 3U CubeSat: Cd 2.2, 0.03 m^2, 5.5 kg)."""
A_NOISE_KM, E_NOISE = 0.04, 2e-5
"""Scatter of the sets' mean semi-major axis (km) and eccentricity."""
SETS_PER_DAY = 2
PAST_DAYS = 700
"""Observed days of space weather kept before the first set: the ensemble's flux futures draw
from the file's past (about 450 days at least, more for a long horizon)."""
CATALOGUE = 99999
NAME = "EXAMPLE DECAY (SIMULATED)"
SEED = 2024


def simulate(sw, rng):
    """Epochs (days since 1970) and mean ``a`` (km), ``e`` of the decay, and its re-entry."""
    import jax.numpy as jnp

    from satdrag_jax.atmosphere.activity import activity_series
    from satdrag_jax.atmosphere.msis_activity import day_of_year_phase
    from satdrag_jax.reentry.model import activity_tables, decay_function, orbit_shape
    from satdrag_jax.reentry.predict import days_since_unix

    t0 = float(days_since_unix(np.datetime64(START, "us")))
    day0 = int(np.floor(t0)) - 1
    horizon = 400  # days: the decay ends well before
    first = datetime.date(1970, 1, 1) + datetime.timedelta(days=day0)
    series = activity_series(sw, first, horizon, as_of=first + datetime.timedelta(days=horizon))
    if not series.known.all():
        raise SystemExit("the space-weather file must hold every day of the decay, observed")
    inputs = (jnp.asarray(series.f107), jnp.asarray(series.f107a), jnp.asarray(series.ap),
              day_of_year_phase(series.day0), activity_tables(), None)
    step = 1.0 / SETS_PER_DAY
    t = np.arange(0.0, horizon - 5.0, step) + rng.uniform(-0.2, 0.2, int((horizon - 5.0) / step))
    t = np.sort(np.clip(t, 0.0, None))
    a, e, t_end, down = decay_function(1e-9)(
        jnp.log(B_M2_KG), A0_KM, orbit_shape(E0, INCLINATION_DEG), inputs, t0 - day0,
        jnp.asarray(t), float(horizon - 5))
    a, e = np.asarray(a), np.asarray(e)
    if not bool(down):
        raise SystemExit("no re-entry within the horizon: change the start or the orbit")
    up = np.isfinite(a) & (a * (1.0 - e) - 6378.137 > 110.0)  # tracked while above 110 km
    return t0 + t[up], a[up], e[up], t0 + float(t_end)


def tle_lines(t_days, a_km, e, a_smooth, rng):
    """Two-line element sets of the mean elements (Brouwer ``a``, as ``sgp4`` reads them)."""
    from sgp4.api import WGS72, Satrec
    from sgp4.exporter import export_tle

    sets = []
    node, argp = rng.uniform(0.0, 2.0 * math.pi, 2)
    # the TLE's first derivative of the mean motion (over 2, rev/day^2) from the smooth decay
    rev_per_day = 86400.0 / (2.0 * math.pi) * np.sqrt(398600.8 / np.asarray(a_smooth) ** 3)
    half_ndot = 0.5 * np.gradient(rev_per_day, t_days)
    for k, (t, a, ecc) in enumerate(zip(t_days, a_km, e)):
        # the node regresses and the perigee advances under J2 (about -5 and +4 deg/day here)
        days = t - t_days[0]
        sat = _satrec(a, ecc, (node - math.radians(5.0) * days) % (2.0 * math.pi),
                      (argp + math.radians(3.9) * days) % (2.0 * math.pi),
                      rng.uniform(0.0, 2.0 * math.pi), t, half_ndot[k], k, WGS72, Satrec)
        sets.append(export_tle(sat))
    return sets


def _satrec(a_km, e, node, argp, mean_anomaly, t_days, half_ndot, k, wgs, satrec_class):
    """The Satrec whose Brouwer semi-major axis is ``a_km``: the Kozai mean motion found by
    fixed-point iteration on ``a`` proportional to ``n**(-2/3)``."""
    epoch = t_days + 7306.0  # days since 1949-12-31 00:00 UTC, sgp4's epoch
    inc = math.radians(INCLINATION_DEG)
    n = math.sqrt(398600.8 / a_km**3) * 60.0  # rad/min (WGS72 mu), the first guess
    bstar = 0.5 * 0.15696615 * B_M2_KG  # 1/earth radii: B* = rho0 Cd A / (2 m)
    ndot = half_ndot / (1440.0**2 / (2.0 * math.pi))  # rev/day^2 to sgp4's rad/min^2
    sat = satrec_class()
    for _ in range(8):
        sat.sgp4init(wgs, "i", CATALOGUE, epoch, bstar, ndot, 0.0, e, argp, inc, mean_anomaly,
                     n, node)
        n *= (sat.a * sat.radiusearthkm / a_km) ** 1.5
    sat.sgp4init(wgs, "i", CATALOGUE, epoch, bstar, ndot, 0.0, e, argp, inc, mean_anomaly, n,
                 node)
    sat.classification, sat.intldesg, sat.elnum, sat.revnum = "U", "24999A", (k + 1) % 1000, 0
    return sat


def write_excerpt(source: Path, dest: Path, first: datetime.date, last: datetime.date) -> int:
    """The rows of ``source`` dated ``first`` to ``last``, in the columns the library reads
    (``SPACE_WEATHER_COLUMNS``), into ``dest``: the values as they are."""
    from satdrag_jax.atmosphere.space_weather import SPACE_WEATHER_COLUMNS

    with open(source, newline="", encoding="utf-8-sig") as src:
        rows = [r for r in csv.DictReader(src)
                if first.isoformat() <= r["DATE"].strip() <= last.isoformat()]
    with open(dest, "w", newline="") as out:
        w = csv.DictWriter(out, fieldnames=SPACE_WEATHER_COLUMNS, extrasaction="ignore",
                           lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return len(rows)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--space-weather", required=True, metavar="FILE",
                        help="CelesTrak's SW-All.csv (`satdrag space-weather --download`)")
    parser.add_argument("--out", default=str(HERE), metavar="DIR", help="where to write")
    args = parser.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from satdrag_jax.atmosphere.space_weather import load_space_weather
    from satdrag_jax.reentry.predict import from_days, iso_utc

    rng = np.random.default_rng(SEED)
    sw = load_space_weather(args.space_weather)
    t, a, e, t_down = simulate(sw, rng)
    a_obs = a + A_NOISE_KM * rng.standard_normal(a.size)
    e_obs = np.clip(e + E_NOISE * rng.standard_normal(e.size), 1e-6, None)
    out = Path(args.out)
    lines = [line for pair in tle_lines(t, a_obs, e_obs, a, rng) for line in (NAME, *pair)]
    (out / "example_decay.tle").write_text("\n".join(lines) + "\n")
    first = (START - datetime.timedelta(days=PAST_DAYS)).date()
    last = (from_days(t[-1]) + np.timedelta64(1, "D")).astype("datetime64[D]").item()
    n = write_excerpt(Path(args.space_weather), out / "sw_excerpt.csv", first, last)
    print(f"{t.size} sets from {iso_utc(from_days(t[0]))} to {iso_utc(from_days(t[-1]))}; "
          f"simulated re-entry (mean perigee 80 km) {iso_utc(from_days(t_down))}; "
          f"{n} days of space weather, {first} to {last}")


if __name__ == "__main__":
    main()
