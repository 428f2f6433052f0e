"""Re-entry hindcasts on real objects: predict as one could have, score against what happened.

    python benchmarks/reentry_hindcast.py [--n 1000] [--data ../shared/data] [--quick]

For every object of ``DATA/reentry/objects.json`` and Kosmos 482, at 90, 30, 10 and 3 days
before the real re-entry, ``satdrag_jax.predict_reentry(..., as_of=truth - h)`` sees only the
sets and space weather before that date. A horizon counts where the data reach it: a set
within ``max(3, h / 3)`` days before the as-of date (the predictor's own rule for enough
data); elsewhere the row says so and is not scored. Kosmos 482's sets stop 128 days out, so it
is scored from its last set (as of 2025-01-02T12:00Z), and Tiangong 1 from its 2017-Q4 sets
alone as well. Stale sets: Tiangong 1, SZ-11 and Delfi-PQ thinned to one set every 12 days, as
of 30 days before re-entry (the last set 15 days old), flagged ``stale_days`` and predicted
from the last set; they are left out of the spread's calibration.

Scoring: the error is the ensemble median minus the re-entry, in % of the remaining lifetime
(truth minus as-of). A re-entry known only to the day (``reentry_window_utc``; Kosmos 482's
date) is scored against that window: the error is the distance from the median to it, and the
5-95 % window holds it when the two overlap. A case with no date (``manoeuvring``,
``insufficient_data``) counts as an infinite error and a miss. Medians are pooled over the
cases.

Both numbers chosen on these objects are chosen leaving each object out: a first pass makes
the central prediction of every case at each window fraction of ``FRACTIONS`` (the final fit's
span as a fraction of the first fit's remaining life); each object is then predicted with the
fraction of least median central error over the other objects' cases, and its ensemble's
spread of ``ln B`` calibrated on the other objects' cases at that fraction (the 90th
percentile of ``|ln(T_true / T_central)|`` over 1.645), so no object helps set its own
window or fit span. The library's defaults, ``WINDOW_FRACTION`` and ``LN_B_SPREAD``, are
compared with the values chosen on all of them.

The baseline, in the same run and table: the field's simple standard method, one ballistic
coefficient fitted to the mean semi-major axes of the last 30 days before the as-of date, the
NRLMSIS 2.1 global mean read above the sphere (no latitude), the flux and Ap held at their
81-day means as known on the as-of date, for the fit and the prediction alike; its date is the
re-entry of that one decay ([`baseline`][baseline]). It shares the library's decay model and fit,
so only the method differs. Where the re-entry is known to the minute (``reentry_utc`` without a
window) the 3-day mean signed error is given too.

Writes ``benchmarks/results/reentry_hindcast.md`` (tables), ``reentry_hindcast.json`` (every
case) and ``reentry_hindcast.png`` (errors and windows), and the fan chart of one case,
``reentry_fan.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import machine

ROOT = Path(__file__).resolve().parents[1]
HORIZONS = (90, 30, 10, 3)
SCORED = (30, 10, 3)  # the horizons the summary pools (90 days is reported beside)
KOSMOS_AS_OF = "2025-01-02T12:00:00Z"
STALE = ("TIANGONG 1", "SZ-11 MODULE (Shenzhou-11 orbital module)", "DELFI-PQ")
STALE_EVERY_DAYS, STALE_LAST_DAYS = 12.0, 15.0
FRACTIONS = (0.15, 0.25, 0.4, 0.6, 1.0)
"""The window fractions the first pass tries (``predict_reentry(window_fraction=...)``)."""
"""The stale-set cases: these objects thinned to one set every 12 days, as of 30 days before
re-entry, the last set 15 days old (a 30-day prediction is normally made from one within 10)."""


def thinned(obs, as_of, every=STALE_EVERY_DAYS, last=STALE_LAST_DAYS):
    """``obs`` with one set every ``every`` days, the last ``last`` days before ``as_of``
    (days since 1970)."""
    import satdrag_jax as sd
    from satdrag_jax.reentry.predict import days_since_unix

    t = days_since_unix(obs.epoch)
    keep, mark = [], as_of - last
    for k in range(t.size - 1, -1, -1):
        if t[k] <= mark:
            keep.append(k)
            mark = t[k] - every
    keep = np.array(sorted(keep))
    return sd.Observations(*(np.asarray(c)[keep] if isinstance(c, np.ndarray) else c for c in obs))


def cases(data: Path):
    """``(label, object, file, as_of, truth_lo, truth_hi, horizon, kind)`` for every case."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import satdrag_jax as sd
    from satdrag_jax.reentry.predict import days_since_unix, from_days, parse_utc

    objects = json.loads((data / "reentry" / "objects.json").read_text())
    objects.append({"name": "KOSMOS 482", "file": "../kosmos482_6073.tle", "controlled": False,
                    "reentry_utc": "2025-05-10T12:00Z",
                    "reentry_window_utc": ["2025-05-10T00:00Z", "2025-05-11T00:00Z"]})
    out = []
    for o in objects:
        path = data / "reentry" / o["file"]
        obs = sd.load_observations(path)
        t = days_since_unix(obs.epoch)
        window = o.get("reentry_window_utc") or (o["reentry_utc"], o["reentry_utc"])
        minute = not o.get("reentry_window_utc")
        lo, hi = (float(days_since_unix(parse_utc(w))) for w in window)
        truth = float(days_since_unix(parse_utc(o["reentry_utc"])))
        for h in HORIZONS:
            as_of = truth - h
            before = t[t <= as_of]
            reach = before.size >= 3 and as_of - before[-1] <= max(3.0, h / 3.0)
            out.append({"name": o["name"], "path": str(path), "h": h, "as_of": as_of, "lo": lo, "hi": hi,
                            "controlled": o["controlled"], "reach": bool(reach), "kind": "horizon",
                        "minute": minute})
        if o["name"] == "KOSMOS 482":
            as_of = float(days_since_unix(parse_utc(KOSMOS_AS_OF)))
            out.append({"name": o["name"], "path": str(path), "h": round(truth - as_of, 1),
                            "as_of": as_of, "lo": lo, "hi": hi, "controlled": False, "reach": True,
                            "kind": "last set"})
        if o["name"] in STALE:
            as_of = truth - 30
            out.append({"name": o["name"], "path": thinned(obs, as_of), "h": 30, "as_of": as_of,
                        "lo": lo, "hi": hi, "controlled": False, "reach": True,
                        "kind": "stale sets", "minute": minute})
        if o["name"] == "TIANGONG 1":
            q4 = (obs.epoch >= np.datetime64("2017-10-01")) & (obs.epoch < np.datetime64("2018-01-01"))
            sub = sd.Observations(*(np.asarray(c)[q4] if isinstance(c, np.ndarray) else c
                                    for c in obs))
            as_of = float(t[q4][-1])
            out.append({"name": o["name"], "path": sub, "h": round(truth - as_of, 1), "as_of": as_of,
                            "lo": lo, "hi": hi, "controlled": False, "reach": True, "kind": "2017-Q4 sets"})
    for c in out:
        c["as_of_utc"] = str(from_days(c["as_of"]))[:19] + "Z"
    return out


