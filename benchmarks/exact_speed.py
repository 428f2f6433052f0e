"""Speed of the exact model on paper-1: compile time, ms per trajectory alone and in a batch.

    python benchmarks/exact_speed.py [--batch 1024] [--repeats 3] [--set KEY=VALUE] [--devices N]

Compile and run are timed separately (``block_until_ready`` before the clock stops); the run
time is the median of the repeats. The table is printed and written to
``benchmarks/results/exact_speed.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time
from pathlib import Path

# One XLA host device per core (set before JAX starts), so that the batch can be split over
# the cores as `satdrag sweep` splits it; --devices 1 measures one device.
_CORES = os.cpu_count() or 1
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={_CORES}").strip()

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import satdrag_jax as sd
from satdrag_jax import runner
from satdrag_jax.params import split
from satdrag_jax.studies.devices import sharded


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


def _describe(config):
    if config.method == "rk4":
        return f"RK4, {config.steps_per_rev} steps per drag arc"
    if config.method == "collocation":
        return (f"Gauss collocation, {config.collocation_nodes} nodes x "
                f"{config.collocation_iterations} sweeps per half arc")
    return f"adaptive, rtol {config.rtol:g}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override, e.g. solver.method=rk4 (repeatable)")
    ap.add_argument("--devices", type=int, default=len(jax.devices()),
                    help="host devices to split the batch over (default: one per core)")
    args = ap.parse_args()

    over = dict(kv.split("=", 1) for kv in args.set)
    sc = sd.load_scenario("paper-1", **over)
    config, values = split(sc)
    single = runner._jitted(config, "exact", 0)
    c1, r1 = _time(single, values, repeats=args.repeats)
    result = sd.run(sc)

    H = np.linspace(18.0, 22.0, args.batch)
    fixed = {k: v for k, v in values.items() if k != "atmosphere.H_km"}
    batch = runner.batch_function(config, "exact", ("atmosphere.H_km",))
    cb, rb = _time(batch, fixed, {"atmosphere.H_km": H}, repeats=args.repeats)
    rows_dev = []
    if args.devices > 1:
        from jax.sharding import NamedSharding
        from jax.sharding import PartitionSpec as P

        devices = tuple(jax.devices()[: args.devices])
        mesh, fn = sharded(config, "exact", ("atmosphere.H_km",), devices)
        member = NamedSharding(mesh, P("member"))
        varying = {"atmosphere.H_km": jax.device_put(H, member)}
        cd, rd = _time(fn, jax.device_put(fixed, NamedSharding(mesh, P())), varying,
                       repeats=args.repeats)
        rows_dev.append(f"| batch of {args.batch}, split over {args.devices} host devices "
                        f"(one per core) | {cd:.2f} | {rd / args.batch * 1e3:.3f} |")

    lines = [
        f"# Exact model speed, paper-1 ({_describe(config)})",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.platform()};"
        f" jax {jax.__version__}. Command: `python benchmarks/exact_speed.py --batch {args.batch}"
        + "".join(f" --set {kv}" for kv in args.set) + "`",
        "",
        (f"paper-1 result: {result.revolutions:.2f} revolutions, {result.t_hours:.4f} h, "
         f"drp {result.drp_km:.4f} km"),
        "",
        "| case | compile (s) | run (ms per trajectory) |",
        "|---|---:|---:|",
        f"| alone | {c1:.2f} | {r1 * 1e3:.2f} |",
        f"| batch of {args.batch} (H from 18 to 22 km), one device | {cb:.2f} | {rb / args.batch * 1e3:.3f} |",
        *rows_dev,
    ]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).parent / "results" / "exact_speed.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
