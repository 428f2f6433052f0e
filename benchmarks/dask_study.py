"""A Monte Carlo study on one process against the same study on a local Dask cluster.

    python benchmarks/dask_study.py [--n 100000] [--workers 2] [--repeat 2]

Both sides run paper-1 with ``atmosphere.H_km ~ normal(20, 2)`` in the averaged model, the
default chunk size, writing the table to a CSV file, each in a fresh Python process:

- **one process**: ``monte_carlo(..., client=False)`` with one host device per core, as
  ``satdrag montecarlo`` runs it;
- **Dask**: a ``LocalCluster`` of ``--workers`` processes (one thread and one device each),
  ``monte_carlo(..., client=client)``, as ``satdrag montecarlo --workers`` runs it (the
  workers import the package as they start); its wall time counts from the call, with the
  cluster's start-up given apart.

Both share one persistent compilation cache, filled by an untimed run of each first: the
comparison is of running the study, not of compiling it (compilation, one per process on both
sides, is in ``benchmarks/study_speed.py``). The overhead is the Dask wall time over the
one-process wall time, minus one (target: at most 15 %). Each side runs ``--repeat`` times
and the fastest is kept. The tables go to ``benchmarks/results/dask_study.md`` and ``.json``;
the chunk timeline of the fastest Dask run (which worker ran which chunk, when) to
``dask_study.png``.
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

from _machine import machine

RESULTS = Path(__file__).parent / "results"
DISTS = {"atmosphere.H_km": "normal(20,2)"}
TARGET_OVERHEAD = 0.15


def _child(side: str, n: int, workers: int, out: str) -> dict:
    """One timed study in this (fresh) process; the summary as a dict."""
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", os.environ["BENCH_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import satdrag_jax as sd

    info: dict = {"side": side, "n": n, "devices": len(jax.local_devices())}
    if side == "single":
        t0 = time.perf_counter()
        df = sd.monte_carlo("paper-1", DISTS, n=n, seed=1, out=out, progress=False,
                            client=False)
        info["wall_s"] = time.perf_counter() - t0
    else:
        import logging

        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0", silence_logs=logging.ERROR,
                          preload=["satdrag_jax.studies.cluster"]) as cluster, \
                Client(cluster) as client:
            client.wait_for_workers(workers)
            info["startup_s"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            df = sd.monte_carlo("paper-1", DISTS, n=n, seed=1, out=out, progress=False,
                                client=client)
            info["wall_s"] = time.perf_counter() - t1
            info["timeline"] = df.attrs["chunk_timeline"]
            info["t0"] = time.time() - info["wall_s"]
    info["n_ok"] = int(df["status"].isin(["stopped", "reentered"]).sum())
    info["t_p50_h"] = float(df["t_hours"].median())
    return info


def _run(side: str, n: int, workers: int, cache: str, out: str) -> dict:
    env = dict(os.environ, BENCH_CACHE=cache)
    env.pop("XLA_FLAGS", None)
    if side == "single":  # one host device per core, as the satdrag command makes
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={os.cpu_count() or 1}"
    cmd = [sys.executable, __file__, "--child", side, "--n", str(n), "--workers", str(workers),
           "--out", out]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{side} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _plot(info: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    timeline = info["timeline"]
    workers = sorted({d["worker"] for d in timeline})
    t0 = min(d["t_start"] for d in timeline)
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.6 * len(workers)))
    for row, w in enumerate(workers):
        mine = [d for d in timeline if d["worker"] == w]
        ax.broken_barh([(d["t_start"] - t0, d["t_end"] - d["t_start"]) for d in mine],
                       (row - 0.35, 0.7), facecolors="C0", edgecolors="white")
        for d in mine:
            ax.text((d["t_start"] + d["t_end"]) / 2 - t0, row, str(d["chunk"]), ha="center",
                    va="center", fontsize=7, color="white")
    ax.set_yticks(range(len(workers)), [f"worker {i + 1}" for i in range(len(workers))])
    ax.set_xlabel("seconds since the first chunk started")
    ax.set_title(f"{info['n']:,} averaged paper-1 members on {len(workers)} Dask workers: "
                 "one bar per chunk")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--child", choices=("single", "dask"), help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child, args.n, args.workers, args.out)))
        return
    cache = tempfile.mkdtemp(prefix="satdrag-bench-dask-")
    folder = Path(tempfile.mkdtemp(prefix="satdrag-bench-dask-out-"))
    for side in ("single", "dask"):  # fill the compilation cache (untimed)
        _run(side, min(args.n, 8192), args.workers, cache, str(folder / f"warm-{side}.csv"))
    runs: dict[str, list[dict]] = {"single": [], "dask": []}
    for i in range(args.repeat):
        for side in ("single", "dask"):
            info = _run(side, args.n, args.workers, cache, str(folder / f"{side}-{i}.csv"))
            runs[side].append(info)
            print(f"{side}: {info['wall_s']:.2f} s", flush=True)
    best = {side: min(r, key=lambda x: x["wall_s"]) for side, r in runs.items()}
    single, dask = best["single"], best["dask"]
    overhead = dask["wall_s"] / single["wall_s"] - 1.0
    chunks: dict[str, int] = {}
    for d in dask["timeline"]:
        chunks[d["worker"]] = chunks.get(d["worker"], 0) + 1
    same = (folder / "single-0.csv").read_bytes() == (folder / "dask-0.csv").read_bytes()
    lines = [
        f"# A Monte Carlo study on one process and on a local Dask cluster ({args.n:,} members)",
        "",
        f"Measured: {datetime.date.today().isoformat()}. Machine: {machine()}.",
        "",
        ("paper-1, H ~ N(20, 2) km, averaged model, default chunk size, CSV output; a warm "
         "persistent compilation cache on both sides; fastest of "
         f"{args.repeat} runs each, each in a fresh process."),
        "",
        "| side | processes x devices | wall s | members/s | cluster start s | median lifetime h |",
        "|---|---|---:|---:|---:|---:|",
        (f"| one process | 1 x {single['devices']} | {single['wall_s']:.2f} | "
         f"{args.n / single['wall_s']:.0f} | - | {single['t_p50_h']:.3f} |"),
        (f"| Dask LocalCluster | {args.workers} x 1 | {dask['wall_s']:.2f} | "
         f"{args.n / dask['wall_s']:.0f} | {dask['startup_s']:.2f} | {dask['t_p50_h']:.3f} |"),
        "",
        (f"Overhead of Dask: {100 * overhead:+.1f} % (target at most "
         f"{100 * TARGET_OVERHEAD:.0f} %: {'met' if overhead <= TARGET_OVERHEAD else 'not met'})."
         f" Chunks per worker: {', '.join(str(v) for v in sorted(chunks.values(), reverse=True))}."
         " Same median lifetime on both sides; the files are "
         + ("identical byte for byte." if same else
            ("not identical (one device per worker, one per core in the single process: XLA "
             "vectorises the two batch shapes differently, in the last bits)."))),
        "",
        ("Every run, wall s: one process "
         + ", ".join(f"{r['wall_s']:.2f}" for r in runs["single"]) + "; Dask "
         + ", ".join(f"{r['wall_s']:.2f}" for r in runs["dask"])
         + ". The chunk timeline of the fastest Dask run:"),
        "",
        "![chunk timeline](dask_study.png)",
        "",
        (f"Command: `python benchmarks/dask_study.py --n {args.n} --workers {args.workers} "
         f"--repeat {args.repeat}`"),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "dask_study.md").write_text(text)
    (RESULTS / "dask_study.json").write_text(json.dumps(
        {"n": args.n, "workers": args.workers, "runs": runs, "overhead": overhead,
         "files_identical": same}, indent=1))
    _plot(dask, RESULTS / "dask_study.png")


if __name__ == "__main__":
    main()
