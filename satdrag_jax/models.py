"""The public entry points: run, run_batch and as_function, and the Result they return.

Four models answer the same scenario:

- ``"exact"``: the equations (1.5)-(1.8), (3.1) integrated revolution by revolution
  (:mod:`satdrag_jax.propagate`);
- ``"averaged"``: the first-approximation averaged system, its right-hand sides the exact
  ones averaged over a revolution by Gauss-Legendre quadrature (:mod:`.dynamics.averaged`),
  integrated on the slow time scale (:mod:`satdrag_jax.slow`): any eccentricity, density law,
  lift control and lateral force;
- ``"laplace"``: the paper's asymptotic averaged system (1.16)-(1.19), (2.2)-(2.4), (3.2)
  (:mod:`.dynamics.laplace`), valid for large ``lambda p``; :attr:`Result.in_validity` says
  whether the run stayed where it holds;
- ``"analytic"``: the closed forms (1.23)-(1.26), (2.7)-(2.8), (3.3) (:mod:`satdrag_jax.analytic`),
  for the scenarios they cover (a stop at ``stop.e``); others are refused with a message.

Every model maps (static config, float values keyed by scenario keys) to a :class:`Result`
inside one ``jax.jit``. Compiled functions are cached per static configuration, so changing
only parameter values never recompiles.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import propagate as _prop
from .constants import R_E_KM, tau_to_hours
from .params import Config, Params, build, split
from .scenario import EPS_FACTORS, SCHEMA, SIZE_KEYS, Scenario, ScenarioError, perigee_radius_km

MODELS = ("exact", "averaged", "laplace", "analytic")
#: Samples of the history of the averaged models when ``history=True`` (evenly spaced in time).
SLOW_HISTORY_SAMPLES = 400
RAD_TO_DEG = 180.0 / math.pi
STATUS_NAMES = _prop.STATUS_NAMES

RESULT_FIELDS = (
    "status", "revolutions", "t_hours", "e", "p_km", "rp_km", "drp_km", "hp_km", "sigma_deg",
    "i_deg", "node_deg", "omega_deg", "lambda_p_min", "in_validity",
)
HISTORY_FIELDS = ("t_hours", "p_km", "e", "sigma_deg", "i_deg", "node_deg", "omega_deg", "rp_km", "hp_km")


class Result(NamedTuple):
    """The outcome of one trajectory (or, from :func:`run_batch`, arrays of them).

    Attributes:
        status: 0 stopped (a stop condition reached), 1 reentered (perigee below the Earth's
            surface), 2 step_limit, 3 invalid (see :data:`STATUS_NAMES`).
        revolutions: turns of the in-plane longitude ``L = sigma + theta`` since the start,
            ``(L_end - L0) / (2 pi)`` ("exact"): the true-anomaly turns plus those of the line
            of apsides (small on an eccentric orbit, 6e-5 in paper-1's 530 revolutions;
            undefined at ``e = 0``); the mean count ``int dtau / T`` (1.11) for the averaged
            models; NaN for "analytic".
        t_hours: time at the end, hours.
        e: eccentricity at the end.
        p_km: focal parameter, km.
        rp_km: perigee radius (geocentric), km.
        drp_km: perigee radius change ``rp - rp0``, km (negative when the perigee falls).
        hp_km: perigee altitude above ``R_E``, km.
        sigma_deg: line of apsides (continuous, not wrapped), deg.
        i_deg: inclination, deg.
        node_deg: longitude of the ascending node, deg.
        omega_deg: argument of perigee from the node, deg.
        lambda_p_min: the smallest ``lambda p = e p r1 / H(r_pi)`` (nondimensional) at the
            start and the end of the run: the large parameter of the Laplace asymptotics
            (1.13)-(1.15).
        in_validity: whether the model was used inside its domain of validity: always true for
            "exact" and "averaged"; for "laplace" and "analytic", ``lambda_p_min >=`` the
            threshold of :data:`satdrag_jax.dynamics.laplace.VALID_LAMBDA_P_BY_CONTROL`
            (where the asymptotic rates are within 1e-2 of the numerical average).
        history: ``None``, or a dict of arrays (``HISTORY_FIELDS``): for "exact" sampled once
            per revolution, for the averaged models at evenly spaced times; unused rows are NaN.
            Units as in the field names (hours, km, deg).

    For an invalid trajectory (status 3) every numeric field but ``status`` is NaN and
    ``in_validity`` is false.
    """

    status: Any
    revolutions: Any
    t_hours: Any
    e: Any
    p_km: Any
    rp_km: Any
    drp_km: Any
    hp_km: Any
    sigma_deg: Any
    i_deg: Any
    node_deg: Any
    omega_deg: Any
    lambda_p_min: Any = float("nan")
    in_validity: Any = True
    history: Any = None

    @property
    def status_name(self):
        """Status as text (an array of strings for a batch)."""
        s = np.asarray(self.status)
        if s.ndim == 0:
            return STATUS_NAMES[int(s)]
        return np.vectorize(STATUS_NAMES.get)(s)

    def to_dict(self) -> dict:
        """Plain Python values (for JSON); the history is left out."""
        out = {}
        for name in RESULT_FIELDS:
            v = np.asarray(getattr(self, name))
            if v.ndim:
                out[name] = v.tolist()
            elif name == "status":
                out[name] = int(v)
            elif name == "in_validity":
                out[name] = bool(v)
            else:
                out[name] = float(v)
        out["status"] = self.status_name if np.ndim(self.status) == 0 else self.status_name.tolist()
        return out


def _lambda_p(y, prm: Params):
    """``lambda p = e p / h(r_pi)``: the large parameter of the Laplace asymptotics (1.13)."""
    from .dynamics.exact import TAU, P, eccentricity

    e = eccentricity(y)
    rp = y[P] / (1.0 + e)
    return e * y[P] / prm.atmosphere.at(y[TAU]).scale_height(rp)


def _history_dict(h, r1):
    """Rows ``tau, p, e, sigma, i, node, omega, rp`` (nondimensional) to named arrays."""
    return {
        "t_hours": tau_to_hours(h[:, 0], r1), "p_km": h[:, 1] * r1, "e": h[:, 2],
        "sigma_deg": h[:, 3] * RAD_TO_DEG, "i_deg": h[:, 4] * RAD_TO_DEG,
        "node_deg": h[:, 5] * RAD_TO_DEG, "omega_deg": h[:, 6] * RAD_TO_DEG,
        "rp_km": h[:, 7] * r1, "hp_km": h[:, 7] * r1 - R_E_KM,
    }


def _result(prm: Params, status, revolutions, tau, e, p, sigma, inc, node, omega, lambda_p_min,
            in_validity, history=None) -> Result:
    """A :class:`Result` in km, hours and degrees from nondimensional end values."""
    r1 = prm.r1_km
    rp_km = p / (1.0 + e) * r1
    rp0_km = prm.p0 / (1.0 + prm.e0) * r1
    # Every model: an end state that is not finite, or a negative time, is invalid whatever
    # the model's own status says (e.g. the closed forms at eps = 0 give t = inf).
    sane = jnp.isfinite(tau) & (tau >= 0.0) & jnp.isfinite(e) & jnp.isfinite(p) & jnp.isfinite(r1)
    status = jnp.where(sane, status, _prop.INVALID)
    ok = status != _prop.INVALID

    def masked(x):
        return jnp.where(ok, x, jnp.nan)

    return Result(
        status=status,
        revolutions=masked(revolutions),
        t_hours=masked(tau_to_hours(tau, r1)),
        e=masked(e),
        p_km=masked(p * r1),
        rp_km=masked(rp_km),
        drp_km=masked(rp_km - rp0_km),
        hp_km=masked(rp_km - R_E_KM),
        sigma_deg=masked(sigma * RAD_TO_DEG),
        i_deg=masked(inc * RAD_TO_DEG),
        node_deg=masked(node * RAD_TO_DEG),
        omega_deg=masked(omega * RAD_TO_DEG),
        lambda_p_min=masked(lambda_p_min),
        in_validity=ok & in_validity,
        history=history,
    )


def _initial_y(prm: Params):
    return _prop.initial_state(prm)[0]


def _final_to_result(final: _prop.Final, prm: Params) -> Result:
    from .dynamics.exact import DELTA, INC, NODE, TAU, P, eccentricity

    y = final.y
    history = None if final.history is None else _history_dict(final.history, prm.r1_km)
    lp = jnp.minimum(_lambda_p(_initial_y(prm), prm), _lambda_p(y, prm))
    # Turns of L, not of theta = L - sigma: on a nearly circular orbit (e below ~1e-5) the
    # osculating line of apsides wanders (by 4 turns in 16 revolutions at e0 = 0), and the
    # true-anomaly count with it; L, the integration variable, is defined at any e.
    return _result(
        prm, final.status, (final.L - _prop.initial_state(prm)[1]) / (2.0 * jnp.pi), y[TAU],
        eccentricity(y), y[P], final.sigma, y[INC], y[NODE], final.sigma + y[DELTA], lp,
        jnp.array(True), history,
    )


def _slow_to_result(final, prm: Params, config: Config, model: str) -> Result:
    from .dynamics.exact import DELTA, INC, NODE, TAU, P, eccentricity

    y = final.y
    lp = jnp.minimum(_lambda_p(_initial_y(prm), prm), _lambda_p(y, prm))
    if model == "averaged":
        inside = jnp.array(True)
    else:
        from .dynamics import laplace

        # With a non-isothermal atmosphere the asymptotics use the local scale height at
        # perigee: an approximation, never reported as inside the validity domain.
        inside = (lp >= laplace.VALID_LAMBDA_P_BY_CONTROL[config.control]) & (
            config.atmosphere == "exponential")
    history = None if final.samples is None else _history_dict(final.samples, prm.r1_km)
    return _result(
        prm, final.status, final.revolutions, y[TAU], eccentricity(y), y[P], final.sigma,
        y[INC], y[NODE], final.sigma + y[DELTA], lp, inside, history,
    )


def analytic_coverage(scenario: Scenario) -> str | None:
    """Why the closed forms do not cover a scenario, or ``None`` when they do.

    The closed forms (1.23)-(1.26), (2.7)-(2.8), (3.3) give the state at ``e = stop.e``
    starting at perigee, for ballistic flight, constant lift, the control (2.1) or a lateral
    force (not the control together with a lateral force); not for (2.9).

    Args:
        scenario: a loaded :class:`Scenario`.

    Returns:
        A one-line reason (the message :func:`run` raises as a :class:`ScenarioError`), or
        ``None``.
    """
    v = scenario.values
    if "stop.e" not in v:
        return ("model 'analytic': the closed forms give the state as a function of e; the "
                "scenario needs stop.e")
    for key in ("stop.days", "stop.perigee_altitude_km"):
        if key in v:
            return f"model 'analytic': {key} is not covered (the closed forms stop at stop.e only)"
    if v["vehicle.cx"] <= 0.0:
        return "model 'analytic': vehicle.cx must be positive (the closed forms use e as the variable)"
    if v["vehicle.control"] == "perigee-lower":
        return ("model 'analytic': no closed form for the perigee-lowering control (2.9); use "
                "'averaged' or 'exact'")
    if v["vehicle.control"] != "none" and v["vehicle.cn"] != 0.0:
        return "model 'analytic': the lift control together with a lateral force is not covered"
    if v["orbit.theta0_deg"] != 0.0:
        return "model 'analytic': the closed forms start at perigee (orbit.theta0_deg = 0)"
    return None


def _analytic(prm: Params, config: Config) -> Result:
    """The closed forms at ``e = stop.e`` (:func:`analytic_coverage` has accepted the scenario)."""
    from . import analytic as an
    from .dynamics import laplace

    e0, e = prm.e0, prm.e_stop
    rp0 = prm.p0 / (1.0 + e0)
    # The closed forms assume the isothermal atmosphere (1.3); with another density law they
    # use its local scale height at the initial perigee, and a law that changes in time is
    # taken at the start (approximations, flagged below).
    atmosphere = prm.atmosphere.at(jnp.zeros_like(prm.p0))
    h = atmosphere.scale_height(rp0)
    rho0 = atmosphere.density(rp0)
    first = config.analytic_order == 1
    if config.control == "perigee-raise":
        rp = an.perigee_radius_lift(e, e0, rp0, h, prm.cx, prm.c1)
        tau = an.duration_lift(e, e0, rp0, rho0, h, prm.eps, prm.cx, prm.c1)
        sigma = prm.sigma0  # (2.4)
    else:
        rp = an.perigee_radius(e, e0, rp0, h, first_order=first)
        tau = an.duration(e, e0, rp0, rho0, h, prm.eps, prm.cx, first_order=first)
        sigma = an.apsidal_angle(e, e0, prm.sigma0, rp0, h, prm.cx, prm.cy)  # (1.24)
    omega0 = prm.sigma0
    if config.lateral:  # (3.3)
        inc = an.lateral_inclination(e, e0, prm.i0, omega0, rp0, h, prm.cx, prm.cn)
        omega = an.lateral_argument_of_perigee(e, e0, prm.i0, omega0, rp0, h, prm.cx, prm.cn)
        node = an.lateral_node(e, e0, prm.i0, omega0, prm.node0, rp0, h, prm.cx, prm.cn)
        # Continuous omega near its start value; sigma, the in-plane apsidal angle, stays.
        omega = omega + 2.0 * jnp.pi * jnp.round((omega0 - omega) / (2.0 * jnp.pi))
    else:
        inc, node, omega = prm.i0, prm.node0, sigma
    p = rp * (1.0 + e)
    lp_start = e0 * prm.p0 / h
    lp_end = e * p / h
    lp = jnp.minimum(lp_start, lp_end)
    status = jnp.where(prm.valid, _prop.STOPPED, _prop.INVALID)
    status = jnp.where((status == _prop.STOPPED) & (rp <= prm.r_earth), _prop.REENTERED, status)
    inside = (lp >= laplace.VALID_LAMBDA_P_BY_CONTROL[config.control]) & (
        config.atmosphere == "exponential")
    return _result(prm, status, jnp.nan, tau, e, p, sigma, inc, node, omega, lp, inside)


def _solve(values: Mapping[str, Any], config: Config, model: str, history: int,
           sample_tau=None) -> Result:
    """Pure function: one trajectory of ``model`` from float values (traceable).

    ``history``: for "exact" the number of revolutions to record; for the averaged models the
    number of samples evenly spaced over ``[0, sample_tau]`` (``sample_tau`` then a scalar end
    time); or ``sample_tau`` an array of sample times (tau).
    """
    return _solve_built(build(values, config), config, model, history, sample_tau)


def _solve_built(prm: Params, config: Config, model: str, history: int, sample_tau=None) -> Result:
    """:func:`_solve` from built parameters (a caller may change them first: the fit wraps
    the atmosphere in a density factor in time)."""
    if model == "exact":
        return _final_to_result(_prop.propagate(prm, config, history=history), prm)
    if model in ("averaged", "laplace"):
        from . import slow

        if model == "averaged":
            rates = slow.averaged_rates(config, prm, config.quadrature_nodes)
        else:
            from .dynamics import laplace

            def rates(y):
                return laplace.rates(y, prm, config.control, config.lateral)
        ts = None
        if sample_tau is not None:
            ts = jnp.asarray(sample_tau)
            if history and ts.ndim == 0:
                ts = jnp.linspace(0.0, ts, history)
        final = slow.propagate(prm, config, rates, sample_tau=ts)
        return _slow_to_result(final, prm, config, model)
    if model == "analytic":
        return _analytic(prm, config)
    raise ScenarioError(f"model = {model!r}: must be one of " + ", ".join(repr(m) for m in MODELS))


def _check_model(model: str, scenario: Scenario | None = None) -> None:
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "satdrag_jax computes in float64 and will not silently fall back to float32: call "
            'jax.config.update("jax_enable_x64", True) before using it'
        )
    if model not in MODELS:
        raise ScenarioError(f"model = {model!r}: must be one of " + ", ".join(repr(m) for m in MODELS))
    if model == "analytic" and scenario is not None:
        why = analytic_coverage(scenario)
        if why is not None:
            raise ScenarioError(why)


@functools.lru_cache(maxsize=64)
def _jitted(config: Config, model: str, history: int) -> Callable:
    return jax.jit(lambda values: _solve(values, config, model, history))


@functools.lru_cache(maxsize=64)
def _jitted_sampled(config: Config, model: str, n: int) -> Callable:
    return jax.jit(lambda values, tau: _solve(values, config, model, n, tau))


@functools.lru_cache(maxsize=64)
def _jitted_batch(config: Config, model: str, batched: tuple[str, ...]) -> Callable:
    def one(values):
        return _solve(values, config, model, 0)

    def many(fixed, varying):
        return jax.vmap(lambda v: one({**fixed, **v}))(varying)

    return jax.jit(many)


def run(scenario: Scenario | str, model: str = "exact", history: bool | int = False) -> Result:
    """Integrate one scenario with one model.

    Args:
        scenario: a :class:`Scenario` or a built-in name / path (see ``load_scenario``).
        model: one of :data:`MODELS` (see the module docstring).
        history: ``True`` to record the state along the run, or a number of rows: for
            "exact" once per revolution (up to ``solver.max_revolutions``), for "averaged" and
            "laplace" at evenly spaced times (:data:`SLOW_HISTORY_SAMPLES` by default; the
            run is then solved twice, once for its end time). "analytic" has no history.

    Returns:
        :class:`Result` of NumPy scalars (hours, km, deg). A trajectory that leaves the
        admissible region (``e >= 1``, a non-finite state) ends with status 3 (invalid)
        rather than an error.

    Raises:
        ScenarioError: a scenario that does not load or validate, an unknown ``model``, or a
            scenario that "analytic" does not cover (:func:`analytic_coverage`).
        RuntimeError: if float64 is not enabled (``jax_enable_x64``).
    """
    from .constants import hours_to_tau
    from .scenario import load_scenario

    sc = load_scenario(scenario)
    _check_model(model, sc)
    config, values = split(sc)
    if history and model in ("averaged", "laplace"):
        n = max(SLOW_HISTORY_SAMPLES if history is True else int(history), 3)
        end = _jitted(config, model, 0)(values)
        tau_end = hours_to_tau(float(end.t_hours), values["atmosphere.r1_km"])
        if not np.isfinite(tau_end):
            return jax.tree_util.tree_map(np.asarray, end)
        # n - 1 samples evenly spaced before the end, then the end itself (the second solve's
        # stop may differ from the first by the solver tolerance, so it is not sampled).
        out = _jitted_sampled(config, model, n - 1)(values, tau_end * (1.0 - 1.0 / (n - 1)))
        out = jax.tree_util.tree_map(np.asarray, out)
        hist = {k: np.append(v, getattr(out, k)) for k, v in out.history.items()}
        return out._replace(history=hist)
    n_hist = 0
    if history and model == "exact":
        n_hist = config.max_revolutions if history is True else int(history)
    out = _jitted(config, model, n_hist)(values)
    return jax.tree_util.tree_map(np.asarray, out)


def _restructure(scenario: Scenario, keys: Sequence[str]) -> Scenario:
    """The scenario with exclusive key groups switched to the keys that will vary."""
    for key in keys:
        section, _, name = key.partition(".")
        if section not in SCHEMA or name not in SCHEMA[section]:
            known = ", ".join(f"{s}.{f}" for s in SCHEMA for f in SCHEMA[s] if SCHEMA[s][f].kind is float)
            raise ScenarioError(f"{key}: unknown key; allowed: {known}")
        if SCHEMA[section][name].kind is not float:
            raise ScenarioError(f"{key}: not a number; only numeric keys can vary")
    v = scenario.values
    for key in keys:
        if key in SIZE_KEYS and key not in v:
            rp = perigee_radius_km(v)
            derived = {"orbit.p0_km": rp * (1.0 + v["orbit.e0"]), "orbit.rp0_km": rp,
                       "orbit.hp0_km": rp - R_E_KM}[key]
            scenario = scenario.replace(**{key: derived})
            v = scenario.values
        if key in EPS_FACTORS and key not in v:
            missing = [k for k in EPS_FACTORS if k not in keys]
            if missing:
                raise ScenarioError(
                    f"{key}: the scenario gives vehicle.eps; to vary {key} give all of "
                    + ", ".join(EPS_FACTORS)
                )
    return scenario


def run_batch(scenario: Scenario | str, varying: Mapping[str, Any], model: str = "exact") -> Result:
    """Integrate a batch of variants of one scenario (``jax.vmap``; one compilation per shape).

    Args:
        scenario: the base scenario.
        varying: dotted keys mapped to 1-D arrays of equal length, e.g.
            ``{"atmosphere.H_km": np.linspace(15, 25, 1024)}``, each in the unit its name
            carries (``_km``, ``_deg``, ...; ``orbit.e0``, ``vehicle.eps``, ``vehicle.cx``
            nondimensional).
        model: see :func:`run`.

    Returns:
        :class:`Result` of NumPy arrays, one entry per member. A member with inadmissible
        values has status 3 (invalid) and NaN results; the others are unaffected.

    Raises:
        ScenarioError: as for :func:`run`; an unknown or non-numeric key; arrays that are not
            1-D or not of one length; varying one factor of ``vehicle.eps`` where the
            scenario gives ``vehicle.eps`` itself without all of its factors.
        RuntimeError: if float64 is not enabled.
    """
    from .scenario import load_scenario

    sc = load_scenario(scenario)
    _check_model(model, sc)
    keys = tuple(sorted(varying))
    sc = _restructure(sc, keys)
    config, values = split(sc)
    if "vehicle.cn" in keys:
        config = config._replace(lateral=True)
    arrays = {k: np.asarray(varying[k], dtype=np.float64) for k in keys}
    sizes = {a.shape for a in arrays.values()}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise ScenarioError("varying: every array must be 1-D and of the same length; got shapes "
                            + ", ".join(f"{k}={a.shape}" for k, a in arrays.items()))
    fixed = {k: x for k, x in values.items() if k not in arrays}
    out = _jitted_batch(config, model, keys)(fixed, arrays)
    return jax.tree_util.tree_map(np.asarray, out)


def _interpolate_history(history: dict, t_hours):
    """Per-revolution history resampled at ``t_hours`` (linear in time; NaN past the end)."""
    t = history["t_hours"]
    valid = jnp.isfinite(t)
    last = jnp.max(jnp.where(valid, t, -jnp.inf))
    t_fill = jnp.where(valid, t, jnp.inf)  # keeps the abscissae increasing
    tq = jnp.asarray(t_hours)
    out = {}
    for name, v in history.items():
        vi = jnp.interp(tq, t_fill, jnp.where(valid, v, 0.0))
        out[name] = jnp.where(tq <= last, vi, jnp.nan)
    out["t_hours"] = jnp.where(tq <= last, tq, jnp.nan)
    return out


def as_function(scenario: Scenario | str, params: Sequence[str] = ("atmosphere.H_km",),
                model: str = "exact", t_hours=None) -> Callable:
    """A pure function of a float64 vector of scenario values, returning a :class:`Result`.

    The function is jittable, vmappable and differentiable in forward and reverse mode. The
    stop event is differentiated by the implicit-function theorem, so ``d t_hours / d H_km``
    is the derivative of the lifetime, not of a fixed number of steps. Reverse mode is
    computed from the forward-mode Jacobian (the parameter vector is short), which is exact.

    Args:
        scenario: the base scenario.
        params: the dotted keys that make up the vector, in order; each entry of ``x`` is in
            the unit its key names (``atmosphere.H_km`` in km, ``vehicle.eps``
            nondimensional, ...).
        model: see :func:`run`.
        t_hours: optional 1-D array of times (hours from the start, increasing): the
            Result's ``history`` then holds the state at these times (NaN after the stop),
            differentiable like the rest. "exact" interpolates its once-per-revolution
            history linearly in time (the elements change little over one revolution);
            "analytic" has no time history.

    Returns:
        ``f(x) -> Result`` with ``x`` of shape ``(len(params),)``; ``f`` raises
        :class:`ScenarioError` for another shape. Inadmissible values of ``x`` give status 3
        (invalid) and NaN results, not an error.

    Raises:
        ScenarioError: as for :func:`run_batch`; a ``t_hours`` that is not a non-empty 1-D
            array of increasing times >= 0; ``t_hours`` with "analytic".
        RuntimeError: if float64 is not enabled.
    """
    from .constants import hours_to_tau
    from .scenario import load_scenario

    sc = _restructure(load_scenario(scenario), tuple(params))
    _check_model(model, sc)
    config, values = split(sc)
    keys = tuple(params)
    if "vehicle.cn" in keys:
        config = config._replace(lateral=True)
    fixed = {k: np.asarray(x) for k, x in values.items() if k not in keys}  # not jnp: no tracers
    if t_hours is not None:
        t_hours = np.asarray(t_hours, dtype=np.float64)
        if t_hours.ndim != 1 or t_hours.size == 0 or np.any(np.diff(t_hours) < 0) or t_hours[0] < 0:
            raise ScenarioError("t_hours: must be a non-empty 1-D array of increasing times >= 0")
        if model == "analytic":
            raise ScenarioError("model 'analytic': the closed forms give no time history; use "
                                "'averaged', 'laplace' or 'exact'")

    def raw(x):
        vals = {**fixed, **{k: x[j] for j, k in enumerate(keys)}}
        if t_hours is None:
            return _solve(vals, config, model, 0)
        tau = hours_to_tau(jnp.asarray(t_hours), vals["atmosphere.r1_km"])
        if model == "exact":
            out = _solve(vals, config, model, config.max_revolutions)
            return out._replace(history=_interpolate_history(out.history, t_hours))
        return _solve(vals, config, model, 0, tau)

    @jax.custom_jvp
    def f(x):
        return raw(x)

    @f.defjvp
    def f_jvp(primals, tangents):
        (x,), (t,) = primals, tangents
        shapes, treedef = jax.tree_util.tree_flatten(jax.eval_shape(raw, x))
        floating = [jnp.issubdtype(v.dtype, jnp.floating) for v in shapes]

        def split(xx):
            vals = jax.tree_util.tree_leaves(raw(xx))
            return ([v for v, fl in zip(vals, floating) if fl],
                    [v for v, fl in zip(vals, floating) if not fl])

        # The Jacobian column by column (a jvp per parameter, vmapped), with the primal solved
        # once alongside (it does not depend on the tangents): jacfwd after a separate
        # forward solve cost one solve more. The tangent is then linear in t by construction
        # (jac @ t), which is what lets reverse mode transpose it.
        def push(v):
            return jax.jvp(split, (x,), (v,), has_aux=True)

        eye = jnp.eye(x.shape[0], dtype=x.dtype)
        out_f, jac, out_other = jax.vmap(push, out_axes=(None, -1, None))(eye)
        out_f, jac, out_other = iter(out_f), iter(jac), iter(out_other)
        leaves, tangents_out = [], []
        for v, fl in zip(shapes, floating):
            if fl:
                leaves.append(next(out_f))
                tangents_out.append(next(jac) @ t)  # each jac: shape (..., n)
            else:
                leaves.append(next(out_other))
                tangents_out.append(jnp.zeros(v.shape, jax.dtypes.float0))
        return (jax.tree_util.tree_unflatten(treedef, leaves),
                jax.tree_util.tree_unflatten(treedef, tangents_out))

    def checked(x):
        x = jnp.asarray(x, dtype=jnp.float64)
        if x.shape != (len(keys),):
            raise ScenarioError(f"x: shape {x.shape}; must be ({len(keys)},) for params {keys}")
        return f(x)

    return checked
