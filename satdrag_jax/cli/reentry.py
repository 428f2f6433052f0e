"""``satdrag reentry``: when a real object re-enters, with its 5-95 % window."""

from __future__ import annotations

import sys

from ..atmosphere.space_weather import SpaceWeatherError
from ..estimation.observations import ObservationError
from ..schema import ScenarioError
from . import common
from .common import (
    add_space_weather_option,
    check_plot,
    json_line,
    setup_jax,
    whole_number,
    write_plot,
)


def _cmd_reentry(args):
    from ..reentry import ReentryError, predict_reentry

    check_plot(args.plot)
    common.host_devices()  # the fit's batch and the ensemble split over the cores
    setup_jax()
    tell = (lambda msg: print(f"satdrag reentry: {msg}", file=sys.stderr, flush=True)) \
        if sys.stderr.isatty() else None
    try:
        pred = predict_reentry(args.observations, as_of=args.as_of,
                               space_weather=args.space_weather, n=args.n, seed=args.seed,
                               before=args.before or (), horizon_days=args.horizon_days,
                               plot_data=args.plot is not None, progress=tell,
                               density_correction=args.density_correction,
                               decay_at=args.decay_at or ())
    except (ReentryError, ObservationError, SpaceWeatherError) as exc:
        raise ScenarioError(str(exc)) from None
    if args.plot is not None and pred.status == "predicted":
        from ..plotting.reentry import plot_reentry

        write_plot(lambda path: plot_reentry(pred, path), args.plot)
    rep = pred.to_dict()
    if args.json:
        print(json_line(rep))
    else:
        print(reentry_summary(rep, args.plot if pred.status == "predicted" else None))
    return 0 if pred.status == "predicted" else 1

def reentry_summary(rep: dict, plot: str | None = None) -> str:
    """``satdrag reentry``'s text: the JSON form of a prediction
    ([`ReentryPrediction.to_dict`][satdrag_jax.reentry.predict.ReentryPrediction.to_dict]) one
    line a field, the plot file where one was drawn."""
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
        for when, q in rep.get("decay_at", {}).items():
            a, hp = q["a_km"], q["hp_km"]
            lines.append(f"  on {when}   mean a {a['p50']:.2f} km (5-95 %: {a['p5']:.2f} to "
                         f"{a['p95']:.2f}), perigee {hp['p50']:.1f} km")
    if rep["message"]:
        label = "stale sets" if rep.get("stale_days") else "why"
        lines.append(f"  {label:<24s} {rep['message']}")
    if used["count"]:
        lines.append(f"  sets fitted              {used['count']}, {used['first_utc']} to "
                     f"{used['last_utc']}: {_which_sets(used['count'], fit)}")
    if fit:
        lines.append(f"  ballistic coefficient    {fit['ballistic_coefficient_m2_kg']:.4g} m^2/kg "
                     f"(Cd A / m), fitting the sets' mean semi-major axis to "
                     f"{fit['rms_m']:.0f} m rms")
        lines.append(f"  space weather            {fit['space_weather']}")
    m = rep["manoeuvres_utc"]
    lines.append(f"  manoeuvres found         {len(m)}" + (f", last {m[-1]}" if m else ""))
    lines.append(f"  members                  {rep['n']}")
    if plot:
        lines.append(f"  plot                     {plot}")
    lines.append(f"  wall                     {rep['wall_s']:.1f} s")
    return "\n".join(lines)


def _which_sets(count: int, fit: dict) -> str:
    """Which sets the final fit took, and why its span can be longer than its window: a
    window up to the last set that holds fewer than a fit needs gives way to the last sets."""
    window, inside = fit["window_days"], fit["sets_in_window"]
    if count > inside:
        why = (f"the last {count} sets, as the {window:.1f}-day window up to the last set "
               f"holds {inside} and a fit needs {count}")
    else:
        why = f"every set of the {window:.1f}-day window up to the last set"
    if fit["sets"] < count:
        why += f" (thinned evenly to {fit['sets']})"
    return why


def register(sub):
    """Add ``reentry`` to the sub-command parsers ``sub``."""
    p = sub.add_parser("reentry", help="predict when a real object re-enters, with a 5-95 %% window")
    p.add_argument("observations", metavar="OBS",
                   help="one object's history: TLE (.tle/.txt), CSV (epoch, e, hp_km) or OMM "
                   "(.csv, .xml, .json as catalogues export it)")
    p.add_argument("--as-of", metavar="DATE",
                   help="predict as one could have at this UTC date-time (ISO 8601): later sets "
                   "and space weather are not used (default: the last set's epoch)")
    add_space_weather_option(p)
    p.add_argument("--n", type=whole_number(20, "{value} members: the window needs at least 20"),
                   default=1000, help="ensemble members (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the ensemble (default 0)")
    p.add_argument("--before", action="append", metavar="DATE",
                   help="also give the probability of re-entry before this UTC date; repeatable")
    p.add_argument("--decay-at", action="append", metavar="DATE",
                   help="also give the ensemble's mean semi-major axis and perigee height "
                   "(5/50/95 %%) at this UTC date; repeatable")
    p.add_argument("--density-correction", metavar="FILE.nc", default=None,
                   help="multiply NRLMSIS by this density correction (satdrag density --out) "
                   "in the fits and the ensemble")
    p.add_argument("--horizon-days", type=float, default=3650.0, metavar="DAYS",
                   help="a decay not over this long after the as-of date is reported as such "
                   "(default 3650)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw the observed decay, the ensemble fan and the date histogram")
    p.set_defaults(func=_cmd_reentry)