BASELINE_DAYS = 30.0
"""The baseline's fit window before the as-of date, days."""


def baseline(c):
    """The simple standard method's re-entry (days since 1970, or None) for case ``c``."""
    import datetime

    import jax.numpy as jnp

    import satdrag_jax as sd
    from satdrag_jax.atmosphere.activity import activity_series
    from satdrag_jax.atmosphere.msis_activity import day_of_year_phase
    from satdrag_jax.reentry.fit import fit_ballistic
    from satdrag_jax.reentry.model import activity_tables, jitted_decay, orbit_shape
    from satdrag_jax.reentry.predict import days_since_unix

    obs = c["path"] if isinstance(c["path"], sd.Observations) else sd.load_observations(c["path"])
    t = days_since_unix(obs.epoch)
    sel = (t <= c["as_of"]) & (t >= c["as_of"] - BASELINE_DAYS)
    if sel.sum() < 3:
        return None
    t, a, e = t[sel], obs.a_km[sel], obs.e[sel]
    ordinal_1970 = datetime.date(1970, 1, 1).toordinal()
    day0 = int(np.floor(t[0])) - 1
    as_of_day = int(np.floor(c["as_of"])) + ordinal_1970
    n_days = 2048
    series = activity_series(None, day0 + ordinal_1970, n_days, as_of=as_of_day)
    known = series.known
    fa = float(series.f107a[known][-1])
    ap = float(np.mean(series.ap[known][-81:]))
    flat = (np.full(n_days, fa), np.full(n_days, fa), np.full(n_days, ap))
    inputs = (*flat, day_of_year_phase(series.day0), activity_tables(), None)
    orbit = orbit_shape(float(e[0]))  # i = 0: the sphere
    fit = fit_ballistic(t, a, orbit, inputs, t[0] - day0)
    run = jitted_decay()
    inputs_j = (*(jnp.asarray(v) for v in inputs[:4]), *inputs[4:])
    _, _, t_end, hit = run(fit.x[0], fit.x[1], orbit, inputs_j, t[0] - day0, jnp.zeros(2),
                           float(n_days - 2 - (t[0] - day0)))
    return float(t[0] + t_end) if bool(hit) else None


