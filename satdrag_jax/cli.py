"""The ``satdrag`` command.

    satdrag run NAME_OR_PATH [--model exact] [--set section.key=value ...] [--json]
    satdrag compare NAME_OR_PATH [--set ...] [--json]
    satdrag figure paper-fig1|paper-fig2 --out FILE.png
    satdrag --version
    satdrag scenarios
    satdrag show NAME_OR_PATH
    satdrag keys [SECTION]
    satdrag attitude NAME_OR_PATH [--set section.key=value ...] [--json] [--plot FILE.png]
    satdrag sweep NAME_OR_PATH --grid KEY=START:STOP:NUM [--grid ...] --out FILE [--model M]
        [--set ...] [--chunk N] [--resume] [--json]
    satdrag montecarlo NAME_OR_PATH --dist KEY=normal(MU,SIGMA) [--dist ...] --n N [--seed S]
        [--model M] [--set ...] [--out FILE] [--chunk N] [--resume] [--json] [--plot FILE.png]
    satdrag fit OBSERVATIONS [--scenario S] [--params K,K] [--model M] [--plot FILE.png] [--json]
        [--density-history [--knots N] [--smoothing LAMBDA]]
    satdrag space-weather [--download [--url URL]] [--json]

Every command that reads a scenario or observations also takes ``--space-weather FILE``: the
CelesTrak SW-All.csv that dated NRLMSIS scenarios read (otherwise ``$SATDRAG_SPACE_WEATHER``,
then the user cache that ``satdrag space-weather --download`` fills).

Bad input (an unknown key, a value out of range, a malformed file) prints one line naming the
field, its value and what is allowed, and exits with status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import math
import os
import sys
import time
import warnings

from . import params, studies
from .atmosphere import space_weather as space_weather_lookup
from .atmosphere.space_weather import SpaceWeatherError
from .constants import MU_KM3_S2, R_E_KM
from .estimation import fit
from .estimation.observations import ObservationError, load_observations
from .plotting.attitude import plot_phase_plane
from .plotting.fit import plot_fit
from .plotting.paper import paper_figure
from .plotting.studies import plot_lifetimes
from .propagators.attitude import REGIME_TEXT, run_attitude
from .runner import MODELS, analytic_coverage, run
from .scenario import (
    SCHEMA,
    ScenarioError,
    builtin_names,
    builtin_text,
    key_lines,
    load_scenario,
    perigee_radius_km,
    unknown_key_message,
)
from .studies import DEFAULT_CHUNK_SIZE, DEFAULT_MODEL, MODEL_CHUNK_SIZE, summary
from .studies.storage import ChunkWarning, check_out_path
from .version import __version__

EXIT_USAGE = 2
"""Exit status of bad input (a usage error or a refused value)."""


def _one_line(message) -> str:
    """A message on one line: line breaks and other control characters inside it (from a
    file name, an argument) escaped as Python would write them."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message))


class _HelpFormatter(argparse.HelpFormatter):
    """Help that names each option's default: ``(default: X)`` appended where an option has
    a default (not None or False) and its help does not already say it."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (default not in (None, False, argparse.SUPPRESS) and "default" not in text
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit 2 (argparse's own convention)
        self.exit(EXIT_USAGE, f"satdrag: error: {_one_line(message)}\n")


def _setup_jax():
    import jax

    jax.config.update("jax_enable_x64", True)
    # One cache root for compiled programs and the NRLMSIS tables ($SATDRAG_CACHE_DIR, else
    # the platformdirs user cache): warm runs then skip both the compilation and pymsis.
    root = os.environ.get("SATDRAG_CACHE_DIR")
    if root is None:
        import platformdirs

        root = str(platformdirs.user_cache_path("satdrag"))
    cache = None if root.lower() == "off" else os.path.join(os.path.expanduser(root), "jax")
    if cache:
        try:
            os.makedirs(cache, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        except OSError:
            pass  # an unwritable cache only costs compile time


def host_devices():
    """One host device per core for a study (its members are split over the local devices).

    XLA_FLAGS is read when JAX's backend starts, so this acts in a fresh ``satdrag`` process;
    a device count the user put in XLA_FLAGS is kept, and accelerators are not affected.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    cores = os.cpu_count() or 1
    if cores > 1 and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={cores}".strip()


def _json(obj) -> str:
    """``obj`` as one line of JSON (RFC 8259, which has no NaN or infinity: those are null)."""

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(obj), allow_nan=False)


def parse_sets(items):
    """The ``--set section.key=value`` items as a dict of overrides (values still text)."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ScenarioError(f"--set {item!r}: must be section.key=value")
        out[key.strip()] = value.strip()
    return out


def _method(config) -> str:
    """The exact model's integrator, as the summary line names it."""
    if config.method == "collocation":
        return (f" (collocation, {config.collocation_nodes} nodes x "
                f"{config.collocation_iterations} sweeps per half arc)")
    if config.method == "rk4":
        return f" (rk4, {config.steps_per_rev} steps/rev)"
    return f" (adaptive, rtol {config.rtol:g})"


