"""`satdrag reentry` timed as a user meets it: a fresh process, cold then warm caches.

    python benchmarks/reentry_speed.py [--n 1000] [--repeats 1]

Each case is one `satdrag reentry OBS --as-of DATE --n N --json` process with
``SATDRAG_CACHE_DIR`` set to a folder made empty for the case: "cold" is the first process (it
compiles the fit's and the ensemble's programs and builds the NRLMSIS tables with pymsis),
"warm" a second process on the same folder (the compiled programs and tables read back, as
every later prediction finds them). The wall time is the whole process, from Python start-up to
the JSON line. The table is printed and written to ``benchmarks/results/reentry_speed.md``.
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
CASES = (  # (label, file, as-of): a near-circular and an eccentric decay
    ("DELFI-PQ, 10 days out", SHARED / "reentry" / "51074_delfi_pq.tle", "2023-12-27T12:00:00Z"),
    ("Kosmos 482, from its last set", SHARED / "kosmos482_6073.tle", "2025-01-02T12:00:00Z"),
)


def run_case(path: Path, as_of: str, n: int, cache: str) -> dict:
    env = dict(os.environ, SATDRAG_CACHE_DIR=cache, SATDRAG_SPACE_WEATHER=str(SHARED / "SW-All.csv"))
    cmd = [sys.executable, "-m", "satdrag_jax.cli", "reentry", str(path), "--as-of", as_of,
           "--n", str(n), "--json"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"satdrag reentry failed:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_s"] = wall
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    rows = []
    for label, path, as_of in CASES:
        for _ in range(args.repeats):
            cache = tempfile.mkdtemp(prefix="satdrag-bench-cache-")
            for state in ("cold", "warm"):
                r = run_case(path, as_of, args.n, cache)
                rows.append((label, state, r))
                print(f"{label} ({state}): {r['process_s']:.1f} s, {r['status']}, "
                      f"median {r['reentry_utc']['p50']}", flush=True)
    lines = [
        f"# `satdrag reentry` with {args.n} members: fresh process, cold and warm caches", "",
        f"Measured: {datetime.date.today().isoformat()}", "",
        (f"Machine: {machine()}; load average {load0:.2f} at the start, "
         f"{os.getloadavg()[0]:.2f} at the end."), "",
        "| case | caches | process wall s | in predict_reentry s | status | median re-entry |",
        "|---|---|---:|---:|---|---|",
    ]
    for label, state, r in rows:
        lines.append(f"| {label} | {state} | {r['process_s']:.1f} | {r['wall_s']:.1f} | "
                     f"{r['status']} | {r['reentry_utc']['p50']} |")
    lines += ["", f"Command: `python benchmarks/reentry_speed.py --n {args.n} --repeats {args.repeats}`", ""]
    text = "\n".join(lines)
    print(text)
    (Path(__file__).parent / "results" / "reentry_speed.md").write_text(text)


if __name__ == "__main__":
    main()
