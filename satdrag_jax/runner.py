"""The runner: run, run_batch and as_function, over one preparation of the scenario.

Four models answer the same scenario:

- ``"exact"``: the equations (1.5)-(1.8), (3.1) integrated revolution by revolution
  ([`satdrag_jax.propagators.exact`][satdrag_jax.propagators.exact]);
- ``"averaged"``: the first-approximation averaged system, its right-hand sides the exact
  ones averaged over a revolution by Gauss-Legendre quadrature ([`satdrag_jax.dynamics.averaged`][satdrag_jax.dynamics.averaged]),
  integrated on the slow time scale ([`satdrag_jax.propagators.averaged`][satdrag_jax.propagators.averaged]): any eccentricity, density law,
  lift control and lateral force;
- ``"laplace"``: the paper's asymptotic averaged system (1.16)-(1.19), (2.2)-(2.4), (3.2)
  ([`satdrag_jax.dynamics.laplace`][satdrag_jax.dynamics.laplace]), valid for large ``lambda p``; [`Result.in_validity`][satdrag_jax.results.Result.in_validity] says
  whether the run stayed where it holds;
- ``"analytic"``: the closed forms (1.23)-(1.26), (2.7)-(2.8), (3.3) ([`satdrag_jax.propagators.analytic`][satdrag_jax.propagators.analytic]),
  for the scenarios they cover (a stop at ``stop.e``); others are refused with a message.

Every model maps (static config, float values keyed by scenario keys) to a [`Result`][satdrag_jax.results.Result]
inside one ``jax.jit``. Compiled functions are cached per static configuration, so changing
only parameter values never recompiles.

One pipeline serves every entry point, the studies and the fits: [`prepare`][satdrag_jax.runner.prepare] loads and
checks the scenario for a set of keys that will vary and splits it into the static
configuration and the fixed values; [`solve`][satdrag_jax.runner.solve] maps the values to a [`Result`][satdrag_jax.results.Result]
(traceable); [`batch_function`][satdrag_jax.runner.batch_function] is its jitted ``vmap``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .atmosphere.laws import effective_radius
from .constants import R_E_KM, hours_to_tau
from .dynamics import laplace
from .params import Config, Params, build, split
from .propagators import analytic as an
from .propagators import averaged as slow
from .propagators.exact import propagate
from .results import (
    SLOW_HISTORY_SAMPLES,
    Result,
    from_averaged,
    from_elements,
    from_exact,
    interpolate_history,
)
from .scenario import Scenario, load_scenario, perigee_radius_km, users_value
from .schema import (
    ALTERNATIVE_KEYS,
    BC_KEY,
    DERIVED_KEYS,
    EPS_FACTORS,
    SCHEMA,
    SIZE_KEYS,
    ScenarioError,
)
from .status import INVALID, REENTERED, STOPPED

MODELS = ("exact", "averaged", "laplace", "analytic")
"""The models every entry point accepts (see the module docstring)."""


def analytic_coverage(scenario: Scenario) -> str | None:
    """Why the closed forms do not cover a scenario, or ``None`` when they do.

    The closed forms (1.23)-(1.26), (2.7)-(2.8), (3.3) give the state at ``e = stop.e``
    starting at perigee, for ballistic flight, constant lift, the control (2.1) or a lateral
    force (not the control together with a lateral force); not for (2.9).

    Args:
        scenario: a loaded [`Scenario`][satdrag_jax.scenario.Scenario].

    Returns:
        A one-line reason (the message [`run`][satdrag_jax.runner.run] raises as a [`ScenarioError`][satdrag_jax.schema.ScenarioError]), or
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
    """The closed forms at ``e = stop.e`` ([`analytic_coverage`][satdrag_jax.runner.analytic_coverage] has accepted the scenario)."""
    e0, e = prm.e0, prm.e_stop
    rp0 = prm.p0 / (1.0 + e0)
    # The closed forms assume the isothermal atmosphere (1.3); with another density law they
    # use its local scale height at the initial perigee, and a law that changes in time is
    # taken at the start (approximations, flagged below).
    atmosphere = prm.atmosphere.at(jnp.zeros_like(prm.p0))
    # A geodetic law (NRLMSIS) is read at the initial perigee's latitude.
    rp_law = effective_radius(atmosphere, rp0, jnp.sin(prm.i0) * jnp.sin(prm.sigma0))
    h = atmosphere.scale_height(rp_law)
    rho0 = atmosphere.density(rp_law)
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
    status = jnp.where(prm.valid, STOPPED, INVALID)
    status = jnp.where((status == STOPPED) & (rp <= prm.r_earth), REENTERED, status)
    inside = (lp >= laplace.VALID_LAMBDA_P_BY_CONTROL[config.control]) & (
        config.atmosphere == "exponential")
    return from_elements(prm, status, jnp.nan, tau, e, p, sigma, inc, node, omega, lp, inside)


