"""The exact model's adaptive solver in a batch whose members stop at different times.

    python benchmarks/adaptive_batch.py [--members 32] [--repeats 3] [--days 2]

paper-1 with ``solver.method = "adaptive"``, e0 = 0.02, the stop at e switched off and a time
stop of ``--days`` days; the initial perigee altitude runs from 130 to 330 km over the members,
so the low ones re-enter within hours and the high ones run to the time stop. Timed after compilation
(median of the repeats): the batch (``run_batch``, vmapped: every member waits for the last)
against the same members run one by one (``run``, one compiled function for all). With equal
work per member the batch would cost about the sum of the members; it costs far more when
finished members keep the batch's loops going (a re-entered state that is still integrated
drives the adaptive steps to the step limit on every pass). The table is printed and written
to ``benchmarks/results/adaptive_batch.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)  # compile times: no persistent cache

from _machine import machine  # benchmarks/ is on sys.path (the script's folder)

import satdrag_jax as sd


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--days", type=float, default=2.0)
    args = ap.parse_args(argv)

    sc = sd.load_scenario("paper-1", **{"solver.method": "adaptive", "orbit.e0": 0.02,
                                        "stop.e": 0.0, "stop.days": args.days})
    hp = np.linspace(130.0, 330.0, args.members)

    t0 = time.perf_counter()
    batch = sd.run_batch(sc, {"orbit.hp0_km": hp}, model="exact")
    batch_first = time.perf_counter() - t0
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        batch = sd.run_batch(sc, {"orbit.hp0_km": hp}, model="exact")
        runs.append(time.perf_counter() - t0)
    batch_s = statistics.median(runs)

    # One by one: run's compiled function (the first call compiles it), the members in turn.
    t0 = time.perf_counter()
    alone = [sd.run(sc.replace(**{"orbit.hp0_km": float(h)}), model="exact") for h in hp[:1]]
    alone_first = time.perf_counter() - t0
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        alone = [sd.run(sc.replace(**{"orbit.hp0_km": float(h)}), model="exact") for h in hp]
        runs.append(time.perf_counter() - t0)
    alone_s = statistics.median(runs)

    status = [sd.STATUS_NAMES[int(s)] for s in np.asarray(batch.status)]
    t_batch = np.asarray(batch.t_hours)
    t_alone = np.array([r.t_hours for r in alone])
    agree = float(np.max(np.abs(t_batch - t_alone) / t_alone))
    counts = {s: status.count(s) for s in sorted(set(status))}

    lines = [
        "# Exact model, adaptive solver: a batch whose members stop at different times",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        (f"Machine: {machine()}; load average {os.getloadavg()[0]:.2f} at the end (a shared "
         f"machine: expect +-30 %). jax {jax.__version__}."),
        "",
        (f"Command: `python benchmarks/adaptive_batch.py --members {args.members} --repeats "
         f"{args.repeats} --days {args.days:g}`"),
        "",
        f"paper-1, solver.method = adaptive, e0 = 0.02, stop.e = 0, stop.days = {args.days:g}; "
        f"orbit.hp0_km from 130 to 330 km over {args.members} members: "
        + ", ".join(f"{n} {s}" for s, n in counts.items())
        + f"; durations {t_batch.min():.2f} to {t_batch.max():.2f} h, revolutions "
        f"{np.asarray(batch.revolutions).min():.1f} to {np.asarray(batch.revolutions).max():.1f}.",
        "",
        "| case | first call (s, with compilation) | run (s, median) |",
        "|---|---:|---:|",
        f"| batch of {args.members} (`run_batch`) | {batch_first:.2f} | {batch_s:.3f} |",
        f"| the same members one by one (`run`) | {alone_first:.2f} | {alone_s:.3f} |",
        "",
        f"batch / one by one: {batch_s / alone_s:.2f}; durations agree to {agree:.1e} relative.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(__file__).parent / "results" / "adaptive_batch.md"
    out.write_text(text)
    print(f"written to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