def score(median, q5, q95, c):
    """Signed error (days) of the median against the truth window, and whether 5-95 % holds it."""
    if median is None:
        return None, False
    err = 0.0 if c["lo"] <= median <= c["hi"] else (median - c["hi"] if median > c["hi"]
                                                     else median - c["lo"])
    return err, bool(q5 <= c["hi"] and q95 >= c["lo"])


def predict(c, n, spread, fraction, seed=0, plot_data=False):
    import satdrag_jax as sd
    from satdrag_jax.reentry.predict import days_since_unix, from_days

    r = sd.predict_reentry(c["path"], as_of=from_days(c["as_of"]), n=n, seed=seed,
                           ln_b_spread=spread, plot_data=plot_data, window_fraction=fraction)
    central = r.fit.get("central_reentry_utc")
    row = {"status": r.status, "wall_s": r.wall_s, "sets": r.used[2], "window_days": r.fit.get("window_days"),
           "stale_days": r.stale_days,
               "central": float(days_since_unix(np.datetime64(central.rstrip("Z")))) if central else None}
    if r.status == "predicted":
        q = [c["as_of"] + v for v in r.remaining_days]
        row.update(q5=q[0], q50=q[1], q95=q[2] if np.isfinite(q[2]) else np.inf)
    return row, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="ensemble members (default 1000)")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--quick", action="store_true", help="three objects, 100 members")
    args = ap.parse_args(argv)
    os.environ.setdefault("SATDRAG_SPACE_WEATHER", str(args.data / "SW-All.csv"))
    from satdrag_jax.cli import host_devices

    host_devices()  # the batches split over the cores, as in `satdrag reentry`
    import satdrag_jax as sd
    from satdrag_jax.reentry.predict import LN_B_SPREAD, WINDOW_FRACTION

    t_all = time.perf_counter()
    todo = cases(args.data)
    if args.quick:
        keep = {"DELFI-PQ", "CZ-5B R/B (2021, Tianhe launch)", "TIANGONG 2"}
        todo = [c for c in todo if c["name"] in keep]
        args.n = 100
    # pass 1: the central predictions at every fraction (the ensemble's size does not change them)
    for c in todo:
        c["centrals"] = {}
        if c["reach"]:
            for f in FRACTIONS:
                row, _ = predict(c, 20, LN_B_SPREAD, f)
                c["centrals"][f] = row["central"]
            print(f"central  {c['name'][:24]:24s} {c['kind']:>12s} h={c['h']:6}: {row['status']}",
                  flush=True)
    calibrating = [c for c in todo if c["reach"] and c["kind"] != "stale sets"]
    names = sorted({c["name"] for c in calibrating})
    central_err = {f: median_central_error(calibrating, f) for f in FRACTIONS}
    fraction_all = min(FRACTIONS, key=lambda f: central_err[f])
    fraction_of = {x: min(FRACTIONS, key=lambda f: median_central_error(
        [c for c in calibrating if c["name"] != x], f)) for x in names}
    spread_all = spread_of(calibrating, fraction_all)
    # pass 2: each object's ensemble with the spread calibrated on the others
    rows = []
    for c in todo:
        out = {"name": c["name"], "kind": c["kind"], "h": c["h"], "as_of_utc": c["as_of_utc"],
                   "reach": c["reach"], "remaining": c["hi"] - c["as_of"]}
        if c["reach"]:
            # an object with no calibrating case of its own takes the choice made on all
            fraction = fraction_of.get(c["name"], fraction_all)
            spread = spread_of([o for o in calibrating if o["name"] != c["name"]], fraction)
            fan = c["name"] == "SQX-1 R/B" and c["h"] == 10
            row, r = predict(c, args.n, spread, fraction, plot_data=fan)
            if fan and r.status == "predicted":
                from satdrag_jax.plotting.reentry import plot_reentry
                from satdrag_jax.reentry.predict import from_days

                plot_reentry(r, str(args.out / "reentry_fan.png"), truth_utc=from_days(c["hi"]))
            err, holds = score(row.get("q50"), row.get("q5"), row.get("q95"), c)
            remaining = max(c["hi"] - c["as_of"], 1e-3)
            base = baseline(c)
            base_err, _ = score(base, base, base, c)
            out.update(baseline=base, base_err_days=base_err,
                       base_rel=abs(base_err) / remaining if base_err is not None else np.inf,
                       signed=(row["q50"] - c["hi"]) / remaining if row.get("q50") else None,
                       base_signed=(base - c["hi"]) / remaining if base is not None else None,
                       minute=c.get("minute", False))
            out.update(row, spread=spread, fraction=fraction, err_days=err, holds=holds,
                       rel=abs(err) / remaining if err is not None else np.inf,
                       half=(row["q95"] - row["q5"]) / 2 / remaining if err is not None else None)
            print(f"ensemble {c['name'][:24]:24s} {c['kind']:>12s} h={c['h']:6}: {row['status']:>18s} "
                  + (f"err {err:+7.2f} d ({100 * out['rel']:5.1f} %) holds {holds} "
                     f"half {100 * out['half']:5.1f} % " if err is not None else "")
                  + f"({row['wall_s']:.1f} s)", flush=True)
        rows.append(out)
    wall = time.perf_counter() - t_all
    choice = {"spread_all": spread_all, "spread_default": LN_B_SPREAD,
              "fraction_all": fraction_all, "fraction_default": WINDOW_FRACTION,
              "central_error": central_err}
    report(rows, choice, args, wall, sd.__version__)


