"""What NRLMSIS's own daily inputs are worth: the 70 population objects, one B and a0 each.

    python benchmarks/msis_inputs.py [--data ../shared/data]

NRLMSIS takes the previous day's F10.7, the 81-day mean F10.7a and the daily Ap. Two feeds of
the same model (the averaged equations under NRLMSIS 2.1's global mean at geodetic heights,
the population's fixed two-steps-a-day grid, no density correction) are compared:

- **81-day means** (what the library fed before): F10.7 = F10.7a = the 81-day mean, Ap its
  81-day mean. Over the whole span the file's centred mean (the old history mode); for a
  forecast the trailing mean as known at the as-of date D, held after it (the old re-entry
  model).
- **daily** (what it feeds now, [`activity_series`][satdrag_jax.atmosphere.activity.activity_series]): the previous day's F10.7, the trailing
  81-day mean and the daily Ap; after D as known then, the stated forecast (27-day
  recurrence and persistence).

1. **Whole span**, 2026-01-15 to 2026-04-26 (the file's observed space weather): every object
   that ``population`` keeps (20 sets or more, no manoeuvre) fitted with its own ``B`` and
   ``a0`` ([`fit_population`][satdrag_jax.estimation.population.fit_population] without correction); the median over objects of its rms misfit of the mean
   semi-major axis, m.
2. **10-day forecasts** at the four as-of dates of ``density_population.py``: each object's
   ``B`` and ``a0`` fitted to its sets of the 30 days before D, the decay then run to D + 10
   with the space weather as known at D and, the ceiling of a perfect activity forecast, as
   observed. The error of a case is ``|da_predicted - da_observed| / |da_observed|``, ``da``
   the change of the mean semi-major axis from D to D + 10 (predicted: the model's; observed:
   the straight line through the sets within a day of each date); median over cases.

Writes ``benchmarks/results/msis_inputs.md`` and ``msis_inputs.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import machine
from density_population import AS_OF, END, START, observed_a

ROOT = Path(__file__).resolve().parents[1]
WINDOW_DAYS = 30
LEAD_DAYS = 10
FEEDS = ("81-day means", "daily")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    args = ap.parse_args(argv)
    data = Path(args.data)
    from satdrag_jax.cli.common import host_devices

    host_devices()  # the objects are split over the cores, as the command line does
    import jax

    jax.config.update("jax_enable_x64", True)
    import satdrag_jax as sd  # noqa: F401  (float64 first)
    from satdrag_jax.atmosphere.space_weather import load_space_weather, use_space_weather
    from satdrag_jax.estimation import population as P
    from satdrag_jax.estimation.histories import Histories, read_histories

    sw_path = data / "SW-All.csv"
    use_space_weather(sw_path)
    sw = load_space_weather(sw_path)
    hist = read_histories(data / "population")
    objects = sorted(hist.objects, key=lambda h: int(h.catalogue))
    load0 = os.getloadavg()[0]
    t_run = time.perf_counter()
    results = {"machine": machine(), "devices": jax.local_device_count()}

    # 1. the whole span ----------------------------------------------------------------------
    pop = P.population(Histories(objects, []), START, END)
    day0 = pop.day0
    whole = {}
    for feed in FEEDS:
        t0 = time.perf_counter()
        shared = _shared(P, sw, day0, pop.n_days, feed, as_of=None, centred=True)
        f = P.fit_population(pop, shared, correction=False)
        whole[feed] = {"rms_m": (f.rms_km * 1e3).tolist(),
                       "median_rms_m": float(np.median(f.rms_km) * 1e3),
                       "wall_s": round(time.perf_counter() - t0, 1)}
        print(f"whole span, {feed}: median rms {whole[feed]['median_rms_m']:.1f} m over "
              f"{len(pop.catalogue)} objects", flush=True)
    results["whole"] = {"objects": len(pop.catalogue), "left_out": len(pop.left_out), **whole}

    # 2. 10-day forecasts ----------------------------------------------------------------------
    cases = []
    for d in AS_OF:
        d_date = datetime.date.fromisoformat(d)
        first = d_date - datetime.timedelta(days=WINDOW_DAYS)
        n_days = WINDOW_DAYS + LEAD_DAYS + 1
        objs, who = _forecast_objects(P, objects, first, d_date, n_days)
        stacked = jax.tree_util.tree_map(lambda *x: np.stack(x), *[o for o, _ in objs])
        sub = P.Population(first, n_days, stacked, tuple(w["catalogue"] for w in who),
                           tuple(w["name"] for w in who), np.array([o[1] for o in objs]), [])
        for feed in FEEDS:
            # the fit sees the days before D only, the same in both futures
            fit_inputs = _shared(P, sw, first, n_days, feed, as_of=d_date)
            f = P.fit_population(sub, fit_inputs, correction=False)
            for future in ("forecast", "observed"):
                shared = fit_inputs if future == "forecast" else _shared(
                    P, sw, first, n_days, feed, as_of=d_date, observed_after=True)
                a = P._call(P._functions()[0], shared, stacked, f.ln_b, f.da,
                            np.zeros((n_days, len(P.HEIGHTS_KM))))
                for k, w in enumerate(who):
                    m = w["sets"]
                    da_pred = float(a[k, m + 1] - a[k, m])
                    cases.append({**w, "as_of": d, "feed": feed, "future": future,
                                  "da_predicted_km": da_pred})
            print(f"{d}, {feed}: {len(who)} objects", flush=True)
    for c in cases:
        c["error"] = (abs(c["da_predicted_km"] - c["da_observed_km"]) / abs(c["da_observed_km"])
                      if np.isfinite(c["da_observed_km"]) else None)
    results["cases"] = cases
    results["wall_s"] = round(time.perf_counter() - t_run, 1)
    results["load"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    out_dir = ROOT / "benchmarks" / "results"
    (out_dir / "msis_inputs.json").write_text(json.dumps(results, indent=1))
    write_tables(results, out_dir)


def _shared(P, sw, first: datetime.date, n_days: int, feed: str, as_of=None,
            centred: bool = False, observed_after: bool = False):
    """The population model's inputs on ``n_days`` from ``first`` for one feed: known on
    ``as_of`` (``None``: the file's own knowledge), or with the days after it as observed."""
    from satdrag_jax.atmosphere.activity import activity_series
    from satdrag_jax.atmosphere.msis import msis_flux_nodes
    from satdrag_jax.atmosphere.msis_activity import day_of_year_phase, msis_activity_tables
    from satdrag_jax.atmosphere.space_weather import TRAILING_DAYS

    lead = TRAILING_DAYS + 1  # the days a trailing mean of Ap needs before the span
    known = None if observed_after else as_of
    long = activity_series(sw, first - datetime.timedelta(days=lead), n_days + lead, as_of=known)
    f107, f107a, ap = (np.array(v[lead:]) for v in (long.f107, long.f107a, long.ap))
    if feed == "81-day means":
        c = np.concatenate([[0.0], np.cumsum(long.ap)])
        k = np.arange(lead, lead + n_days)
        ap = (c[k] - c[k - TRAILING_DAYS]) / TRAILING_DAYS  # Ap's mean of the 81 days before
        if centred:  # the file's centred mean, as the history mode read it
            days = first.toordinal() + np.arange(n_days)
            f107a = sw.f107_center81[np.searchsorted(sw.day, days)]
            ap = _centred(sw, days)
        elif as_of is not None and not observed_after:  # held after the as-of date
            j = (as_of - first).days
            f107a[j:], ap[j:] = f107a[j - 1], ap[j - 1]
        f107 = f107a.copy()
    # One set of tables for both feeds: the fluxes and offsets of either.
    daily = activity_series(sw, first, n_days, as_of=known)
    lo = min(float(f107a.min()), float(daily.f107a.min()))
    hi = max(float(f107a.max()), float(daily.f107a.max()))
    off = daily.f107 - daily.f107a
    tables = msis_activity_tables(msis_flux_nodes(lo, hi), min(float(off.min()), 0.0),
                                  max(float(off.max()), 0.0))
    series = long._replace(day0=first.toordinal(), f107=f107, f107a=f107a, ap=ap)
    return P.shared_inputs(P.restrict_tables(tables, *P.ALTITUDE_RANGE_KM), series,
                           np.asarray(P.HEIGHTS_KM), day_of_year_phase(first.toordinal()))


def _centred(sw, days: np.ndarray) -> np.ndarray:
    """Ap's centred 81-day mean on ``days`` (ordinals), from the file's daily Ap."""
    half = 40
    out = np.empty(days.size)
    for k, day in enumerate(days):
        rows = (sw.day >= day - half) & (sw.day <= day + half) & np.isfinite(sw.ap)
        out[k] = float(np.mean(sw.ap[rows]))
    return out


def _forecast_objects(P, objects, first: datetime.date, d: datetime.date, n_days: int):
    """Each object with enough sets in the 30 days before ``d`` and no manoeuvre, as
    [`ObjectData`][satdrag_jax.estimation.population.ObjectData] whose sets are those (weight 1) and two points at ``d`` and
    ``d + 10`` (weight 0: the model is read there); and what each case needs to be scored."""
    from satdrag_jax.reentry.manoeuvres import detect_manoeuvres
    from satdrag_jax.reentry.predict import days_since_unix

    t0 = float(days_since_unix(np.datetime64(first.isoformat(), "us")))
    t_d = float(days_since_unix(np.datetime64(d.isoformat(), "us")))
    out, who = [], []
    for h in objects:
        ob = h.observations
        if ob is None:
            continue
        t = days_since_unix(ob.epoch)
        keep = (t >= t0) & (t < t_d)
        if int(keep.sum()) < P.MIN_SETS:
            continue
        if detect_manoeuvres(t[keep] - t0, ob.a_km[keep], ob.hp_km[keep]):
            continue
        a_d, a_k = observed_a(t, ob.a_km, t_d), observed_a(t, ob.a_km, t_d + LEAD_DAYS)
        ts, a, e = t[keep] - t0, ob.a_km[keep], ob.e[keep]
        if ts.size > P.MAX_SETS - 2:
            idx = np.unique(np.linspace(0, ts.size - 1, P.MAX_SETS - 2).round().astype(int))
            ts, a, e = ts[idx], a[idx], e[idx]
        m = ts.size
        first_set = np.flatnonzero(keep)[0]
        angles = tuple(0.0 if v is None else float(v[first_set]) for v in (ob.i_deg, ob.argp_deg))
        t_all = np.concatenate([ts, [t_d - t0, t_d - t0 + LEAD_DAYS]])
        obj = P._object(t_all, np.concatenate([a, [a[-1], a[-1]]]), np.concatenate([e, e[-1:]]),
                        angles, n_days)
        w = np.array(obj.w)
        w[m:] = 0.0  # read there, not fitted
        out.append((obj._replace(w=w), m))
        who.append({"catalogue": h.catalogue, "name": h.name, "sets": m,
                    "da_observed_km": a_k - a_d})
    return out, who


def write_tables(results: dict, out_dir: Path) -> None:
    w = results["whole"]
    lines = [
        "# NRLMSIS fed its daily inputs or 81-day means only: the 70 population objects", "",
        f"Measured: {datetime.date.today().isoformat()}", "",
        (f"Machine: {results['machine']} ({results['devices']} devices); load average "
         f"{results['load'][0]} at the start, {results['load'][1]} at the end; "
         f"{results['wall_s']:.0f} s in all."), "",
        ("One B and a0 per object; the averaged equations under NRLMSIS 2.1's global mean at "
         "geodetic heights; no density correction. 81-day means: F10.7 = F10.7a and Ap = "
         "its 81-day mean (centred over the whole span, trailing and held after D for a "
         "forecast); daily: the previous day's F10.7, the trailing 81-day mean, the daily Ap "
         "(after D the library's forecast)."), "",
        f"## Whole span {START} to 2026-04-26 ({w['objects']} objects)", "",
        "| feed | median rms of a, m | fit s |", "|---|---:|---:|",
    ]
    for feed in FEEDS:
        lines.append(f"| {feed} | {w[feed]['median_rms_m']:.1f} | {w[feed]['wall_s']:.0f} |")
    lines += ["", (f"## 10-day forecasts: B and a0 fitted to the {WINDOW_DAYS} days before D "
                   f"(D = {', '.join(AS_OF)})"), "",
              ("Median over cases of |predicted - observed change of the mean a from D to "
               "D + 10| / |observed change|."), "",
              "| space weather after D | 81-day means | daily | cases |", "|---|---:|---:|---:|"]
    for future in ("forecast", "observed"):
        med = {}
        for feed in FEEDS:
            e = [c["error"] for c in results["cases"]
                 if c["feed"] == feed and c["future"] == future and c["error"] is not None]
            med[feed] = (float(np.median(e)), len(e))
        label = "as known at D" if future == "forecast" else "observed"
        lines.append(f"| {label} | {med[FEEDS[0]][0]:.3f} | {med[FEEDS[1]][0]:.3f} | "
                     f"{med[FEEDS[1]][1]} |")
    lines += ["", "Per as-of date (as known at D / observed):", "",
              "| D | 81-day means | daily |", "|---|---|---|"]
    for d in AS_OF:
        row = []
        for feed in FEEDS:
            vals = []
            for future in ("forecast", "observed"):
                e = [c["error"] for c in results["cases"] if c["as_of"] == d and c["feed"] == feed
                     and c["future"] == future and c["error"] is not None]
                vals.append(f"{np.median(e):.3f}")
            row.append(" / ".join(vals))
        lines.append(f"| {d} | {row[0]} | {row[1]} |")
    lines += ["", "Command: `python benchmarks/msis_inputs.py`", ""]
    text = "\n".join(lines)
    print(text)
    (out_dir / "msis_inputs.md").write_text(text)


if __name__ == "__main__":
    main()