def solve(values: Mapping[str, Any], config: Config, model: str, history: int,
           sample_tau=None) -> Result:
    """Pure function: one trajectory of ``model`` from float values (traceable).

    ``history``: for "exact" the number of revolutions to record; for the averaged models the
    number of samples evenly spaced over ``[0, sample_tau]`` (``sample_tau`` then a scalar end
    time); or ``sample_tau`` an array of sample times (tau).
    """
    return solve_params(build(values, config), config, model, history, sample_tau)


def solve_params(prm: Params, config: Config, model: str, history: int, sample_tau=None,
                 grid_tau=None) -> Result:
    """[`solve`][satdrag_jax.runner.solve] from built parameters (a caller may change them first: the fit wraps
    the atmosphere in a density factor in time).

    ``grid_tau``: for the averaged models, the fixed step ends a fit's cost is evaluated on
    ([`propagate`][satdrag_jax.propagators.averaged.propagate]); ``None`` for adaptive steps.
    """
    if grid_tau is not None and model not in ("averaged", "laplace"):
        raise ValueError(f"model = {model!r}: a fixed step grid is for the averaged models")
    if model == "exact":
        return from_exact(propagate(prm, config, history=history), prm)
    if model in ("averaged", "laplace"):
        rates = slow_rates(prm, config, model)
        ts = None
        if sample_tau is not None:
            ts = jnp.asarray(sample_tau)
            if history and ts.ndim == 0:
                ts = jnp.linspace(0.0, ts, history)
        final = slow.propagate(prm, config, rates, sample_tau=ts, grid_tau=grid_tau)
        return from_averaged(final, prm, config, model)
    if model == "analytic":
        return _analytic(prm, config)
    raise ScenarioError(f"model = {model!r}: must be one of " + ", ".join(repr(m) for m in MODELS))


def slow_rates(prm: Params, config: Config, model: str) -> Callable:
    """``f(y) -> dy/dtau`` of an averaged model: "averaged" (the exact right-hand sides
    averaged by quadrature) or "laplace" (the asymptotic system)."""
    if model == "averaged":
        return slow.averaged_rates(config, prm, config.quadrature_nodes)

    def rates(y):
        return laplace.rates(y, prm, config.control, config.lateral)

    return rates


def check_model(model: str, scenario: Scenario | None = None) -> None:
    """Refuse an unknown model, a scenario the closed forms do not cover, or float32.

    Raises:
        ScenarioError: ``model`` not in [`MODELS`][satdrag_jax.runner.MODELS]; "analytic" on a scenario that
            [`analytic_coverage`][satdrag_jax.runner.analytic_coverage] refuses.
        RuntimeError: if float64 is not enabled (``jax_enable_x64``).
    """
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
    return jax.jit(lambda values: solve(values, config, model, history))


@functools.lru_cache(maxsize=64)
def _jitted_sampled(config: Config, model: str, n: int) -> Callable:
    return jax.jit(lambda values, tau: solve(values, config, model, n, tau))


