"""Monte Carlo studies from the command line, timed as a user meets them, against wall targets.

    python benchmarks/study_speed.py [--cases avg-100k,avg-1m,exact-10k] [--devices 0]

Each case is one fresh ``satdrag montecarlo paper-1 --dist "atmosphere.H_km=normal(20,2)"``
process with an empty compilation cache, timed from the process start to its exit, so the
wall time includes Python start-up, JAX compilation and writing nothing but the JSON summary.
``--devices N`` sets the host device count (0: the command's default, one per core). The
targets: 60 s for 100,000 averaged members and for 10,000 exact ones, 300 s for 1,000,000
averaged ones. The table is printed and written to ``benchmarks/results/study_speed.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {  # name: (model, members, target wall s)
    "avg-100k": ("averaged", 100_000, 60.0),
    "avg-1m": ("averaged", 1_000_000, 300.0),
    "exact-10k": ("exact", 10_000, 60.0),
}


def run_case(model: str, n: int, devices: int) -> dict:
    env = dict(os.environ)
    env["SATDRAG_CACHE_DIR"] = tempfile.mkdtemp(prefix="satdrag-bench-cache-")  # cold
    env.pop("XLA_FLAGS", None)
    if devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    cmd = [sys.executable, "-m", "satdrag_jax.cli", "montecarlo", "paper-1", "--dist",
           "atmosphere.H_km=normal(20,2)", "--n", str(n), "--seed", "1", "--model", model,
           "--json"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"wall_s": wall, "study_s": out["wall_s"], "n_ok": out["n_ok"],
            "t_p50": out["t_hours"]["p50"], "cmd": " ".join(cmd[3:])}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--devices", type=int, default=0)
    args = ap.parse_args(argv)
    rows = []
    for name in args.cases.split(","):
        model, n, target = CASES[name]
        r = run_case(model, n, args.devices)
        rows.append((name, model, n, r, target))
        print(f"{name}: {r['wall_s']:.1f} s wall ({r['study_s']:.1f} s in the study), "
              f"{n / r['wall_s']:.0f} members/s, target {target:.0f} s", flush=True)
    lines = [
        "# Monte Carlo from the command line (paper-1, H ~ N(20, 2) km)",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        (f"Machine: {platform.machine()}, {os.cpu_count()} cores; host devices: "
         f"{args.devices or 'one per core (default)'}; cold compilation cache; wall time of the "
         "whole `satdrag montecarlo` process."),
        "",
        "| case | model | members | wall s | members/s | target s | met | median lifetime h |",
        "|---|---|---:|---:|---:|---:|---|---:|",
    ]
    for name, model, n, r, target in rows:
        lines.append(f"| {name} | {model} | {n} | {r['wall_s']:.1f} | {n / r['wall_s']:.0f} | "
                     f"{target:.0f} | {'yes' if r['wall_s'] <= target else 'no'} | "
                     f"{r['t_p50']:.3f} |")
    lines += ["", ("Command: `python benchmarks/study_speed.py "
                   f"--cases {args.cases} --devices {args.devices}`"), ""]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).parent / "results" / "study_speed.md"
    out.write_text(text)


if __name__ == "__main__":
    main()
