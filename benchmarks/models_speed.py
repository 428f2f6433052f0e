"""Every model on the same batch of paper-1 variants: speed side by side, after compilation.

    python benchmarks/models_speed.py [--batch 1024] [--repeats 3]

A batch of ``--batch`` paper-1 variants (H from 18 to 22 km) runs through each model in the
same process: compile time (ahead-of-time lowering and compilation) and the median run time
over the repeats (``block_until_ready`` before the clock stops), in ms per trajectory, with the
speed-up against the exact model and each model's largest duration difference from exact over
the batch. The table is printed and written to ``benchmarks/results/models_speed.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import satdrag_jax as sd
from satdrag_jax import runner
from satdrag_jax.params import split


def _time(fn, *args, repeats):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    runs, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, statistics.median(runs), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    sc = sd.load_scenario("paper-1")
    config, values = split(sc)
    H = np.linspace(18.0, 22.0, args.batch)
    fixed = {k: v for k, v in values.items() if k != "atmosphere.H_km"}
    rows, ref = [], None
    for model in sd.MODELS:
        fn = runner.batch_function(config, model, ("atmosphere.H_km",))
        c, r, out = _time(fn, fixed, {"atmosphere.H_km": H}, repeats=args.repeats)
        t = np.asarray(out.t_hours)
        if ref is None:
            ref = (r, t)
        rows.append((model, c, r / args.batch * 1e3, ref[0] / r, np.max(np.abs(t / ref[1] - 1.0))))
        print(f"{model}: compile {c:.2f} s, {r / args.batch * 1e3:.4f} ms/trajectory", flush=True)
    lines = [
        f"# All models on a batch of {args.batch} paper-1 variants (H from 18 to 22 km)",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        (f"Machine: {platform.machine()}, {os.cpu_count()} cores, "
         f"{platform.processor() or platform.platform()}; jax {jax.__version__}. "
         f"Command: `python benchmarks/models_speed.py --batch {args.batch}`"),
        "",
        "| model | compile (s) | run (ms per trajectory) | speed-up vs exact | max duration diff vs exact |",
        "|---|---:|---:|---:|---:|",
    ]
    for model, c, ms, speed, diff in rows:
        lines.append(f"| {model} | {c:.2f} | {ms:.4f} | {speed:.0f}x | {diff:.2e} |")
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).parent / "results" / "models_speed.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
