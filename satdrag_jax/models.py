"""The public entry points: run, run_batch and as_function, and the Result they return.

Every model maps (static config, float values keyed by scenario keys) to a :class:`Result`
inside one ``jax.jit``. Compiled functions are cached per static configuration, so changing
only parameter values never recompiles.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import propagate as _prop
from .constants import R_E_KM, tau_to_hours
from .params import Config, Params, build, split
from .scenario import EPS_FACTORS, SCHEMA, SIZE_KEYS, Scenario, ScenarioError, perigee_radius_km

MODELS = ("exact",)
RAD_TO_DEG = 180.0 / math.pi
STATUS_NAMES = _prop.STATUS_NAMES

RESULT_FIELDS = (
    "status", "revolutions", "t_hours", "e", "p_km", "rp_km", "drp_km", "hp_km", "sigma_deg",
    "i_deg", "node_deg", "omega_deg",
)
HISTORY_FIELDS = ("t_hours", "p_km", "e", "sigma_deg", "i_deg", "node_deg", "omega_deg", "rp_km", "hp_km")


class Result(NamedTuple):
    """The outcome of one trajectory (or, from :func:`run_batch`, arrays of them).

    Attributes:
        status: 0 stopped (a stop condition reached), 1 reentered (perigee below the Earth's
            surface), 2 step_limit, 3 invalid (see :data:`STATUS_NAMES`).
        revolutions: true-anomaly turns since the start, ``(theta_end - theta0) / (2 pi)``.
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
        history: ``None``, or a dict of arrays (``HISTORY_FIELDS``) sampled once per
            revolution; unused rows are NaN.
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
            out[name] = v.tolist() if v.ndim else (int(v) if name == "status" else float(v))
        out["status"] = self.status_name if np.ndim(self.status) == 0 else self.status_name.tolist()
        return out


def _final_to_result(final: _prop.Final, prm: Params) -> Result:
    from .dynamics.exact import DELTA, INC, NODE, P, TAU, eccentricity

    y = final.y
    r1 = prm.r1_km
    e = eccentricity(y)
    rp_km = y[P] / (1.0 + e) * r1
    rp0_km = prm.p0 / (1.0 + prm.e0) * r1
    theta = final.L - final.sigma
    ok = final.status != _prop.INVALID
    nan = jnp.nan

    def masked(x):
        return jnp.where(ok, x, nan)

    history = None
    if final.history is not None:
        h = final.history
        history = {
            "t_hours": tau_to_hours(h[:, 0], r1), "p_km": h[:, 1] * r1, "e": h[:, 2],
            "sigma_deg": h[:, 3] * RAD_TO_DEG, "i_deg": h[:, 4] * RAD_TO_DEG,
            "node_deg": h[:, 5] * RAD_TO_DEG, "omega_deg": h[:, 6] * RAD_TO_DEG,
            "rp_km": h[:, 7] * r1, "hp_km": h[:, 7] * r1 - R_E_KM,
        }
    return Result(
        status=final.status,
        revolutions=masked((theta - prm.theta0) / (2.0 * jnp.pi)),
        t_hours=masked(tau_to_hours(y[TAU], r1)),
        e=masked(e),
        p_km=masked(y[P] * r1),
        rp_km=masked(rp_km),
        drp_km=masked(rp_km - rp0_km),
        hp_km=masked(rp_km - R_E_KM),
        sigma_deg=masked(final.sigma * RAD_TO_DEG),
        i_deg=masked(y[INC] * RAD_TO_DEG),
        node_deg=masked(y[NODE] * RAD_TO_DEG),
        omega_deg=masked((final.sigma + y[DELTA]) * RAD_TO_DEG),
        history=history,
    )


def _solve(values: Mapping[str, Any], config: Config, model: str, history: int) -> Result:
    """Pure function: one trajectory of ``model`` from float values (traceable)."""
    prm = build(values, config)
    if model == "exact":
        return _final_to_result(_prop.propagate(prm, config, history=history), prm)
    raise ScenarioError(f"model = {model!r}: must be one of " + ", ".join(repr(m) for m in MODELS))


def _check_model(model: str) -> None:
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "satdrag_jax computes in float64 and will not silently fall back to float32: call "
            'jax.config.update("jax_enable_x64", True) before using it'
        )
    if model not in MODELS:
        raise ScenarioError(f"model = {model!r}: must be one of " + ", ".join(repr(m) for m in MODELS))


@functools.lru_cache(maxsize=64)
def _jitted(config: Config, model: str, history: int) -> Callable:
    return jax.jit(lambda values: _solve(values, config, model, history))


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
        model: ``"exact"`` (eqs. 1.5-1.8, 3.1).
        history: ``True`` to sample the state once per revolution (up to
            ``solver.max_revolutions``), or the number of revolutions to keep.

    Returns:
        :class:`Result` of NumPy scalars.
    """
    from .scenario import load_scenario

    _check_model(model)
    sc = load_scenario(scenario)
    config, values = split(sc)
    n_hist = 0
    if history:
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
            ``{"atmosphere.H_km": np.linspace(15, 25, 1024)}``.
        model: see :func:`run`.

    Returns:
        :class:`Result` of NumPy arrays, one entry per member. A member with inadmissible
        values has status 3 (invalid) and NaN results; the others are unaffected.
    """
    from .scenario import load_scenario

    _check_model(model)
    sc = load_scenario(scenario)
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


def as_function(scenario: Scenario | str, params: Sequence[str] = ("atmosphere.H_km",),
                model: str = "exact") -> Callable:
    """A pure function of a float64 vector of scenario values, returning a :class:`Result`.

    The function is jittable, vmappable and differentiable in forward and reverse mode. The
    stop event is differentiated by the implicit-function theorem, so ``d t_hours / d H_km``
    is the derivative of the lifetime, not of a fixed number of steps. Reverse mode is
    computed from the forward-mode Jacobian (the parameter vector is short), which is exact.

    Args:
        scenario: the base scenario.
        params: the dotted keys that make up the vector, in order.
        model: see :func:`run`.

    Returns:
        ``f(x) -> Result`` with ``x`` of shape ``(len(params),)``.
    """
    from .scenario import load_scenario

    _check_model(model)
    sc = _restructure(load_scenario(scenario), tuple(params))
    config, values = split(sc)
    keys = tuple(params)
    if "vehicle.cn" in keys:
        config = config._replace(lateral=True)
    fixed = {k: jnp.asarray(x) for k, x in values.items() if k not in keys}

    def raw(x):
        return _solve({**fixed, **{k: x[j] for j, k in enumerate(keys)}}, config, model, 0)

    @jax.custom_jvp
    def f(x):
        return raw(x)

    @f.defjvp
    def f_jvp(primals, tangents):
        (x,), (t,) = primals, tangents
        out = raw(x)
        jac = jax.jacfwd(raw)(x)  # every leaf: shape (..., n)
        tangent_out = jax.tree_util.tree_map(
            lambda j, o: (j @ t if jnp.issubdtype(o.dtype, jnp.floating) else jnp.zeros(o.shape, jax.dtypes.float0)),
            jac, out,
        )
        return out, tangent_out

    def checked(x):
        x = jnp.asarray(x, dtype=jnp.float64)
        if x.shape != (len(keys),):
            raise ScenarioError(f"x: shape {x.shape}; must be ({len(keys)},) for params {keys}")
        return f(x)

    return checked