def _start_utc(sc):
    """The run's start, ``datetime64[s]`` UTC, where the scenario has a date (``orbit.epoch``
    or ``atmosphere.date``): ``atmosphere.date_offset_days`` after 00:00 UT of the date (the
    epoch's time of day; 0 for a date alone), ``None`` without a date."""
    import numpy as np

    date = sc.get("atmosphere.date")
    if date is None:
        return None
    offset = float(sc.get("atmosphere.date_offset_days", 0.0))
    return np.datetime64(str(date), "s") + np.timedelta64(round(offset * 86400.0), "s")


def _end_utc(start_utc, t_hours):
    """The instant ``t_hours`` after ``start_utc`` (to the second), or None without a start or
    a finite duration."""
    import numpy as np

    if start_utc is None or not math.isfinite(t_hours):
        return None
    return start_utc + np.timedelta64(round(t_hours * 3600.0), "s")


def _utc(t) -> str | None:
    """``datetime64`` as ISO 8601 UTC text (``...Z``), None as None."""
    return None if t is None else f"{t}Z"


def _compiling_text(model) -> str:
    return f"satdrag: compiling the {model} model (first run; cached afterwards)..."


@contextlib.contextmanager
def _compiling(model):
    """On a terminal, one line on stderr while the first compiled call of ``model`` runs (a
    compilation of 30-60 s otherwise shows nothing), erased after it. Nothing where stderr is
    not a terminal (a log, a test)."""
    stream = sys.stderr
    if not stream.isatty():
        yield
        return
    stream.write(_compiling_text(model))
    stream.flush()
    try:
        yield
    finally:
        stream.write("\r\033[K")  # back to the line's start, and erase it
        stream.flush()


def _summary(name, model, config, result, wall, start_utc=None):
    d = result.to_dict()
    a = d["p_km"] / (1.0 - d["e"] ** 2)  # the end state's semi-major axis and apogee
    ra = a * (1.0 + d["e"])
    period_min = 2.0 * math.pi * math.sqrt(a**3 / MU_KM3_S2) / 60.0
    end = _end_utc(start_utc, d["t_hours"])
    when = [] if end is None else [f"  start, end   {start_utc}Z to {end}Z (UTC)"]
    lines = [
        f"{name}: model {model}{_method(config) if model == 'exact' else ''}: {d['status']}",
        ("  revolutions  n/a (closed forms)" if not math.isfinite(d["revolutions"])
         else f"  revolutions  {d['revolutions']:.3f}"),
        f"  duration     {d['t_hours']:.4f} h ({d['t_hours'] / 24.0:.4f} days)",
        f"  e            {d['e']:.6f}",
        (f"  perigee      radius {d['rp_km']:.3f} km, altitude {d['hp_km']:.3f} km, "
         f"change {d['drp_km']:+.4f} km"),
        f"  apogee       radius {ra:.3f} km, altitude {ra - R_E_KM:.3f} km",
        f"  orbit        a {a:.3f} km, p {d['p_km']:.3f} km, period {period_min:.3f} min",
        f"  apsides      sigma {d['sigma_deg']:.6f} deg",
        (f"  plane        i {d['i_deg']:.6f} deg, node {d['node_deg']:.6f} deg, "
         f"omega {d['omega_deg']:.6f} deg"),
        *when,
        f"  wall         {wall:.2f} s",
    ]
    return "\n".join(lines)


def stop_at_start(sc):
    """Which stop condition already holds at the start (the run is then 0 h long), as a
    sentence, or None. Read from the scenario's values as the propagators compare them: e at
    or below ``stop.e``, the perigee at or below ``stop.perigee_altitude_km``."""
    e_stop = sc.get("stop.e")
    if e_stop is not None and sc["orbit.e0"] <= e_stop:
        return (f"stop.e = {e_stop!r} already holds at the start (orbit.e0 = "
                f"{sc['orbit.e0']!r}): the run is 0 h")
    hp_stop = sc.get("stop.perigee_altitude_km")
    if hp_stop is not None:
        hp0 = perigee_radius_km(sc.values) - R_E_KM
        if hp0 <= hp_stop:
            return (f"stop.perigee_altitude_km = {hp_stop!r} already holds at the start (perigee "
                    f"altitude {hp0:.3f} km): the run is 0 h")
    return None


def _cmd_run(args):
    sc = load_scenario(args.scenario, **parse_sets(args.set))
    _setup_jax()  # only once the input is known to be good
    warning = stop_at_start(sc)
    if warning is not None:
        print(f"satdrag: warning: {warning}", file=sys.stderr)
    t0 = time.perf_counter()
    with _compiling(args.model):
        result = run(sc, model=args.model)
    wall = time.perf_counter() - t0
    if not bool(result.in_validity) and result.status_name != "invalid":
        print(f"satdrag: warning: model {args.model} used outside its validity: lambda p = "
              f"{float(result.lambda_p_min):.1f} (see `satdrag compare` for the other models)",
              file=sys.stderr)
    if args.json:
        out = {"scenario": sc.name, "model": args.model, **result.to_dict(), "wall_s": wall}
        start = _start_utc(sc)
        if start is not None:
            out["start_utc"] = _utc(start)
            out["end_utc"] = _utc(_end_utc(start, out["t_hours"]))
        if warning is not None:
            out["warning"] = warning
        print(_json(out))
    else:
        config, _ = params.split(sc)
        print(_summary(sc.name, args.model, config, result, wall, _start_utc(sc)))
    return 0 if result.status_name in ("stopped", "reentered") else 1