def central_error(c, f):
    """|central - truth| / remaining life of case ``c`` at fraction ``f`` (inf: no date)."""
    t = c["centrals"].get(f)
    if t is None:
        return np.inf
    err, _ = score(t, t, t, c)
    return abs(err) / max(c["hi"] - c["as_of"], 1e-3)


def median_central_error(cs, f):
    return float(np.median([central_error(c, f) for c in cs])) if cs else np.inf


def spread_of(cs, f):
    """The spread of ln B that covers 90 % of the cases ``cs`` at fraction ``f``: the 90th
    percentile of ``|ln(T_true / T_central)|`` over 1.645 (the truth clamped to its window)."""
    lnr = []
    for c in cs:
        t = c["centrals"].get(f)
        if t is not None:
            target = min(max(t, c["lo"]), c["hi"])
            lnr.append(abs(np.log(max(target - c["as_of"], 1e-3) / max(t - c["as_of"], 1e-3))))
    return float(np.quantile(lnr, 0.9) / 1.645)


def summary(rows, names, horizons, kinds=("horizon",)):
    sel = [r for r in rows if r["name"] in names and r["reach"]
           and (r["kind"] != "horizon" or r["h"] in horizons) and r["kind"] in kinds]
    rel = [r["rel"] for r in sel]
    base = [r.get("base_rel", np.inf) for r in sel]
    halves = [r["half"] for r in sel if r.get("half") is not None]
    return {"cases": len(sel), "predicted": sum(r.get("status") == "predicted" for r in sel),
                "median_rel": float(np.median(rel)) if rel else None,
                "baseline_median_rel": float(np.median(base)) if base else None,
                "coverage": float(np.mean([r["holds"] for r in sel])) if sel else None,
                "mean_half": float(np.mean(halves)) if halves else None}


