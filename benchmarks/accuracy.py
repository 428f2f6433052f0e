"""Accuracy study: averaged, laplace and analytic against the exact model over (e0, H, eps).

    python benchmarks/accuracy.py [--max-revolutions 20000]

Grid: e0 in {0.05, 0.1, 0.2, 0.4, 0.8}, H in {10, 20, 60} km, eps in {1e-5, 1e-4, 1e-3}, the
perigee 10 km above r1 = 6520 km, Cx = 1, run until e = e0 / 2. Every model runs every case;
the exact run is skipped where the averaged one needs more than ``--max-revolutions``
revolutions (it would take minutes). Errors are the relative duration error and the perigee
change error (km) against exact. Writes ``benchmarks/results/accuracy.md`` and
``docs/accuracy.png``.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import satdrag_jax as sd

E0 = (0.05, 0.1, 0.2, 0.4, 0.8)
H_KM = (10.0, 20.0, 60.0)
EPS = (1e-5, 1e-4, 1e-3)
CHEAP = ("averaged", "laplace", "analytic")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-revolutions", type=int, default=20000)
    args = ap.parse_args()
    rows = []
    t_start = time.perf_counter()
    for e0, h, eps in itertools.product(E0, H_KM, EPS):
        sc = sd.load_scenario("paper-1", **{
            "orbit.e0": e0, "orbit.rp0_km": 6530.0, "atmosphere.H_km": h, "vehicle.eps": eps,
            "stop.e": e0 / 2.0, "solver.max_revolutions": 10 * args.max_revolutions,
        })
        res = {m: sd.run(sc, model=m) for m in CHEAP}
        revs = float(res["averaged"].revolutions)
        ex = sd.run(sc, model="exact") if revs <= args.max_revolutions else None
        row = {"e0": e0, "H": h, "eps": eps, "lp": float(res["averaged"].lambda_p_min), "revs": revs,
               "exact_t": np.nan if ex is None else float(ex.t_hours)}
        for m in CHEAP:
            r = res[m]
            if ex is None or ex.status_name != "stopped":
                row[m] = (np.nan, np.nan)
            else:
                row[m] = (float(r.t_hours / ex.t_hours - 1.0), float(r.drp_km - ex.drp_km))
            row[m + "_valid"] = bool(r.in_validity)
        rows.append(row)
        print(f"e0 {e0:5.2f} H {h:4.0f} eps {eps:.0e} lambda_p {row['lp']:7.1f} revs {revs:9.1f} "
              + " ".join(f"{m} {row[m][0]:+.2e}" for m in CHEAP), flush=True)
    wall = time.perf_counter() - t_start
    lines = [
        "# Accuracy of the averaged, laplace and analytic models against exact",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        ("Cases: perigee 10 km above r1 = 6520 km, Cx = 1, from e0 to e0/2. dt: relative duration "
         "error; d(drp): perigee change error, km; lambda p: smallest over the run; '-': exact "
         f"skipped (more than {args.max_revolutions} revolutions). * marks a run outside the "
         "model's validity flag. Command: `python benchmarks/accuracy.py`; "
         f"wall {wall:.0f} s."),
        "",
        ("| e0 | H km | eps | lambda p | revs | exact h | averaged dt | averaged d(drp) | laplace dt"
         " | laplace d(drp) | analytic dt | analytic d(drp) |"),
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        cells = []
        for m in CHEAP:
            dt, dd = r[m]
            star = "" if r[m + "_valid"] else "*"
            cells += ["-" if np.isnan(dt) else f"{dt:+.2e}{star}", "-" if np.isnan(dd) else f"{dd:+.4f}"]
        lines.append(f"| {r['e0']} | {r['H']:.0f} | {r['eps']:.0e} | {r['lp']:.1f} | {r['revs']:.0f} | "
                     + ("-" if np.isnan(r["exact_t"]) else f"{r['exact_t']:.2f}") + " | "
                     + " | ".join(cells) + " |")
    # Summary: worst error per model inside / outside its validity flag.
    lines += ["", "| model | worst dt (valid) | worst dt (flagged) | worst d(drp) km (valid) |",
              "|---|---:|---:|---:|"]
    for m in CHEAP:
        v = [abs(r[m][0]) for r in rows if r[m + "_valid"] and not np.isnan(r[m][0])]
        f = [abs(r[m][0]) for r in rows if not r[m + "_valid"] and not np.isnan(r[m][0])]
        d = [abs(r[m][1]) for r in rows if r[m + "_valid"] and not np.isnan(r[m][1])]
        lines.append(f"| {m} | {max(v, default=np.nan):.2e} | {max(f, default=np.nan):.2e} | "
                     f"{max(d, default=np.nan):.4f} |")
    text = "\n".join(lines)
    print(text)
    root = Path(__file__).parent
    (root / "results").mkdir(exist_ok=True)
    (root / "results" / "accuracy.md").write_text(text + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=120)
        for m, mk in zip(CHEAP, "o^s"):
            lp = [r["lp"] for r in rows if not np.isnan(r[m][0])]
            dt = [max(abs(r[m][0]), 1e-9) for r in rows if not np.isnan(r[m][0])]
            ax.loglog(lp, dt, mk, label=m, alpha=0.75)
        ax.set_xlabel("lambda p (smallest over the run)")
        ax.set_ylabel("|relative duration error| vs exact")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        ax.set_title("Cheaper models against exact integration")
        fig.tight_layout()
        docs = root.parent / "docs"
        docs.mkdir(exist_ok=True)
        fig.savefig(docs / "accuracy.png")
    except ImportError:
        pass


if __name__ == "__main__":
    main()