def _cmd_compare(args):
    import math

    sc = load_scenario(args.scenario, **parse_sets(args.set))
    _setup_jax()
    rows = []
    for model in MODELS:
        why = analytic_coverage(sc) if model == "analytic" else None
        if why is not None:
            rows.append({"model": model, "covered": False, "reason": why})
            continue
        t0 = time.perf_counter()
        with _compiling(model):
            run(sc, model=model)  # compiles (or loads from the cache)
        t1 = time.perf_counter()
        r = run(sc, model=model)
        t2 = time.perf_counter()
        rows.append({"model": model, "covered": True, **r.to_dict(),
                     "first_call_s": t1 - t0, "run_s": t2 - t1})
    ref = rows[0]
    start = _start_utc(sc)
    for row in rows:
        if row["covered"]:
            row["dt_rel"] = row["t_hours"] / ref["t_hours"] - 1.0
            row["ddrp_km"] = row["drp_km"] - ref["drp_km"]
            if start is not None:
                row["end_utc"] = _utc(_end_utc(start, row["t_hours"]))
    if args.json:
        dated = {} if start is None else {"start_utc": _utc(start)}
        print(_json({"scenario": sc.name, **dated, "models": rows}))
        return 0
    print(f"{sc.name}: every model against exact (run time after compilation)")
    if start is not None:
        print(f"start {start}Z (UTC)")
    end_head = "" if start is None else f" {'end (UTC)':>20s}"
    head = (f"{'model':9s} {'status':9s} {'duration h':>12s} {'perigee chg km':>15s} {'e':>9s} "
            f"{'revs':>9s} {'run ms':>9s} {'rel dt vs exact':>15s} {'d(drp) km':>10s}{end_head}")
    print(head)
    print("-" * len(head))
    warnings = []
    for row in rows:
        if not row["covered"]:
            print(f"{row['model']:9s} not covered: {row['reason']}")
            continue
        revs = "-" if math.isnan(row["revolutions"]) else f"{row['revolutions']:.2f}"
        end = "" if start is None else f" {row['end_utc'] or '-':>20s}"
        print(f"{row['model']:9s} {row['status']:9s} {row['t_hours']:12.4f} {row['drp_km']:15.4f} "
              f"{row['e']:9.6f} {revs:>9s} {row['run_s'] * 1e3:9.2f} {row['dt_rel']:+15.3e} "
              f"{row['ddrp_km']:+10.4f}{end}")
        if not row["in_validity"]:
            warnings.append(f"warning: model {row['model']} used outside its validity "
                            f"(lambda p = {row['lambda_p_min']:.1f})")
    for w in warnings:
        print(w, file=sys.stderr)
    return 0


def _cmd_figure(args):
    _check_plot(args.out, "--out")
    _setup_jax()
    ends = {}

    def draw(path):
        ends.update(paper_figure(args.figure, path))

    _write_plot(draw, args.out, "--out")
    for name, by_model in ends.items():
        for model, (e, days, hp) in by_model.items():
            print(f"{name:18s} {model:8s} e {e:.4f}  {days:8.3f} days  perigee {hp:7.2f} km")
    print(f"wrote {args.out}")
    return 0


def _cmd_scenarios(args):
    for name in builtin_names():
        first = builtin_text(name).splitlines()[0].lstrip("# ").strip()
        print(f"{name:20s} {first}")
    return 0


def _cmd_show(args):
    sc = load_scenario(args.scenario)
    if args.scenario in builtin_names():  # its opening comment says what it is
        for line in builtin_text(args.scenario).splitlines():
            if not line.startswith("#"):
                break
            print(line)
    print(sc.to_toml(), end="")
    return 0


def _cmd_keys(args):
    for line in key_lines(args.section):
        print(line)
    return 0


def _check_study_keys(options, flag):
    """Refuse an unknown ``--grid``/``--dist`` key with the closest numeric keys (``did you
    mean X?``) before the study starts; the rest of each option is checked by its parser."""
    known = {f"{s}.{k}" for s in SCHEMA for k in SCHEMA[s]}
    for text in options or ():
        key, sep, _ = text.partition("=")
        key = key.strip()
        dotted = key.replace("__", ".", 1) if "." not in key else key
        if sep and key and dotted not in known:
            raise ScenarioError(unknown_key_message(dotted, label=f"{flag} {text!r}",
                                                    kinds=(float,)))


def _attitude_summary(rep):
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
    sc = load_scenario(args.scenario, **parse_sets(args.set))
    _check_plot(args.plot)
    _setup_jax()
    run = run_attitude(sc)
    if args.plot is not None:
        _write_plot(lambda path: plot_phase_plane(run, path), args.plot)
    if args.json:
        print(_json(run.report))
    else:
        print(_attitude_summary(run.report))
        if args.plot is not None:
            print(f"  plot         {args.plot}")
    return 0 if run.report["status"] == "ok" else 1


