"""The ``satdrag`` command.

    satdrag run NAME_OR_PATH [--model exact] [--set section.key=value ...] [--json]
    satdrag scenarios
    satdrag show NAME_OR_PATH

Bad input (an unknown key, a value out of range, a malformed file) prints one line naming the
field, its value and what is allowed, and exits with status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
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
