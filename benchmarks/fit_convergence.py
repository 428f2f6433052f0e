"""The kosmos482-msis fit from ten starts, and its cost along a line through the optimum.

    python benchmarks/fit_convergence.py [--points 200] [--no-fits]

1. The three-parameter NRLMSIS fit of Kosmos 482 (eps, beta, gamma; ``satdrag fit
   ../shared/data/kosmos482_6073.tle --scenario kosmos482-msis --params ...`` with its
   defaults: the fixed step grid, the misfit scales estimated by the fit) from the documented
   start (eps = 1.667e-6, beta = gamma = 0), from the packaged values, and from the 8 corners
   eps x (0.8, 1.2), beta +-0.3, gamma +-0.3 about the packaged optimum. For each: the
   iterations, the wall time (one process: the first fit compiles), how it stopped, whether
   ``satdrag fit`` would exit 0 (converged and every key determined), and how far its answer
   lies from the documented start's, in that fit's standard errors.
2. The cost on the fit's final grid and with the adaptive solver's steps along
   ``L (1, 1, 1) / sqrt(3)`` (``L`` the Cholesky factor of the cost's covariance) over +-3
   standard errors: the largest deviation from a polynomial fitted to the points (degree 4,
   a quartic, and 8), in units of the cost's range over the line. The picture is
   ``benchmarks/results/fit_cost_line.png``.

Writes ``benchmarks/results/fit_convergence.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import machine

import satdrag_jax as sd
from satdrag_jax.estimation import cost as fit_costs

SHARED = Path(os.environ.get("SATDRAG_SHARED_DATA")
              or Path(__file__).resolve().parents[2] / "shared" / "data")
KOSMOS_TLE = SHARED / "kosmos482_6073.tle"
KEYS = ("vehicle.eps", "atmosphere.flux_exponent", "atmosphere.flux_curvature")
DOCUMENTED_START = {"vehicle.eps": 1.667e-6, "atmosphere.flux_exponent": 0.0,
                    "atmosphere.flux_curvature": 0.0}
RESULTS = Path(__file__).parent / "results"
PICTURE = Path(__file__).parent / "results" / "fit_cost_line.png"


def starts() -> list[tuple[str, dict]]:
    packaged = sd.load_scenario("kosmos482-msis")
    opt = {k: float(packaged[k]) for k in KEYS}
    out = [("documented start", dict(DOCUMENTED_START)), ("packaged values", dict(opt))]
    for fe, db, dg in itertools.product((0.8, 1.2), (-0.3, 0.3), (-0.3, 0.3)):
        out.append((f"eps x{fe}, beta {db:+.1f}, gamma {dg:+.1f}",
                    {KEYS[0]: opt[KEYS[0]] * fe, KEYS[1]: opt[KEYS[1]] + db,
                     KEYS[2]: opt[KEYS[2]] + dg}))
    return out


def run_fits(obs) -> list[dict]:
    rows = []
    for name, start in starts():
        t0 = time.perf_counter()
        res = sd.fit(obs, "kosmos482-msis", params=KEYS, start=start)
        rows.append({"start_name": name, "start": start, "wall_s": time.perf_counter() - t0,
                     "iterations": int(res.iterations), "stopped_by": res.stopped_by,
                     "converged": bool(res.converged), "exit_0": bool(res.reliable),
                     "params": dict(res.params), "stderr": dict(res.stderr),
                     "gradient_norm": float(res.gradient_norm),
                     "adaptive_check_in_sigma": (None if res.adaptive_check is None
                                                 else float(res.adaptive_check["in_sigma"])),
                     "reentry": res.predicted_reentry_utc})
        ref = rows[0]
        rows[-1]["off_in_stderr"] = max(abs(rows[-1]["params"][k] - ref["params"][k])
                                        / ref["stderr"][k] for k in KEYS)
        r = rows[-1]
        print(f"{name}: {r['iterations']} iterations, {r['wall_s']:.0f} s, {r['stopped_by']}, "
              f"exit 0 {r['exit_0']}, {r['off_in_stderr']:.3f} stderr from the first", flush=True)
    return rows


def line(obs, points: int) -> dict:
    packaged = sd.load_scenario("kosmos482-msis")
    res = sd.fit(obs, "kosmos482-msis", params=KEYS,
                 start={k: float(packaged[k]) for k in KEYS})
    s = np.linspace(-3.0, 3.0, points)
    out = {"s": s.tolist()}
    u = None
    for steps in (None, "adaptive"):
        fc = fit_costs.fit_cost(res, steps)
        if u is None:  # one direction for both: the grid cost's covariance
            u = np.linalg.cholesky(fc.covariance) @ (np.ones(3) / np.sqrt(3.0))
        c = np.asarray(fc.costs(s[:, None] * u[None, :]))
        dev = {}
        for degree in (4, 8):
            fitted = np.polyval(np.polyfit(s, c, degree), s)
            dev[degree] = float(np.max(np.abs(c - fitted)) / np.ptp(c))
        out["grid" if steps is None else "adaptive"] = {"cost": c.tolist(), "deviation": dev}
        print(f"{steps or 'grid'}: range {np.ptp(c):.4g}, deviation from a quartic "
              f"{dev[4]:.2g}, degree 8 {dev[8]:.2g} of the range", flush=True)
    return out


def picture(ln: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.asarray(ln["s"])
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, colour in (("adaptive", "tab:red"), ("grid", "tab:blue")):
        c = np.asarray(ln[name]["cost"])
        ax0.plot(s, c - c.min(), color=colour, lw=1.2,
                 label="adaptive steps" if name == "adaptive" else "fixed grid (the fit's)")
        resid = c - np.polyval(np.polyfit(s, c, 8), s)
        ax1.semilogy(s, np.abs(resid) / np.ptp(c) + 1e-16, color=colour, lw=1.0)
    ax0.set_xlabel("standard errors along L (1, 1, 1) / sqrt(3)")
    ax0.set_ylabel("cost - its minimum on the line")
    ax0.legend(frameon=False)
    ax1.set_xlabel("standard errors along the line")
    ax1.set_ylabel("|cost - degree-8 fit| / range")
    fig.suptitle("Kosmos 482, NRLMSIS fit (eps, beta, gamma): the cost through the optimum")
    fig.tight_layout()
    fig.savefig(PICTURE, dpi=110)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--no-fits", action="store_true", help="only the line and its picture")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    if (SHARED / "SW-All.csv").is_file():  # the standard space weather, whatever the user has
        sd.atmosphere.space_weather.use_space_weather(SHARED / "SW-All.csv")
    obs = sd.load_observations(KOSMOS_TLE)
    t0 = time.perf_counter()
    rows = [] if args.no_fits else run_fits(obs)
    ln = line(obs, args.points)
    picture(ln)
    wall = time.perf_counter() - t0
    lines = ["# The kosmos482-msis fit from ten starts; its cost along a line", "",
             f"Measured: {datetime.date.today().isoformat()}", "",
             (f"Machine: {machine()}; load average {load0:.2f} at the start, "
              f"{os.getloadavg()[0]:.2f} at the end; {wall:.0f} s in all."), ""]
    if rows:
        ref = rows[0]
        lines += [
            ("Each fit as `satdrag fit ../shared/data/kosmos482_6073.tle --scenario "
             "kosmos482-msis --params " + ",".join(KEYS) + "` runs it (the grid, the misfit "
             "scales estimated), in one process: the first fit's time includes compilation. "
             "Off: the largest distance of the answer from the documented start's, in its "
             "standard errors (eps " f"{ref['params'][KEYS[0]]:.5g} +- {ref['stderr'][KEYS[0]]:.2g}, "
             f"beta {ref['params'][KEYS[1]]:.4f} +- {ref['stderr'][KEYS[1]]:.2f}, gamma "
             f"{ref['params'][KEYS[2]]:.4f} +- {ref['stderr'][KEYS[2]]:.2f})."),
            "",
            "| start | iterations | wall s | stopped by | exit 0 | eps | beta | gamma | off (stderr) |",
            "|---|---:|---:|---|---|---:|---:|---:|---:|",
        ]
        for r in rows:
            p = r["params"]
            lines.append(f"| {r['start_name']} | {r['iterations']} | {r['wall_s']:.0f} | "
                         f"{r['stopped_by']} | {'yes' if r['exit_0'] else 'no'} | "
                         f"{p[KEYS[0]]:.5g} | {p[KEYS[1]]:.4f} | {p[KEYS[2]]:.4f} | "
                         f"{r['off_in_stderr']:.3f} |")
        worst = max(r["off_in_stderr"] for r in rows)
        lines += ["", (f"All exit 0: {'yes' if all(r['exit_0'] for r in rows) else 'no'}; "
                       f"the largest distance between answers: {worst:.3f} standard errors "
                       "(target: within 0.1)."), ""]
    g, a = ln["grid"]["deviation"], ln["adaptive"]["deviation"]
    lines += [
        (f"The cost along L (1, 1, 1) / sqrt(3) through the optimum, {args.points} points over "
         "+-3 standard errors: the largest deviation from a fitted polynomial, in units of the "
         "cost's range over the line ([picture](fit_cost_line.png))."),
        "",
        "| steps | quartic | degree 8 |",
        "|---|---:|---:|",
        f"| fixed grid (the fit's) | {g[4]:.2g} | {g[8]:.2g} |",
        f"| adaptive | {a[4]:.2g} | {a[8]:.2g} |",
        "",
        f"Command: `python benchmarks/fit_convergence.py --points {args.points}"
        + (" --no-fits" if args.no_fits else "") + "`",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fit_convergence.md").write_text(text)
    (RESULTS / "fit_convergence.json").write_text(json.dumps({"fits": rows, "line": ln}, indent=1))


if __name__ == "__main__":
    main()