def report(rows, choice, args, wall, version):
    free = sorted({r["name"] for r in rows if r["name"] not in ("TIANGONG 2", "KOSMOS 482")})
    groups = [
        ("nine free decays, 30/10/3 d", summary(rows, free, SCORED)),
        ("nine free decays + Kosmos 482 from its last set",
         summary(rows, free + ["KOSMOS 482"], SCORED, ("horizon", "last set"))),
        ("nine free decays, 90 d", summary(rows, free, (90,))),
        ("stale sets: three objects, a set every 12 days, the last 15 d old, 30 d",
         summary(rows, list(STALE), (30,), ("stale sets",))),
    ]
    lines = ["# Re-entry hindcasts", "",
             f"`python benchmarks/reentry_hindcast.py --n {args.n}`" + (" --quick" if args.quick else ""),
             f"({machine()}; satdrag_jax {version}; {wall / 60:.1f} min in all).", "",
             "| group | cases | with a date | median error / remaining life | baseline's | 5-95 % holds it | mean half-width |",
             "|---|---|---|---|---|---|---|"]
    for label, s in groups:
        if s["cases"]:
            lines.append(f"| {label} | {s['cases']} | {s['predicted']} | {100 * s['median_rel']:.1f} % | "
                         f"{100 * s['baseline_median_rel']:.1f} % | "
                         f"{100 * s['coverage']:.0f} % | "
                         + (f"{100 * s['mean_half']:.0f} % |" if s["mean_half"] is not None else "- |"))
    minute = [r for r in rows if r.get("minute") and r["reach"] and r["kind"] == "horizon"
              and r["h"] == 3 and r.get("signed") is not None]
    if minute:
        names = ", ".join(sorted(r["name"].split(" (")[0] for r in minute))
        base = [r["base_signed"] for r in minute if r.get("base_signed") is not None]
        lines += ["", (f"Re-entries known to the minute ({names}), 3 days out: mean signed error "
                  f"{100 * np.mean([r['signed'] for r in minute]):+.1f} % of the remaining life "
                  f"(baseline {100 * np.mean(base):+.1f} %), against `reentry_utc`.")]
    err = choice["central_error"]
    lines += ["", ("Window fraction, leave-one-object-out: the median central error / remaining life "
                   "over every calibrating case at each fraction: "
                   + ", ".join(f"{f:g}: {100 * err[f]:.1f} %" for f in sorted(err))
                   + f"; chosen on all objects {choice['fraction_all']:g} (default "
                   f"`WINDOW_FRACTION` = {choice['fraction_default']:g}); each object is predicted "
                   "with the fraction chosen on the others (column `fraction`)."),
              "", (f"Spread of ln B: default `LN_B_SPREAD` = {choice['spread_default']}; calibrated "
                   f"on all cases at {choice['fraction_all']:g}: {choice['spread_all']:.3f}; each "
                   "object's ensemble uses the spread of the others at its fraction (column `spread`)."),
              "", "| object | case | as of (UTC) | status | sets | fraction | window, d | error, d | error / life | baseline | holds | half-width | spread | wall, s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        case = f"{r['h']} d" if r["kind"] == "horizon" else f"{r['kind']} ({r['h']} d)"
        if not r["reach"]:
            lines.append(f"| {r['name']} | {case} | {r['as_of_utc']} | data do not reach | | | | | | | | | | |")
            continue
        if r.get("err_days") is None:
            lines.append(f"| {r['name']} | {case} | {r['as_of_utc']} | {r['status']} | {r['sets']} | "
                         f"{r['fraction']:g} | | | inf | "
                         f"{_pct(r.get('base_rel'))} | no | | | {r['wall_s']:.1f} |")
            continue
        lines.append(f"| {r['name']} | {case} | {r['as_of_utc']} | {r['status']} | {r['sets']} | "
                     f"{r['fraction']:g} | {r['window_days']:.1f} | {r['err_days']:+.2f} | {100 * r['rel']:.1f} % | "
                     f"{_pct(r.get('base_rel'))} | "
                     f"{'yes' if r['holds'] else 'no'} | {100 * r['half']:.0f} % | {r['spread']:.3f} | {r['wall_s']:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    suffix = "-quick" if args.quick else ""
    (args.out / f"reentry_hindcast{suffix}.md").write_text(text)
    (args.out / f"reentry_hindcast{suffix}.json").write_text(json.dumps(rows, indent=1, default=float))
    figure(rows, args.out / f"reentry_hindcast{suffix}.png")


def _pct(x):
    return "" if x is None else ("inf" if not np.isfinite(x) else f"{100 * x:.1f} %")


def figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["reach"] and r.get("err_days") is not None]
    fig, ax = plt.subplots(figsize=(9, 0.28 * len(sel) + 1.2), constrained_layout=True)
    for k, r in enumerate(sel):
        ref, life = r["q50"] - r["err_days"], r["remaining"]  # the truth point nearest the median
        q5, q95 = (100 * (r[q] - ref) / life for q in ("q5", "q95"))
        ax.plot([q5, min(q95, 1e3)], [k, k], color="C0" if r["holds"] else "C3", lw=2)
        ax.plot(100 * r["err_days"] / life, k, "o", color="k", ms=3)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(range(len(sel)), [f"{r['name'][:18]} {r['h']} d" for r in sel], fontsize=7)
    ax.set_xlabel("median and 5-95 % window against the re-entry, % of the remaining life")
    ax.set_xlim(-100, 100)
    ax.grid(alpha=0.3, axis="x")
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
