"""Cost of the lifetime gradient relative to the forward solve, per model, on paper-1.

    python benchmarks/gradient_cost.py [--models exact,averaged,laplace] [--repeats 5]
        [--params atmosphere.H_km,vehicle.eps] [--scenario paper-1]

For each model: ``f = satdrag_jax.as_function(scenario, params, model=...)`` and the lifetime
``t_hours`` (the stop at e = 0.084685) as a function of ``x = (H_km, eps)``; timed are the
forward value ``f(x).t_hours``, its forward-mode Jacobian ``jax.jacfwd`` and its reverse-mode
gradient ``jax.grad``, each jitted, compiled ahead of time (``lower().compile()``, compile time
reported separately) and run ``--repeats`` times in turn (median). Ratio = the median over the
rounds of gradient run time / forward run time (the target: at most 3). A mode that fails is
reported as 'not supported' with the first line of its error. The table is printed and written to
``benchmarks/results/gradient_cost.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)  # compile times: no persistent cache

from _machine import machine  # benchmarks/ is on sys.path (the script's folder)

import satdrag_jax as sd
from satdrag_jax.params import split


def compile_fn(fn, x):
    """(compile s, compiled function, value) of ``jax.jit(fn)`` at ``x``, or the error's first
    line in place of the function."""
    try:
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(x).compile()
        compile_s = time.perf_counter() - t0
        return compile_s, compiled, np.asarray(jax.block_until_ready(compiled(x)))
    except Exception as exc:  # noqa: BLE001 (a failing mode is reported, not raised)
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        return None, None, f"{type(exc).__name__}: {first[:160]}"


def measure(compiled, x, repeats):
    """Run times (s) of the compiled functions, interleaved: round r runs each once, so that
    a ratio compares runs made under the same load (this machine is shared: its speed drifts
    by tens of per cent over seconds). Returns the list of runs per function (None: failed)."""
    runs = [[] if c is not None else None for c in compiled]
    for _ in range(repeats):
        for c, r in zip(compiled, runs):
            if c is None:
                continue
            t0 = time.perf_counter()
            jax.block_until_ready(c(x))
            r.append(time.perf_counter() - t0)
    return runs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="exact,averaged,laplace")
    ap.add_argument("--params", default="atmosphere.H_km,vehicle.eps")
    ap.add_argument("--scenario", default="paper-1")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "gradient_cost.md"))
    args = ap.parse_args()
    keys = tuple(k.strip() for k in args.params.split(",") if k.strip())
    sc = sd.load_scenario(args.scenario)
    x = jnp.array([float(sc.values[k]) for k in keys])
    command = "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:])
    wall0 = time.perf_counter()
    load0 = os.getloadavg()

    rows, notes = [], []
    for model in [m.strip() for m in args.models.split(",") if m.strip()]:
        print(f"{model} ...", flush=True)
        f = sd.as_function(sc, keys, model=model)

        def life(v, f=f):
            return f(v).t_hours

        built = [compile_fn(fn, x) for fn in (life, jax.jacfwd(life), jax.grad(life))]
        runs = measure([b[1] for b in built], x, args.repeats)
        # (compile s, median run s, value, median over rounds of run / forward run)
        fwd, jf, gr = (
            (b[0], statistics.median(r) if r else None, b[2],
             statistics.median(ri / rf for ri, rf in zip(r, runs[0])) if r and runs[0] else None)
            for b, r in zip(built, runs))
        rows.append((model, fwd, jf, gr))
        if model == "exact":
            cfg = split(sc)[0]
            notes.append(f"- exact: solver.method = {cfg.method!r} (the scenario's setting)")
        if isinstance(jf[2], np.ndarray) and isinstance(gr[2], np.ndarray):
            d = np.max(np.abs(jf[2] - gr[2]) / np.abs(jf[2]))
            notes.append(f"- {model}: t = {float(fwd[2]):.4f} h, d t / d ({', '.join(keys)}) = "
                         + ", ".join(f"{g:.6g}" for g in jf[2])
                         + f"; jacfwd and grad agree to {d:.1e} relative")
        elif isinstance(fwd[2], np.ndarray):
            notes.append(f"- {model}: t = {float(fwd[2]):.4f} h")
        for name, m in (("forward", fwd), ("jacfwd", jf), ("grad", gr)):
            if m[0] is None:
                notes.append(f"- {model} {name}: not supported: {m[2]}")
        print(f"  forward {fwd[:2]}, jacfwd {jf[:2]} ({jf[3]}), grad {gr[:2]} ({gr[3]})", flush=True)

    def cell(m, ref):
        c, r, _, ratio = m
        if c is None:
            return ["not supported", "-", "-"]
        return [f"{c:.1f}", f"{r * 1e3:.3g}", "" if ref is None or ratio is None else f"{ratio:.2f}"]

    head = ["model", "forward compile s", "forward run ms", "jacfwd compile s", "jacfwd run ms",
            "jacfwd / forward", "grad compile s", "grad run ms", "grad / forward"]
    lines = [
        f"# Cost of the lifetime gradient relative to the forward solve, {args.scenario}",
        "",
        f"Measured: {datetime.date.today().isoformat()}",
        "",
        (f"Machine: {machine()}; load average {load0[0]:.2f} at the start, "
         f"{os.getloadavg()[0]:.2f} at the end (a shared machine: expect +-30 %). Versions: python "
         f"{platform.python_version()}, jax {jax.__version__}, numpy {np.__version__}."),
        "",
        f"Command: `{command}` ({time.perf_counter() - wall0:.0f} s in all).",
        "",
        (f"Function: `as_function({args.scenario!r}, {keys}, model=M)(x).t_hours`, the lifetime to "
         f"the stop, at x = ({', '.join(f'{v:g}' for v in np.asarray(x))}); jacfwd and grad of it "
         f"with respect to x (both {len(keys)} derivatives). Each jitted and compiled ahead of "
         f"time; run times are the median of {args.repeats} after compilation, the three modes run in "
         f"turn (round r runs each once); a ratio is the median over the rounds of the mode's "
         f"run over the forward run of the same round."),
        "",
        "| " + " | ".join(head) + " |",
        "|---|" + "---:|" * (len(head) - 1),
    ]
    for model, fwd, jf, gr in rows:
        fc = cell(fwd, None)[:2]
        lines.append("| " + " | ".join([model, *fc, *cell(jf, fwd), *cell(gr, fwd)]) + " |")
    lines += ["", *notes]
    text = "\n".join(lines)
    print("\n" + text)
    out = Path(args.out)
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")
    print(f"\nwritten to {out}")


if __name__ == "__main__":
    main()
