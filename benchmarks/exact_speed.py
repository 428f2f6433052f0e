"""Speed of the exact model on paper-1: compile time, ms per trajectory alone and in a batch.

    python benchmarks/exact_speed.py [--batch 1024] [--repeats 3] [--steps 64]

Compile and run are timed separately (``block_until_ready`` before the clock stops); the run
time is the median of the repeats. The table is printed and written to
``benchmarks/results/exact_speed.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import satdrag_jax as sd  # noqa: E402
from satdrag_jax import models  # noqa: E402


def _time(fn, *args, repeats):
    """Compile time (ahead-of-time lowering and compilation) and median run time, seconds."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, statistics.median(runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=None, help="RK4 steps per revolution")
    args = ap.parse_args()

    over = {} if args.steps is None else {"solver.steps_per_rev": args.steps}
    sc = sd.load_scenario("paper-1", **over)
    config, values = models.split(sc)
    single = models._jitted(config, "exact", 0)
    c1, r1 = _time(single, values, repeats=args.repeats)
    result = sd.run(sc)

    H = np.linspace(18.0, 22.0, args.batch)
    fixed = {k: v for k, v in values.items() if k != "atmosphere.H_km"}
    batch = models._jitted_batch(config, "exact", ("atmosphere.H_km",))
    cb, rb = _time(batch, fixed, {"atmosphere.H_km": H}, repeats=args.repeats)

    lines = [
        f"# Exact model speed, paper-1 (RK4, {config.steps_per_rev} steps/rev)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.platform()};"
        f" jax {jax.__version__}. Command: `python benchmarks/exact_speed.py --batch {args.batch}`",
        "",
        f"paper-1 result: {result.revolutions:.2f} revolutions, {result.t_hours:.4f} h, "
        f"drp {result.drp_km:.4f} km",
        "",
        "| case | compile (s) | run (ms per trajectory) |",
        "|---|---:|---:|",
        f"| alone | {c1:.2f} | {r1 * 1e3:.2f} |",
        f"| batch of {args.batch} (H from 18 to 22 km) | {cb:.2f} | {rb / args.batch * 1e3:.3f} |",
    ]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).parent / "results" / "exact_speed.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