def _check_plot(path, flag="--plot"):
    """Refuse, before any computing, a PNG path that cannot be written: not ``NAME.png``, a
    directory, a missing or unwritable folder, or no matplotlib."""
    if path is None:
        return
    folder = os.path.dirname(os.path.abspath(path))
    stem, ext = os.path.splitext(os.path.basename(path))
    if ext.lower() != ".png" or not stem:
        raise ScenarioError(f"{flag} {path!r}: must be a .png file (NAME.png)")
    if os.path.isdir(path):
        raise ScenarioError(f"{flag} {path!r}: is a directory")
    if not os.path.isdir(folder):
        raise ScenarioError(f"{flag} {path!r}: no such directory {folder!r}")
    if not os.access(folder, os.W_OK):
        raise ScenarioError(f"{flag} {path!r}: directory {folder!r} is not writable")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ScenarioError(f"{flag}: needs matplotlib (pip install 'satdrag_jax[plot]')") from None


def _write_plot(draw, path, flag="--plot"):
    """``draw(path)``, an error writing it said in one line."""
    try:
        draw(path)
    except OSError as exc:
        raise ScenarioError(f"{flag} {path!r}: cannot write ({exc})") from None


def _study_report(kind, sc, args, df, wall):
    rep = {"scenario": sc.name, "kind": kind, "model": args.model, **summary(df), "wall_s": wall,
           "members_per_s": len(df) / wall if wall > 0 else None, "out": args.out}
    if kind == "montecarlo":
        rep["seed"] = args.seed
    start = _start_utc(sc)
    if start is not None:
        rep["start_utc"] = _utc(start)
    if rep.get("n_outside_validity"):
        print(f"satdrag: warning: model {args.model} used outside its validity for "
              f"{rep['n_outside_validity']} of {rep['n_ok']} ok members (column in_validity)",
              file=sys.stderr)
    if args.json:
        print(_json(rep))
        return
    print(f"{sc.name}: {kind} of {rep['n']} members, model {args.model}: {rep['n_ok']} ok "
          f"({', '.join(f'{k} {v}' for k, v in rep['status_counts'].items())})")
    if start is not None:  # the members' durations count from it
        print(f"  {'start':15s} {rep['start_utc']} (UTC)")
    # the duration in hours (the column) and in days (the plot's unit), every figure with its unit
    for col, label, unit, scale in (("t_hours", "duration", "h", 1.0),
                                    ("t_hours", "", "days", 1.0 / 24.0),
                                    ("drp_km", "perigee change", "km", 1.0)):
        s = rep[col]
        if s["mean"] is not None:
            v = {k: s[k] * scale for k in ("mean", "std", "p5", "p50", "p95")}
            print(f"  {label:15s} mean {v['mean']:.6g} {unit}, std {v['std']:.3g} {unit}, "
                  f"p5 {v['p5']:.6g} {unit}, p50 {v['p50']:.6g} {unit}, p95 {v['p95']:.6g} {unit}")
    print(f"  {'wall':15s} {wall:.2f} s ({rep['members_per_s']:.1f} members/s)")
    if args.out:
        print(f"  {'out':15s} {args.out}")


