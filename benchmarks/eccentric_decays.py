"""Eccentric decays: the re-entry predictor on decays the exact model makes, e0 from 0.01 to 0.2.

    python benchmarks/eccentric_decays.py [--data ../shared/data] [--n 20]

The re-entry predictor fits ``ln B`` and the mean semi-major axis to the sets with the averaged
model, starting ``e`` at the first fitted set's value. For each e0 in {0.01, 0.05, 0.1, 0.2}
(perigee heights giving lifetimes of three months to a year or so, i = 51.6 deg, B = 0.01 m^2/kg, from
2023-06-01 under the observed space weather), the truth is the exact model (the osculating
equations integrated revolution by revolution, NRLMSIS 2.1's global mean at geodetic heights
fed its daily inputs, the same law as the predictor's), its state recorded after every revolution's drag pass.
Two sets a day are taken from it (the nearest revolution's ``a`` and ``e``: between perigee
passes drag leaves them nearly constant, so they stand for the revolution's means) with TLE-like scatter
(40 m in ``a``, 2e-5 in ``e``). Then:

1. **The model.** The averaged model from the exact state 30, 10 and 3 days before the exact
   re-entry, with the true B: its re-entry against the exact one, in % of the remaining life.
2. **The fit.** ``predict_reentry`` as of those dates with the observed space weather after
   them (the model's and the fit's error, not the activity forecast's): the central date's
   error in % of the remaining life, the fitted B against the true one, and the error of the
   fitted perigee height at the last set.

Writes ``benchmarks/results/eccentric_decays.md`` and ``.json``.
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

ROOT = Path(__file__).resolve().parents[1]
START = datetime.date(2023, 6, 1)
CASES = ((0.01, 280.0), (0.05, 200.0), (0.1, 185.0), (0.2, 160.0))
"""(e0, initial perigee height km)."""
B_M2_KG = 0.01
INCLINATION_DEG, ARGP_DEG = 51.6, 30.0
A_NOISE_KM, E_NOISE = 0.04, 2e-5
HORIZONS = (30.0, 10.0, 3.0)
MAX_DAYS = 500
SEED = 2026


def exact_decay(e0: float, hp0: float, sw):
    """The exact model's decay: times (days since 1970) of the apogees, ``a`` and ``e`` there,
    and the re-entry time (days since 1970)."""
    import jax
    import jax.numpy as jnp

    from satdrag_jax.atmosphere.activity import activity_series
    from satdrag_jax.atmosphere.msis_activity import day_of_year_phase
    from satdrag_jax.constants import R_E_KM
    from satdrag_jax.reentry import model as M
    from satdrag_jax.runner import solve_params

    series = activity_series(sw, START, MAX_DAYS + 5,
                             as_of=START + datetime.timedelta(days=MAX_DAYS + 5))
    inputs = (jnp.asarray(series.f107), jnp.asarray(series.f107a), jnp.asarray(series.ap),
              day_of_year_phase(series.day0), M.activity_tables(), None)
    config, fixed = M._prepared(1e-9)
    a0 = (R_E_KM + hp0) / (1.0 - e0)
    prm = M._params(config, fixed, np.log(B_M2_KG), a0, M.orbit_shape(e0, INCLINATION_DEG,
                                                                      ARGP_DEG),
                    inputs, 0.0, float(MAX_DAYS))
    # one row per revolution (88-110 minutes), recorded after its drag pass
    passes = int(MAX_DAYS * 1440 / 88) + 16
    out = jax.jit(lambda p: solve_params(p, config, "exact", passes))(prm)
    h = {k: np.asarray(v) for k, v in out.history.items()}
    t = h["t_hours"] / 24.0
    apo = np.isfinite(t)
    a = h["p_km"] / (1.0 - h["e"] ** 2)
    t0 = start_day()
    if not float(out.hp_km) <= M.REENTRY_PERIGEE_KM + 1.0:
        raise SystemExit(f"e0 {e0}: no re-entry within {MAX_DAYS} days")
    return t0 + t[apo], a[apo], h["e"][apo], t0 + float(out.t_hours) / 24.0, inputs


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--n", type=int, default=20, help="ensemble members (the central date is scored)")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import satdrag_jax as sd  # noqa: F401
    from satdrag_jax.atmosphere.space_weather import load_space_weather, use_space_weather
    from satdrag_jax.constants import R_E_KM
    from satdrag_jax.estimation.observations import assemble
    from satdrag_jax.reentry import model as M
    from satdrag_jax.reentry import predict_reentry
    from satdrag_jax.reentry.predict import days_since_unix, from_days, iso_utc, parse_utc

    sw_path = Path(args.data) / "SW-All.csv"
    use_space_weather(sw_path)
    sw = load_space_weather(sw_path)
    rng = np.random.default_rng(SEED)
    load0 = os.getloadavg()[0]
    wall0 = time.perf_counter()
    rows = []
    for e0, hp0 in CASES:
        t0 = time.perf_counter()
        t_apo, a_apo, e_apo, t_true, inputs = exact_decay(e0, hp0, sw)
        print(f"e0 {e0}: exact re-entry after {t_true - t_apo[0]:.1f} days "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        # two sets a day, the nearest apogee's elements, with scatter, while above 120 km
        times = np.arange(t_apo[0] + 0.25, t_true - 0.5, 0.5) + rng.uniform(-0.2, 0.2)
        k = np.clip(np.searchsorted(t_apo, times), 0, t_apo.size - 1)
        hp = a_apo[k] * (1.0 - e_apo[k]) - R_E_KM
        k = k[hp > 120.0]
        a_obs = a_apo[k] + A_NOISE_KM * rng.standard_normal(k.size)
        e_obs = np.clip(e_apo[k] + E_NOISE * rng.standard_normal(k.size), 0.0, None)
        epoch = np.array([from_days(v) for v in t_apo[k]])
        obs = assemble(epoch, None, e_obs, None, a_obs, None, f"exact decay e0 {e0}",
                       lambda i: f"set {i}", "99000", f"EXACT E0 {e0}",
                       np.full(k.size, INCLINATION_DEG), np.full(k.size, ARGP_DEG))
        for horizon in HORIZONS:
            t_as_of = t_true - horizon
            # 1. the averaged model from the exact state at the as-of date, the true B
            j = int(np.searchsorted(t_apo, t_as_of))
            orbit = M.orbit_shape(float(e_apo[j]), INCLINATION_DEG, ARGP_DEG)
            _, _, t_end, hit = M.jitted_decay(1e-9)(
                np.log(B_M2_KG), float(a_apo[j]), orbit, inputs, float(t_apo[j] - start_day()),
                np.zeros(2), float(MAX_DAYS))
            model_err = 100.0 * (t_apo[j] + float(t_end) - t_true) / (t_true - t_apo[j])
            # 2. the predictor
            p = predict_reentry(obs, as_of=iso_utc(from_days(t_as_of)), n=args.n,
                                future_activity="observed", horizon_days=float(MAX_DAYS))
            c = p.fit.get("central_reentry_utc")
            central = float(days_since_unix(parse_utc(c))) if c else np.nan
            fit_err = 100.0 * (central - t_true) / horizon
            b = p.fit.get("ballistic_coefficient_m2_kg", np.nan)
            last = np.flatnonzero(t_apo[k] <= t_as_of)[-1]
            row = {"e0": e0, "horizon_days": horizon, "e_at_as_of": float(e_apo[j]),
                   "model_error_pct": float(model_err) if bool(hit) else None,
                   "fit_error_pct": float(fit_err), "status": p.status,
                   "b_ratio": float(b / B_M2_KG), "e_first_set": p.fit.get("e0"),
                   "window_days": p.fit.get("window_days"), "last_set_e": float(e_apo[k][last])}
            rows.append(row)
            print(f"  {horizon:g} d: averaged model {row['model_error_pct']:+.2f} %, "
                  f"predictor {fit_err:+.2f} %, B x{row['b_ratio']:.3f}", flush=True)
    write(rows, load0, time.perf_counter() - wall0, args)


def start_day() -> float:
    """Day 0 of the inputs (START's 00:00 UT), days since 1970."""
    from satdrag_jax.reentry.predict import days_since_unix

    return float(days_since_unix(np.datetime64(START.isoformat(), "us")))


def write(rows, load0, wall, args) -> None:
    lines = ["# Eccentric decays: the predictor on the exact model's decays", "",
             f"Measured: {datetime.date.today().isoformat()}", "",
             (f"Machine: {machine()}; load average {load0:.2f} at the start, "
              f"{os.getloadavg()[0]:.2f} at the end; {wall:.0f} s in all."), "",
             (f"B = {B_M2_KG} m^2/kg, i = {INCLINATION_DEG} deg, from {START}; sets twice a "
              f"day with {A_NOISE_KM * 1e3:.0f} m and {E_NOISE:g} of scatter; the space weather "
              "after the as-of date as observed. Errors in % of the remaining life (positive: "
              "late)."), "",
             ("| e0 | days out | e then | averaged model, true B | predictor | fitted B / true "
              "| window days |"),
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        m = "-" if r["model_error_pct"] is None else f"{r['model_error_pct']:+.2f}"
        lines.append(f"| {r['e0']} | {r['horizon_days']:g} | {r['e_at_as_of']:.4f} | {m} | "
                     f"{r['fit_error_pct']:+.2f} | {r['b_ratio']:.3f} | "
                     f"{r['window_days']:.1f} |")
    lines += ["", f"Command: `python benchmarks/eccentric_decays.py --n {args.n}`", ""]
    text = "\n".join(lines)
    print(text)
    out = ROOT / "benchmarks" / "results"
    (out / "eccentric_decays.md").write_text(text)
    (out / "eccentric_decays.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