@functools.lru_cache(maxsize=64)
def batch_function(config: Config, model: str, batched: tuple[str, ...]) -> Callable:
    """Jitted ``f(fixed, varying) -> Result``: [`solve`][satdrag_jax.runner.solve] vmapped over the arrays of
    ``varying`` (keys ``batched``), ``fixed`` shared. Cached per static choice."""

    def one(values):
        return solve(values, config, model, 0)

    def many(fixed, varying):
        return jax.vmap(lambda v: one({**fixed, **v}))(varying)

    return jax.jit(many)


def run(scenario: Scenario | str, model: str = "exact", history: bool | int = False) -> Result:
    """Integrate one scenario with one model.

    Args:
        scenario: a [`Scenario`][satdrag_jax.scenario.Scenario] or a built-in name / path (see ``load_scenario``).
        model: one of [`MODELS`][satdrag_jax.runner.MODELS] (see the module docstring).
        history: ``True`` to record the state along the run, or a number of rows: for
            "exact" once per revolution (up to ``solver.max_revolutions``), for "averaged" and
            "laplace" at evenly spaced times ([`SLOW_HISTORY_SAMPLES`][satdrag_jax.results.SLOW_HISTORY_SAMPLES] by default; the
            run is then solved twice, once for its end time). "analytic" has no history.

    Returns:
        [`Result`][satdrag_jax.results.Result] of NumPy scalars (hours, km, deg). A trajectory that leaves the
        admissible region (``e >= 1``, a non-finite state) ends with status 3 (invalid)
        rather than an error.

    Raises:
        ScenarioError: a scenario that does not load or validate, an unknown ``model``, or a
            scenario that "analytic" does not cover ([`analytic_coverage`][satdrag_jax.runner.analytic_coverage]).
        RuntimeError: if float64 is not enabled (``jax_enable_x64``).
    """
    prepared = prepare(scenario, (), model)
    config, values = prepared.config, prepared.fixed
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


def restructure(scenario: Scenario, keys: Sequence[str]) -> Scenario:
    """The scenario with its exclusive key groups switched to the keys that will vary.

    A scenario gives its orbit's size by one of [`SIZE_KEYS`][satdrag_jax.schema.SIZE_KEYS] and
    its density level by ``vehicle.eps`` or by its factors; to vary another key of a group,
    that key is set from the others first. A key in the users' terms
    ([`ALTERNATIVE_KEYS`][satdrag_jax.schema.ALTERNATIVE_KEYS]) varies by its own name in
    place of the key it gives ([`stored_values`][satdrag_jax.params.stored_values]): ``vehicle.cd``
    as ``vehicle.cx``, ``orbit.ha0_km`` as ``orbit.e0`` with the perigee held (a scenario
    that gives ``orbit.p0_km`` is given by ``orbit.rp0_km`` instead).

    Raises:
        ScenarioError: an unknown or non-numeric key; a factor of ``vehicle.eps`` where the
            scenario gives ``vehicle.eps`` itself and not all of its factors vary; a key in the
            users' terms varied with the key it gives, or the drag coefficient where
            ``vehicle.bc_kg_m2`` holds it.
    """
    for key in keys:
        section, _, name = key.partition(".")
        if section not in SCHEMA or name not in SCHEMA[section]:
            known = ", ".join(f"{s}.{f}" for s in SCHEMA for f in SCHEMA[s] if SCHEMA[s][f].kind is float)
            raise ScenarioError(f"{key}: unknown key; allowed: {known}")
        if SCHEMA[section][name].kind is not float:
            raise ScenarioError(f"{key}: not a number; only numeric keys can vary")
    _check_users_terms(scenario, keys)
    v = scenario.values
    if "orbit.ha0_km" in keys and "orbit.p0_km" in v:
        # p0 = rp (1 + e0) moves with the apogee: the perigee is what the apogee is read with
        scenario = scenario.replace(**{"orbit.rp0_km": perigee_radius_km(v)})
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
                given = "vehicle.bc_kg_m2" if "vehicle.bc_kg_m2" in v else "vehicle.eps"
                # NRLMSIS gives the density itself; the other laws need it at r1.
                factors = ("vehicle.area_m2", "vehicle.mass_kg")
                if v.get("atmosphere.model") != "msis":
                    factors = ("vehicle.rho1_kg_m3", *factors)
                raise ScenarioError(
                    f"{key}: the scenario gives {given}, not the vehicle's area and mass; to "
                    f"vary {key} write the vehicle as vehicle.cd, " + ", ".join(factors)
                    + (f" (or vary {given} itself)" if given == "vehicle.bc_kg_m2" else "")
                )
    return scenario