def _run_study(kind, args):
    """Common part of `sweep` and `montecarlo`: SIGTERM stops like Ctrl-C (the saved chunks
    stay for --resume)."""
    import signal

    sc = load_scenario(args.scenario, **parse_sets(args.set))
    if kind == "sweep":
        grid = dict(studies.parse_grid(g) for g in args.grid)
    else:
        dists = dict(studies.parse_dist(d) for d in args.dist)
        _check_plot(args.plot)
    if args.out is not None:
        check_out_path(args.out)
    client, local = _dask_client(args)
    if client is None:
        host_devices()  # on a cluster each worker uses its own devices
    _setup_jax()

    def stop(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    show = warnings.showwarning

    def warn(message, category, *args, **kwargs):  # a damaged chunk: one line each
        if issubclass(category, ChunkWarning):
            print(f"satdrag: warning: {_one_line(message)}", file=sys.stderr)
        else:
            show(message, category, *args, **kwargs)

    caught = warnings.catch_warnings()  # restores the filters and showwarning after
    caught.__enter__()
    warnings.simplefilter("always", ChunkWarning)
    warnings.showwarning = warn
    t0 = time.perf_counter()
    try:
        where = {"client": False if client is None else client}
        if sys.stderr.isatty():  # a whole line: the progress bar draws below it, at 0 until then
            print(_compiling_text(args.model), file=sys.stderr, flush=True)
        if kind == "sweep":
            df = studies.sweep(sc, grid, model=args.model, out=args.out, chunk_size=args.chunk,
                               resume=args.resume, **where)
        else:
            df = studies.monte_carlo(sc, dists, n=args.n, seed=args.seed, model=args.model,
                                     out=args.out, chunk_size=args.chunk, resume=args.resume,
                                     **where)
    except KeyboardInterrupt:
        if args.out is not None:
            print(f"satdrag: interrupted; finished chunks are saved in {args.out}.chunks: run "
                  "the same command with --resume to continue", file=sys.stderr)
            return 130
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        caught.__exit__(None, None, None)
        if client is not None:
            client.close()
        if local is not None:
            local.close()
    wall = time.perf_counter() - t0
    if kind == "montecarlo" and args.plot is not None:
        _write_plot(lambda path: plot_lifetimes(
            df, path, title=f"{sc.name}: {len(df)} members, {args.model}"), args.plot)
    _study_report(kind, sc, args, df, wall)
    return 0


def _cmd_sweep(args):
    _check_study_keys(args.grid, "--grid")
    return _run_study("sweep", args)


def _cmd_montecarlo(args):
    _check_study_keys(args.dist, "--dist")
    return _run_study("montecarlo", args)


def _fit_summary(res):
    head = (f"{res.observations.source}: {res.observations.t_days.shape[0]} observations, "
            f"model {res.model}: {res.message}")
    lines = [head]
    for k, v in res.params.items():
        why = (res.undetermined or {}).get(k)
        lines.append(f"  {k:24s} {v:.6g} +- {res.stderr[k]:.2g}"
                     + ("" if why is None else f"   UNDETERMINED: {why}"))
    lines.append(f"  rms misfit               e {res.rms['e']:.3g}, perigee {res.rms['hp_km']:.3g} km")
    lines.append(f"  iterations               {res.iterations}")
    alt = res.scenario["stop.perigee_altitude_km"]
    if res.predicted_reentry_utc:
        lines.append(f"  re-entry (perigee {alt:g} km) {res.predicted_reentry_utc} "
                     f"+- {res.reentry_stderr_days:.2g} days")
    elif res.undetermined:
        lines.append(f"  re-entry (perigee {alt:g} km) withheld: the data do not determine "
                     + ", ".join(res.undetermined))
    elif res.reentry_days == res.reentry_days:  # no absolute epochs, but a time
        lines.append(f"  re-entry (perigee {alt:g} km) {res.reentry_days:.2f} days after the last")
    else:
        lines.append(f"  re-entry (perigee {alt:g} km) not reached")
    dh = res.density_history
    if dh is not None:
        lines.append(f"  density history          {dh.t_days.shape[0]} knots, smoothing "
                     f"{dh.smoothing:.3g}, {dh.effective_parameters:.1f} effective parameters")
        for j in range(dh.t_days.shape[0]):
            when = dh.dates[j] if dh.dates else f"day {dh.t_days[j]:.1f}"
            flux = ""
            if dh.f107_81d is not None:
                flux = f"   F10.7a {dh.f107_81d[j]:6.1f}{'' if dh.f107_observed[j] else ' (forecast)'}"
            lines.append(f"    {when:22s} factor {dh.factor[j]:6.3f} +- {dh.stderr[j]:5.3f}{flux}")
        if dh.correlation_f107_81d is not None:
            lines.append(f"  correlation with F10.7a  {dh.correlation_f107_81d:+.3f} (ln factor against "
                         f"ln F10.7a at the knots with observed flux; slope "
                         f"{dh.slope_vs_log_f107_81d:.2f})")
        if dh.correlation_f107_81d_intervals is not None:
            lines.append(f"                           {dh.correlation_f107_81d_intervals:+.3f} (ln mean "
                         f"factor against ln mean F10.7a over the "
                         f"{int(sum(dh.interval_observed))} spans between observations with "
                         "observed flux)")
        tm = dh.timing
        lines.append(f"  timing residual          rms {tm.rms_days:.3g} days (span weights), "
                     f"{tm.rms_equal_days:.3g} (equal), max {tm.max_abs_days:.3g}")
    lines.append(f"  wall                     {res.wall_s:.2f} s")
    return "\n".join(lines)


def _cmd_fit(args):
    try:
        obs = load_observations(args.observations)
    except ObservationError as exc:
        raise ScenarioError(str(exc)) from None
    sc = None if args.scenario is None else load_scenario(args.scenario)
    for flag, value in (("--knots", args.knots), ("--smoothing", args.smoothing)):
        if value is not None and not args.density_history:
            raise ScenarioError(f"{flag} {value:g}: only with --density-history")
    params = args.params
    if params is None:
        # Beside a density history only the path (perigee against e) determines H, and the
        # path carries the luni-solar and zonal perturbations the model leaves out: a given
        # scenario's H (a plain fit's, say) is kept; without one H is fitted too.
        params = ("vehicle.eps" if args.density_history and sc is not None
                  else "atmosphere.H_km,vehicle.eps")
    keys = tuple(k.strip() for k in params.split(",") if k.strip())
    _check_plot(args.plot)
    _setup_jax()
    history = {}
    if args.density_history:
        history = {"density_history": True if args.knots is None else args.knots,
                   "smoothing": args.smoothing}
    res = fit(obs, sc, params=keys, model=args.model, **history)
    if args.plot is not None:
        _write_plot(lambda path: plot_fit(res, path), args.plot)
    if args.json:
        print(_json(res.to_dict()))
    else:
        print(_fit_summary(res))
        if args.plot is not None:
            print(f"  plot                     {args.plot}")
    if res.undetermined:
        print("satdrag: fit unreliable: the data do not determine "
              + "; ".join(f"{k} ({why})" for k, why in res.undetermined.items())
              + ": no re-entry date", file=sys.stderr)
    return 0 if res.reliable else 1


def _cmd_reentry(args):
    from .reentry import ReentryError, predict_reentry

    _check_plot(args.plot)
    host_devices()  # the fit's batch and the ensemble split over the cores
    _setup_jax()
    tell = (lambda msg: print(f"satdrag reentry: {msg}", file=sys.stderr, flush=True)) \
        if sys.stderr.isatty() else None
    try:
        pred = predict_reentry(args.observations, as_of=args.as_of,
                               space_weather=args.space_weather, n=args.n, seed=args.seed,
                               before=args.before or (), horizon_days=args.horizon_days,
                               plot_data=args.plot is not None, progress=tell)
    except (ReentryError, ObservationError, SpaceWeatherError) as exc:
        raise ScenarioError(str(exc)) from None
    if args.plot is not None and pred.status == "predicted":
        from .plotting.reentry import plot_reentry

        _write_plot(lambda path: plot_reentry(pred, path), args.plot)
    rep = pred.to_dict()
    if args.json:
        print(_json(rep))
    else:
        print(_reentry_summary(rep, args.plot if pred.status == "predicted" else None))
    return 0 if pred.status == "predicted" else 1


def _reentry_summary(rep, plot) -> str:
    r, d, fit, used = rep["reentry_utc"], rep["remaining_days"], rep["fit"], rep["used"]
    lines = [f"  status                   {rep['status']}", f"  as of                    {rep['as_of_utc']}"]
    if rep["status"] in ("predicted", "no_reentry_within_horizon"):
        def day(v):
            return "beyond the horizon" if v is None else f"{v:.2f} days"

        lines += [f"  re-entry (median)        {r['p50'] or 'beyond the horizon'}",
                  f"  5-95 % window            {r['p5']} to {r['p95'] or 'beyond the horizon'}",
                  f"  remaining lifetime       {day(d['p50'])} (5-95 %: {day(d['p5'])} to {day(d['p95'])})"]
        for when, prob in rep["probability_before"].items():
            lines.append(f"  P(re-entry before {when}) {prob:.3f}")
    if rep["message"]:
        lines.append(f"  why                      {rep['message']}")
    if used["count"]:
        lines.append(f"  sets fitted              {used['count']}, {used['first_utc']} to "
                     f"{used['last_utc']} (window {fit['window_days']:.1f} days)")
    if fit:
        lines.append(f"  ballistic coefficient    {fit['ballistic_coefficient_m2_kg']:.4g} m^2/kg "
                     f"(Cd A / m; rms misfit of a {fit['rms_m']:.0f} m)")
        lines.append(f"  space weather            {fit['space_weather']}")
    m = rep["manoeuvres_utc"]
    lines.append(f"  manoeuvres found         {len(m)}" + (f", last {m[-1]}" if m else ""))
    lines.append(f"  members                  {rep['n']}")
    if plot:
        lines.append(f"  plot                     {plot}")
    lines.append(f"  wall                     {rep['wall_s']:.1f} s")
    return "\n".join(lines)


def _space_weather_source(args) -> str:
    """Which of the lookup's ways gives the file (the explicit option wins, the cache is last)."""
    if args.space_weather is not None:
        return "--space-weather"
    if os.environ.get(space_weather_lookup.SPACE_WEATHER_ENV):
        return "$" + space_weather_lookup.SPACE_WEATHER_ENV
    return "cache"


def _cmd_space_weather(args):
    downloaded = None
    if args.download:
        downloaded = space_weather_lookup.download_space_weather(args.url)
        sw = space_weather_lookup.load_space_weather(downloaded)
        source = "download"
    else:
        if args.url is not None:
            raise ScenarioError(f"--url {args.url!r}: only with --download")
        sw = space_weather_lookup.load_space_weather()
        source = _space_weather_source(args)
    used = space_weather_lookup.locate_space_weather() if downloaded is not None else sw.path
    if args.json:
        print(_json({"path": str(sw.path), "source": source, "url": args.url if downloaded else None,
                     "first_date": sw.first_date.isoformat(),
                     "last_observed": sw.last_observed.isoformat(), "age_days": sw.age_days(),
                     "last_date": (sw.end_date - datetime.timedelta(days=1)).isoformat(),
                     "used": str(used)}))
        return 0
    if downloaded is not None:
        print(f"downloaded {args.url} to {downloaded}")
    print(sw.describe())
    if downloaded is not None and used.resolve() != downloaded.resolve():
        print(f"note: the lookup uses {used} ({_space_weather_source(args)}), not the cache")
    return 0


def _whole_number(minimum, too_small):
    """An argparse type: a whole number ``>= minimum``; ``too_small`` formats ``{value}``."""

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(too_small.format(value=value))
        return value

    return parse


_positive_int = _whole_number(1, "{value} must be >= 1")
_knots = _whole_number(2, "{value} knots: a density history needs at least 2")


def _nonnegative_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0.0 <= value < math.inf):
        raise argparse.ArgumentTypeError(f"{text}: must be a finite number >= 0")
    return value


