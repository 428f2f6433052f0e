"""The Kosmos 482 fits timed as a user meets them: a fresh process, a cold compilation cache.

    python benchmarks/fit_speed.py [--cases exp-grid,exp-adaptive,exp-laplace,msis-grid,msis-adaptive]

Each case starts one ``python -c`` process that loads ``../shared/data/kosmos482_6073.tle``
(the third-party data beside the repository; ``$SATDRAG_SHARED_DATA`` names another folder)
and calls ``satdrag_jax.fit`` with ``SATDRAG_CACHE_DIR`` set to an empty folder, so the wall
time includes Python start-up, JAX compilation of the model's Jacobian and every
Levenberg-Marquardt iteration. Each case runs twice on one cache folder: cold (empty), then
warm (the compiled programs the first process stored, as every later fit finds them). The
cases:

- ``exp-*``: the exponential atmosphere (the default scenario, H and eps) from a start 50 %
  away (H x 1.5, eps x 0.5; the target: under 30 s), with the averaged model on its fixed
  step grid (``steps="grid"``, the default), on the adaptive solver's own steps, and laplace;
- ``msis-*``: NRLMSIS (``kosmos482-msis``, eps, beta and gamma) from the documented start
  (eps = 1.667e-6, beta = gamma = 0), on the grid and on adaptive steps.

Per iteration is the warm fit's time over its iterations (the fit's other work, the
covariance, the adaptive check and the re-entry run, shared out over them). The table is
printed and written to ``benchmarks/results/fit_speed.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import machine

SHARED = Path(os.environ.get("SATDRAG_SHARED_DATA")
              or Path(__file__).resolve().parents[2] / "shared" / "data")
KOSMOS_TLE = SHARED / "kosmos482_6073.tle"

EXP = {"scenario": None, "params": ["atmosphere.H_km", "vehicle.eps"],
       "start": {"atmosphere.H_km": 45.0, "vehicle.eps": 0.8e-6}}  # fitted: 29.9 km, 1.667e-6
MSIS = {"scenario": "kosmos482-msis",
        "params": ["vehicle.eps", "atmosphere.flux_exponent", "atmosphere.flux_curvature"],
        "start": {"vehicle.eps": 1.667e-6, "atmosphere.flux_exponent": 0.0,
                  "atmosphere.flux_curvature": 0.0}}  # docs/fitting.md's documented start
CASES = {
    "exp-grid": {**EXP, "model": "averaged", "steps": "grid"},
    "exp-adaptive": {**EXP, "model": "averaged", "steps": "adaptive"},
    "exp-laplace": {**EXP, "model": "laplace", "steps": "grid"},
    "msis-grid": {**MSIS, "model": "averaged", "steps": "grid"},
    "msis-adaptive": {**MSIS, "model": "averaged", "steps": "adaptive"},
}

CHILD = """
import json, time
import jax
jax.config.update("jax_enable_x64", True)
import satdrag_jax as sd
obs = sd.load_observations({tle!r})
t0 = time.perf_counter()
res = sd.fit(obs, {scenario!r}, params={params!r}, model={model!r}, start={start!r},
             steps={steps!r})
print(json.dumps({{"fit_s": time.perf_counter() - t0, "converged": bool(res.converged),
                  "iterations": int(res.iterations), "stopped_by": res.stopped_by,
                  "params": res.params, "stderr": res.stderr,
                  "reentry": str(res.predicted_reentry_utc)}}))
"""


def run_case(name: str, cache_dir: str) -> dict:
    env = dict(os.environ)
    env["SATDRAG_CACHE_DIR"] = cache_dir
    if (SHARED / "SW-All.csv").is_file():  # the standard space weather, whatever the user has
        env["SATDRAG_SPACE_WEATHER"] = str(SHARED / "SW-All.csv")
    code = CHILD.format(tle=str(KOSMOS_TLE), **CASES[name])
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"the {name} fit failed:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall_s"] = wall
    return out


def _params(name: str, r: dict) -> str:
    p, s = r["params"], r["stderr"]
    return ", ".join(f"{k.split('.')[-1]} {p[k]:.4g} +- {s[k]:.2g}" for k in CASES[name]["params"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args(argv)
    names = args.cases.split(",")
    for name in names:
        if name not in CASES:
            raise SystemExit(f"--cases: {name!r} is not one of {', '.join(CASES)}")
    load0 = os.getloadavg()[0]
    rows = []
    for name in names:
        cache = tempfile.mkdtemp(prefix="satdrag-bench-cache-")
        # Cold: an empty compilation cache (a user's first fit); warm: a second process on
        # the cache the first one filled (every later fit of that model).
        for cache_state in ("cold", "warm"):
            r = run_case(name, cache)
            rows.append((name, cache_state, r))
            print(f"{name} ({cache_state} cache): {r['wall_s']:.1f} s wall "
                  f"({r['fit_s']:.1f} s in fit), {r['iterations']} iterations, "
                  f"converged {r['converged']} ({r['stopped_by']})", flush=True)
    lines = [
        "# Kosmos 482 fits, fresh process, cold and warm compilation cache",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        (f"Machine: {machine()}; load average {load0:.2f} at the start, "
         f"{os.getloadavg()[0]:.2f} at the end."),
        "",
        (f"exp: the default exponential scenario, start {EXP['start']} (the fit: H ~ 29.9 km, eps ~ "
         f"1.667e-6). msis: scenario kosmos482-msis, start {MSIS['start']}. Wall time of the "
         "whole process: start-up, compilation, every iteration, the re-entry propagation; "
         "per iteration: the warm fit's time over its iterations."),
        "",
        ("| case | model | steps | cache | wall s | in fit() s | iterations | s / iteration "
         "| converged (stopped by) | parameters | re-entry |"),
        "|---|---|---|---|---:|---:|---:|---:|---|---|---|",
    ]
    for name, cache_state, r in rows:
        c = CASES[name]
        steps = c["steps"] if c["model"] == "averaged" else "-"
        lines.append(
            f"| {name} | {c['model']} | {steps} | {cache_state} | {r['wall_s']:.1f} | "
            f"{r['fit_s']:.1f} | {r['iterations']} | {r['fit_s'] / max(r['iterations'], 1):.2f} | "
            f"{'yes' if r['converged'] else 'no'} ({r['stopped_by']}) | {_params(name, r)} | "
            f"{r['reentry'][:10]} |")
    warm = {name: r for name, cache_state, r in rows if cache_state == "warm"}
    for kind in ("exp", "msis"):
        g, a = warm.get(f"{kind}-grid"), warm.get(f"{kind}-adaptive")
        if g and a:
            lines += ["", (f"{kind}, warm: the grid costs "
                           f"{(g['fit_s'] / g['iterations']) / (a['fit_s'] / a['iterations']):.2f}x "
                           f"the adaptive steps per iteration and {g['fit_s'] / a['fit_s']:.2f}x "
                           f"per fit ({g['iterations']} against {a['iterations']} iterations; "
                           f"adaptive {'converged' if a['converged'] else 'not converged'}).")]
    lines += ["", f"Command: `python benchmarks/fit_speed.py --cases {','.join(names)}`", ""]
    text = "\n".join(lines)
    print(text)
    (Path(__file__).parent / "results" / "fit_speed.md").write_text(text)


if __name__ == "__main__":
    main()