def _check_users_terms(scenario: Scenario, keys: Sequence[str]) -> None:
    """Refuse a key in the users' terms varied together with the key it gives (or, for the
    apogee, with ``orbit.p0_km``), and the drag coefficient of a scenario that gives the
    ballistic coefficient, which holds it."""
    for key in keys:
        if key in ("vehicle.cx", "vehicle.cd") and BC_KEY in scenario.values:
            raise ScenarioError(f"{key}: the scenario gives {BC_KEY}, B = m/(Cd S), which holds "
                                f"the drag coefficient; vary {BC_KEY}")
        if key not in ALTERNATIVE_KEYS:
            continue
        clash = [k for k in (*DERIVED_KEYS[key], *(("orbit.p0_km",) if key == "orbit.ha0_km" else ()))
                 if k in keys]
        if clash:
            what = ("the apogee gives e0 with the perigee (vary orbit.hp0_km or orbit.rp0_km "
                    "beside it)" if key == "orbit.ha0_km" else "both are the drag coefficient")
            raise ScenarioError(f"{key} and {clash[0]}: both vary; vary one of them ({what})")


class Prepared(NamedTuple):
    """A scenario made ready to be solved with some of its keys varying.

    Attributes:
        scenario: the loaded scenario, its key groups switched to the varying keys
            ([`restructure`][satdrag_jax.runner.restructure]).
        config: the static configuration (one compilation each); the lateral force is
            switched on when ``vehicle.cn`` varies.
        keys: the varying keys, in the caller's order.
        fixed: the float values of every other key, in the scenario's units (without the
            keys that a varying key in the users' terms gives: ``vehicle.cx`` beside a varying
            ``vehicle.cd``, ``orbit.e0`` beside ``orbit.ha0_km``).
        base: the scenario's own values of ``keys`` (a key in the users' terms as written, or
            from the key it gives: [`users_value`][satdrag_jax.scenario.users_value]).
    """

    scenario: Scenario
    config: Config
    keys: tuple[str, ...]
    fixed: dict[str, Any]
    base: dict[str, Any]


def prepare(scenario: Scenario | str, keys: Sequence[str] = (), model: str = "exact") -> Prepared:
    """Load and check a scenario for varying ``keys`` with ``model``: the one preparation
    behind [`run`][satdrag_jax.runner.run], [`run_batch`][satdrag_jax.runner.run_batch], [`as_function`][satdrag_jax.runner.as_function], the studies and the fits.

    Args:
        scenario: a [`Scenario`][satdrag_jax.scenario.Scenario], a built-in name or a path.
        keys: dotted numeric keys that will vary (none for a single run).
        model: one of [`MODELS`][satdrag_jax.runner.MODELS].

    Returns:
        A [`Prepared`][satdrag_jax.runner.Prepared].

    Raises:
        ScenarioError: as for [`load_scenario`][satdrag_jax.scenario.load_scenario], [`check_model`][satdrag_jax.runner.check_model] and
            [`restructure`][satdrag_jax.runner.restructure].
        RuntimeError: if float64 is not enabled.
    """
    keys = tuple(keys)
    sc = load_scenario(scenario)
    check_model(model, sc)
    sc = restructure(sc, keys)
    config, values = split(sc)
    if "vehicle.cn" in keys:
        config = config._replace(lateral=True)
    given = {d for k in keys for d in DERIVED_KEYS.get(k, ())}  # by a varying key
    fixed = {k: x for k, x in values.items() if k not in keys and k not in given}
    base = {k: users_value(sc, k) if k in ALTERNATIVE_KEYS else values[k]
            for k in keys if k in values or k in ALTERNATIVE_KEYS}
    return Prepared(sc, config, keys, fixed, base)