def _add_study_options(p, models):
    p.add_argument("scenario", help="built-in name (see `satdrag scenarios`) or path to a TOML file")
    p.add_argument("--model", default=DEFAULT_MODEL, choices=models,
                   help="the model every member runs: " + ", ".join(models))
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a value of the base scenario")
    p.add_argument("--chunk", type=_positive_int, default=None, metavar="N",
                   help=f"members per chunk, the unit of saved work (default {DEFAULT_CHUNK_SIZE}; "
                   f"{MODEL_CHUNK_SIZE['exact']} for the exact model)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from the chunks saved beside --out")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_space_weather_option(p)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run the chunks on the Dask cluster of this running `dask scheduler` "
                       "(e.g. tcp://HOST:8786; needs the dask extra; default: this process)")
    where.add_argument("--workers", type=_positive_int, metavar="N", default=None,
                       help="run the chunks on a local Dask cluster of N worker processes "
                       "(needs the dask extra; default: this process, its members split over "
                       "the cores)")


SCHEDULER_TIMEOUT_S = 15
"""Seconds `--scheduler` waits to connect before giving up."""


def _dask_client(args):
    """``(client, local_cluster)`` for --scheduler / --workers, ``(None, None)`` without;
    the dashboard's address on stderr."""
    if args.scheduler is None and args.workers is None:
        return None, None
    import logging

    from .studies.cluster import dashboard, import_distributed

    distributed = import_distributed()
    # The command reports what matters in one line; distributed's own log of a lost
    # connection (a traceback per attempt) would bury it.
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.split(".")[0] == "distributed":  # its loggers have levels of their own
            logging.getLogger(name).setLevel(logging.CRITICAL)
    local = None
    try:
        if args.workers is not None:
            with warnings.catch_warnings():  # "Port 8787 is already in use": another is taken
                warnings.filterwarnings("ignore", message="Port .* is already in use")
                # Workers import the package as they start, not at their first chunk.
                local = distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1,
                                                 processes=True, silence_logs=logging.CRITICAL,
                                                 preload=["satdrag_jax.studies.cluster"])
            client = distributed.Client(local)
        else:
            client = distributed.Client(args.scheduler, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        if local is not None:
            local.close()
        what = (f"--scheduler {args.scheduler!r}: cannot connect" if local is None
                else f"--workers {args.workers}: cannot start a local cluster")
        raise ScenarioError(f"{what} ({_one_line(str(exc))})") from None
    n = len(client.scheduler_info().get("workers", {}))
    link = dashboard(client)
    print(f"satdrag: Dask cluster, {n} worker{'' if n == 1 else 's'} now"
          + (f"; dashboard {link}" if link else "")
          + ("; the study waits for workers to join" if n == 0 else ""), file=sys.stderr)
    return client, local


def _add_space_weather_option(p):
    p.add_argument("--space-weather", metavar="FILE", default=None,
                   help="CelesTrak SW-All.csv for dated NRLMSIS scenarios (default: "
                   f"${space_weather_lookup.SPACE_WEATHER_ENV}, then the user cache that "
                   "`satdrag space-weather --download` fills)")


_MODEL_HELP = ("exact (the equations integrated revolution by revolution), averaged (averaged "
               "over a revolution by quadrature), laplace (the paper's asymptotic averaged "
               "system, large lambda p) or analytic (the closed forms)")


def build_parser():
    """The ``satdrag`` argument parser: one sub-command per line of the module docstring.

    Its ``error`` prints one line and exits with status 2.
    """
    parser = _Parser(prog="satdrag", description="Satellite orbit evolution under aerodynamic forces.")
    parser.add_argument("--version", action="version", version=f"satdrag {__version__}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("run", help="integrate one scenario")
    p.add_argument("scenario", help="built-in name (see `satdrag scenarios`) or path to a TOML file")
    p.add_argument("--model", default="exact", choices=MODELS, help=_MODEL_HELP)
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a value")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_space_weather_option(p)
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("compare", help="run every model on one scenario and tabulate them")
    p.add_argument("scenario", help="built-in name or path to a TOML file")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a value")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_space_weather_option(p)
    p.set_defaults(func=_cmd_compare)
    p = sub.add_parser("figure", help="redraw the paper's Figure 1 or 2 from the models")
    p.add_argument("figure", choices=("paper-fig1", "paper-fig2"), help="which figure")
    p.add_argument("--out", required=True, metavar="FILE.png", help="the PNG file to write")
    p.set_defaults(func=_cmd_figure)
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("show", help="print a scenario as TOML, every key with its doc and unit")
    p.add_argument("scenario", help="built-in name or path to a TOML file")
    _add_space_weather_option(p)
    p.set_defaults(func=_cmd_show)
    p = sub.add_parser("keys", help="list the scenario keys: type, unit, default and doc")
    p.add_argument("section", nargs="?", help="only this section's keys (orbit, atmosphere, "
                   "vehicle, stop, solver, attitude)")
    p.set_defaults(func=_cmd_keys)
    p = sub.add_parser("attitude", help="motion about the centre of mass (section 4)")
    p.add_argument("scenario", help="built-in name or TOML path with an [attitude] section")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a value")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the phase plane (gamma, d gamma/d tau)")
    _add_space_weather_option(p)
    p.set_defaults(func=_cmd_attitude)
    p = sub.add_parser("sweep", help="full factorial grid over scenario keys, to a file")
    _add_study_options(p, MODELS)
    p.add_argument("--grid", action="append", required=True, metavar="KEY=START:STOP:NUM",
                   help="NUM values from START to STOP (both included); repeat for more keys")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="one row per member: .csv, .parquet or .nc")
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("montecarlo", help="Monte Carlo over scenario keys")
    _add_study_options(p, MODELS)
    p.add_argument("--dist", action="append", required=True, metavar="KEY=normal(MU,SIGMA)",
                   help="normal(MU,SIGMA), uniform(A,B) or lognormal(MU,SIGMA); repeat for more")
    p.add_argument("--n", type=_positive_int, required=True, help="number of members")
    p.add_argument("--seed", type=int, default=0, help="seed of jax.random (default 0)")
    p.add_argument("--out", metavar="FILE", help="one row per member: .csv, .parquet or .nc")
    p.add_argument("--plot", metavar="FILE.png", help="draw the lifetime distribution")
    p.set_defaults(func=_cmd_montecarlo)
    p = sub.add_parser("fit", help="fit H and the density level to an observed decay")
    p.add_argument("observations", help="TLE history (.tle/.txt) or CSV (epoch, e, hp_km)")
    p.add_argument("--scenario", help="built-in name or TOML path: start values, r1, Cx, solver "
                   "(default: r1 at the first perigee, start from the closed forms)")
    p.add_argument("--params", default=None, metavar="KEY,KEY",
                   help="scenario keys to fit (default atmosphere.H_km,vehicle.eps; with "
                   "--density-history and --scenario vehicle.eps, H the scenario's)")
    p.add_argument("--model", default="averaged", choices=("averaged", "laplace", "exact"),
                   help="the model fitted: averaged, laplace or exact")
    p.add_argument("--plot", metavar="FILE.png", help="draw observed against fitted decay "
                   "(and the density history beside the 81-day F10.7)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--density-history", action="store_true",
                   help="also fit a smooth density factor in time (a spline of ln factor, mean "
                   "zero) and report it beside the 81-day mean F10.7")
    p.add_argument("--knots", type=_knots, metavar="N",
                   help="knots of the density history, evenly spaced over the observations "
                   "(>= 2; default one a year, at least 2)")
    p.add_argument("--smoothing", type=_nonnegative_float, metavar="LAMBDA",
                   help="weight of the roughness penalty LAMBDA * integral of s''(t)^2 dt, t in "
                   "years (>= 0; default: a prior of a solar cycle's roughness, "
                   "satdrag_jax.estimation.default_smoothing, 50 for 26 knots over 25 years)")
    _add_space_weather_option(p)
    p.set_defaults(func=_cmd_fit)
    p = sub.add_parser("reentry", help="predict when a real object re-enters, with a 5-95 %% window")
    p.add_argument("observations", metavar="OBS",
                   help="one object's history: TLE (.tle/.txt), CSV (epoch, e, hp_km) or OMM "
                   "(.csv, .xml, .json as catalogues export it)")
    p.add_argument("--as-of", metavar="DATE",
                   help="predict as one could have at this UTC date-time (ISO 8601): later sets "
                   "and space weather are not used (default: the last set's epoch)")
    _add_space_weather_option(p)
    p.add_argument("--n", type=_whole_number(20, "{value} members: the window needs at least 20"),
                   default=1000, help="ensemble members (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the ensemble (default 0)")
    p.add_argument("--before", action="append", metavar="DATE",
                   help="also give the probability of re-entry before this UTC date; repeatable")
    p.add_argument("--horizon-days", type=float, default=3650.0, metavar="DAYS",
                   help="a decay not over this long after the as-of date is reported as such "
                   "(default 3650)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw the observed decay, the ensemble fan and the date histogram")
    p.set_defaults(func=_cmd_reentry)
    p = sub.add_parser("space-weather", help="which space-weather file the lookup finds, and "
                       "how old it is; --download fetches CelesTrak's into the user cache")
    p.add_argument("--download", action="store_true",
                   help="fetch SW-All.csv into the user cache "
                   f"({space_weather_lookup.cache_path()})")
    p.add_argument("--url", default=None, metavar="URL",
                   help=f"where --download fetches from (default {space_weather_lookup.SPACE_WEATHER_URL})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_space_weather_option(p)
    p.set_defaults(func=_cmd_space_weather)
    return parser


def main(argv=None) -> int:
    """Run the ``satdrag`` command.

    Args:
        argv: the arguments (default ``sys.argv[1:]``).

    Returns:
        The exit status: 0 on success, 1 when ``run`` ends step_limit or invalid, ``attitude``
        not ok or ``fit`` not converged, 2 ([`EXIT_USAGE`][satdrag_jax.cli.EXIT_USAGE]) for bad input (a
        [`ScenarioError`][satdrag_jax.scenario.ScenarioError] or a
        [`SpaceWeatherError`][satdrag_jax.atmosphere.space_weather.SpaceWeatherError], printed as one line
        ``satdrag: error: ...``), 130 when interrupted. A usage error exits with status 2 from the parser.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        chosen = getattr(args, "space_weather", None)
        if chosen is not None and not os.path.isfile(os.path.expanduser(chosen)):
            raise ScenarioError(f"--space-weather {chosen!r}: no such file")
        # The choice holds for this command only (main may run many times in one process).
        with (space_weather_lookup.use_space_weather(chosen) if chosen is not None
              else contextlib.nullcontext()):
            return args.func(args)
    except (ScenarioError, SpaceWeatherError) as exc:
        print(f"satdrag: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("satdrag: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
