"""The Kosmos 482 fit timed as a user meets it: a fresh process, a cold compilation cache.

    python benchmarks/fit_speed.py [--models averaged,laplace] [--repeats 1]

Each case starts one ``python -c`` process that loads ``../shared/data/kosmos482_6073.tle``
(the third-party data beside the repository; ``$SATDRAG_SHARED_DATA`` names another folder)
and calls ``satdrag_jax.fit(obs, model=M, start=...)`` from a start 50 % away from the
fitted values (H x 1.5, eps x 0.5), with ``SATDRAG_CACHE_DIR`` set to an empty folder, so the
wall time includes Python start-up, JAX compilation of the model's Jacobian and every
Levenberg-Marquardt iteration (the target: under 30 s). The table is printed and written to
``benchmarks/results/fit_speed.md``. Each case runs twice on one cache folder: cold (empty),
then warm (the compiled programs the first process stored, as every later fit finds them).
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

START = {"atmosphere.H_km": 45.0, "vehicle.eps": 0.8e-6}  # fitted: 29.9 km, 1.667e-6
SHARED = Path(os.environ.get("SATDRAG_SHARED_DATA")
              or Path(__file__).resolve().parents[2] / "shared" / "data")
KOSMOS_TLE = SHARED / "kosmos482_6073.tle"

CHILD = """
import json, time
import jax
jax.config.update("jax_enable_x64", True)
import satdrag_jax as sd
obs = sd.load_observations({tle!r})
t0 = time.perf_counter()
res = sd.fit(obs, model={model!r}, start={start!r})
print(json.dumps({{"fit_s": time.perf_counter() - t0, "converged": bool(res.converged),
                  "iterations": int(res.iterations), "params": res.params,
                  "stderr": res.stderr, "reentry": str(res.predicted_reentry_utc)}}))
"""


def run_case(model: str, cache_dir: str) -> dict:
    env = dict(os.environ)
    env["SATDRAG_CACHE_DIR"] = cache_dir
    if (SHARED / "SW-All.csv").is_file():  # the standard space weather, whatever the user has
        env["SATDRAG_SPACE_WEATHER"] = str(SHARED / "SW-All.csv")
    code = CHILD.format(model=model, start=START, tle=str(KOSMOS_TLE))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"the {model} fit failed:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall_s"] = wall
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="averaged,laplace")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    rows = []
    for model in args.models.split(","):
        for _ in range(args.repeats):
            cache = tempfile.mkdtemp(prefix="satdrag-bench-cache-")
            # Cold: an empty compilation cache (a user's first fit); warm: a second process
            # on the cache the first one filled (every later fit of that model).
            for cache_state in ("cold", "warm"):
                r = run_case(model, cache)
                rows.append((model, cache_state, r))
                print(f"{model} ({cache_state} cache): {r['wall_s']:.1f} s wall "
                      f"({r['fit_s']:.1f} s in fit), {r['iterations']} iterations, "
                      f"converged {r['converged']}", flush=True)
    lines = [
        "# Kosmos 482 fit from a start 50 % away, fresh process, cold and warm compilation cache",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        (f"Machine: {machine()}; load average {load0:.2f} at the start, "
         f"{os.getloadavg()[0]:.2f} at the end."),
        "",
        (f"Start: {START} (the fit: H ~ 29.9 km, eps ~ 1.667e-6). Wall time of the whole "
         "process: start-up, compilation, every iteration, the re-entry propagation."),
        "",
        ("| model | compilation cache | wall s | in fit() s | iterations | converged | H km | eps "
         "| re-entry |"),
        "|---|---|---:|---:|---:|---|---:|---:|---|",
    ]
    for model, cache_state, r in rows:
        p, s = r["params"], r["stderr"]
        lines.append(
            f"| {model} | {cache_state} | {r['wall_s']:.1f} | {r['fit_s']:.1f} | {r['iterations']} | "
            f"{'yes' if r['converged'] else 'no'} | {p['atmosphere.H_km']:.2f} +- "
            f"{s['atmosphere.H_km']:.2f} | {p['vehicle.eps']:.4g} +- {s['vehicle.eps']:.2g} | "
            f"{r['reentry'][:10]} |")
    lines += ["", (f"Command: `python benchmarks/fit_speed.py --models {args.models} "
                   f"--repeats {args.repeats}`"), ""]
    text = "\n".join(lines)
    print(text)
    (Path(__file__).parent / "results" / "fit_speed.md").write_text(text)


if __name__ == "__main__":
    main()