def run_batch(scenario: Scenario | str, varying: Mapping[str, Any], model: str = "exact") -> Result:
    """Integrate a batch of variants of one scenario (``jax.vmap``; one compilation per shape).

    Args:
        scenario: the base scenario.
        varying: dotted keys mapped to 1-D arrays of equal length, e.g.
            ``{"atmosphere.H_km": np.linspace(15, 25, 1024)}``, each in the unit its name
            carries (``_km``, ``_deg``, ...; ``orbit.e0``, ``vehicle.eps``, ``vehicle.cx``
            nondimensional).
        model: see [`run`][satdrag_jax.runner.run].

    Returns:
        [`Result`][satdrag_jax.results.Result] of NumPy arrays, one entry per member. A member with inadmissible
        values has status 3 (invalid) and NaN results; the others are unaffected.

    Raises:
        ScenarioError: as for [`run`][satdrag_jax.runner.run]; an unknown or non-numeric key; arrays that are not
            1-D or not of one length; varying one factor of ``vehicle.eps`` where the
            scenario gives ``vehicle.eps`` itself without all of its factors.
        RuntimeError: if float64 is not enabled.
    """
    prepared = prepare(scenario, tuple(sorted(varying)), model)
    keys = prepared.keys
    arrays = {k: np.asarray(varying[k], dtype=np.float64) for k in keys}
    sizes = {a.shape for a in arrays.values()}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise ScenarioError("varying: every array must be 1-D and of the same length; got shapes "
                            + ", ".join(f"{k}={a.shape}" for k, a in arrays.items()))
    out = batch_function(prepared.config, model, keys)(prepared.fixed, arrays)
    return jax.tree_util.tree_map(np.asarray, out)


def as_function(scenario: Scenario | str, params: Sequence[str] = ("atmosphere.H_km",),
                model: str = "exact", t_hours=None) -> Callable:
    """A pure function of a float64 vector of scenario values, returning a [`Result`][satdrag_jax.results.Result].

    The function is jittable, vmappable and differentiable in forward and reverse mode. The
    stop event is differentiated by the implicit-function theorem, so ``d t_hours / d H_km``
    is the derivative of the lifetime, not of a fixed number of steps. Reverse mode is
    computed from the forward-mode Jacobian (the parameter vector is short), which is exact.

    Args:
        scenario: the base scenario.
        params: the dotted keys that make up the vector, in order; each entry of ``x`` is in
            the unit its key names (``atmosphere.H_km`` in km, ``vehicle.eps``
            nondimensional, ...).
        model: see [`run`][satdrag_jax.runner.run].
        t_hours: optional 1-D array of times (hours from the start, increasing): the
            Result's ``history`` then holds the state at these times (NaN after the stop),
            differentiable like the rest. "exact" interpolates its once-per-revolution
            history linearly in time (the elements change little over one revolution);
            "analytic" has no time history.

    Returns:
        ``f(x) -> Result`` with ``x`` of shape ``(len(params),)``; ``f`` raises
        [`ScenarioError`][satdrag_jax.schema.ScenarioError] for another shape. Inadmissible values of ``x`` give status 3
        (invalid) and NaN results, not an error.

    Raises:
        ScenarioError: as for [`run_batch`][satdrag_jax.runner.run_batch]; a ``t_hours`` that is not a non-empty 1-D
            array of increasing times >= 0; ``t_hours`` with "analytic".
        RuntimeError: if float64 is not enabled.
    """
    prepared = prepare(scenario, params, model)
    config, keys = prepared.config, prepared.keys
    fixed = {k: np.asarray(x) for k, x in prepared.fixed.items()}  # not jnp: no tracers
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
            return solve(vals, config, model, 0)
        tau = hours_to_tau(jnp.asarray(t_hours), vals["atmosphere.r1_km"])
        if model == "exact":
            out = solve(vals, config, model, config.max_revolutions)
            return out._replace(history=interpolate_history(out.history, t_hours))
        return solve(vals, config, model, 0, tau)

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
