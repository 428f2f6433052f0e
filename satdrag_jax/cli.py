"""The ``satdrag`` command.

    satdrag run NAME_OR_PATH [--model exact] [--set section.key=value ...] [--json]
    satdrag scenarios
    satdrag show NAME_OR_PATH
    satdrag attitude NAME_OR_PATH [--set section.key=value ...] [--json] [--plot FILE.png]

Bad input (an unknown key, a value out of range, a malformed file) prints one line naming the
field, its value and what is allowed, and exits with status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own convention)
        self.exit(EXIT_USAGE, f"satdrag: error: {message}\n")


def _setup_jax():
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = os.environ.get("SATDRAG_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "satdrag_jax"))
    if cache and cache.lower() != "off":
        try:
            os.makedirs(cache, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        except OSError:
            pass  # an unwritable cache only costs compile time


def _parse_sets(items):
    from .scenario import ScenarioError

    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ScenarioError(f"--set {item!r}: must be section.key=value")
        out[key.strip()] = value.strip()
    return out


def _summary(name, model, config, result, wall):
    d = result.to_dict()
    lines = [
        f"{name}: model {model} ({config.method}, {config.steps_per_rev} steps/rev): {d['status']}",
        f"  revolutions  {d['revolutions']:.3f}",
        f"  duration     {d['t_hours']:.4f} h ({d['t_hours'] / 24.0:.4f} days)",
        f"  e            {d['e']:.6f}",
        f"  perigee      radius {d['rp_km']:.3f} km, altitude {d['hp_km']:.3f} km, "
        f"change {d['drp_km']:+.4f} km",
        f"  p            {d['p_km']:.3f} km",
        f"  apsides      sigma {d['sigma_deg']:.6f} deg",
        f"  plane        i {d['i_deg']:.6f} deg, node {d['node_deg']:.6f} deg, "
        f"omega {d['omega_deg']:.6f} deg",
        f"  wall         {wall:.2f} s",
    ]
    return "\n".join(lines)


def _cmd_run(args):
    from . import params
    from .models import run
    from .scenario import load_scenario

    sc = load_scenario(args.scenario, **_parse_sets(args.set))
    _setup_jax()  # only once the input is known to be good
    t0 = time.perf_counter()
    result = run(sc, model=args.model)
    wall = time.perf_counter() - t0
    if args.json:
        out = {"scenario": sc.name, "model": args.model, **result.to_dict(), "wall_s": wall}
        print(json.dumps(out))
    else:
        config, _ = params.split(sc)
        print(_summary(sc.name, args.model, config, result, wall))
    return 0 if result.status_name in ("stopped", "reentered") else 1


def _cmd_scenarios(args):
    from .scenario import builtin_names, builtin_text

    for name in builtin_names():
        first = builtin_text(name).splitlines()[0].lstrip("# ").strip()
        print(f"{name:20s} {first}")
    return 0


def _cmd_show(args):
    from .scenario import builtin_names, builtin_text, load_scenario

    if args.scenario in builtin_names():
        print(builtin_text(args.scenario), end="")
    else:
        print(load_scenario(args.scenario).to_toml(), end="")
    return 0


def _attitude_summary(rep):
    from .attitude import REGIME_TEXT

    lines = []
    head = f"{rep['scenario']}: "
    if rep["mode"] == "resonance":
        head += f"resonance n = {rep['n']}, s = {rep['s']}"
    else:
        head += "no resonance"
    b = "inf" if rep["b"] is None else f"{rep['b']:.6g}"
    head += f"; kappa {rep['kappa']:.6g}, eps {rep['eps']:.6g} (b {b}), f {rep['f']:+d}"
    lines.append(head)
    lines.append(f"  drag law     Cx = {rep['cx0']:g} - {rep['c1']:g} cos 2 alpha; rate0 "
                 f"{rep['rate0_rot_per_rev']:.6f} rot/rev, mean motion {rep['omega0']:.6f} /tau")
    if rep["mode"] == "resonance":
        regs = rep.get("stationary_regimes", [])
        if regs:
            text = ", ".join(
                f"x = {math.degrees(r['x_rad']):+.2f} deg ({'centre' if r['stable'] else 'saddle'})"
                for r in regs)
        else:
            text = "none"
        lines.append(f"  stationary   {text}   [x = sigma - gamma0, (4.12)-(4.13)]")
        lines.append(f"  start        gamma0 {rep['gamma0_deg']:.3f} deg, x0 {rep['x0_deg']:.3f} deg, "
                     f"d gamma/d tau {rep['dgamma0']:.4g}")
        regime = REGIME_TEXT[rep["regime"]]
        if rep["centre_x_rad"] is not None:
            regime += f" (x = {math.degrees(rep['centre_x_rad']):+.2f} deg)"
        lines.append(f"  regime       {regime}   [averaged phase plane]")
        lines.append(f"  exact        {REGIME_TEXT[rep['regime_exact']]} "
                     f"({rep['turning_points_exact']} turning point(s) of d gamma/d tau)")
        err = rep["max_error"]
        lines.append(f"  exact - avg  max |gamma| {err['gamma_rad']:.3g} rad, |z| {err['z']:.3g}, "
                     f"|q| {err['q']:.3g}, |dM| {err['dM_rad']:.3g} rad")
        dm = rep["dM_end_rad"]
        lines.append(f"  mean anomaly dM(end) exact {dm['exact']:.5g} rad, averaged "
                     f"{dm['averaged']:.5g}, (4.11) {dm['formula_4_11']:.5g}")
    else:
        lines.append(f"  regime       {REGIME_TEXT[rep['regime']]}: averaged dz/dtau = 0; exact "
                     f"max |z - z0| = {rep['max_dz']:.3g} (kappa = {rep['kappa']:.3g})")
    lines.append(f"  span         {rep['revolutions']} revolutions, kappa tau {rep['kappa_tau_end']:.3f}, "
                 f"{rep['t_hours']:.2f} h; e {rep['e_end']:.6f}, perigee change "
                 f"{rep['drp_km']:+.3f} km; {rep['status']}")
    lines.append(f"  wall         {rep['wall_s']:.2f} s")
    return "\n".join(lines)


def _cmd_attitude(args):
    from .scenario import ScenarioError, load_scenario

    sc = load_scenario(args.scenario, **_parse_sets(args.set))
    if args.plot is not None:
        folder = os.path.dirname(os.path.abspath(args.plot))
        if not args.plot.lower().endswith(".png"):
            raise ScenarioError(f"--plot {args.plot!r}: must be a .png file")
        if not os.path.isdir(folder):
            raise ScenarioError(f"--plot {args.plot!r}: no such directory {folder!r}")
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ScenarioError("--plot: needs matplotlib (pip install 'satdrag_jax[plot]')") from None
    _setup_jax()
    from .attitude import plot_phase_plane, run_attitude

    run = run_attitude(sc)
    if args.plot is not None:
        try:
            plot_phase_plane(run, args.plot)
        except OSError as exc:
            raise ScenarioError(f"--plot {args.plot!r}: cannot write ({exc})") from None
    if args.json:
        print(json.dumps(run.report))
    else:
        print(_attitude_summary(run.report))
        if args.plot is not None:
            print(f"  plot         {args.plot}")
    return 0 if run.report["status"] == "ok" else 1


def build_parser():
    from .models import MODELS

    parser = _Parser(prog="satdrag", description="Satellite orbit evolution under aerodynamic forces.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("run", help="integrate one scenario")
    p.add_argument("scenario", help="built-in name (see `satdrag scenarios`) or path to a TOML file")
    p.add_argument("--model", default="exact", choices=MODELS)
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a value")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("show", help="print a scenario as TOML")
    p.add_argument("scenario")
    p.set_defaults(func=_cmd_show)
    p = sub.add_parser("attitude", help="motion about the centre of mass (section 4)")
    p.add_argument("scenario", help="built-in name or TOML path with an [attitude] section")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a value")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the phase plane (gamma, d gamma/d tau)")
    p.set_defaults(func=_cmd_attitude)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .scenario import ScenarioError

    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"satdrag: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("satdrag: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
