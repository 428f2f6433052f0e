"""The model a fit compares with the observations: its residual, its curves, the weights.

The model (a scenario's, started at the first observation) is sampled at the observation
times inside one jit, traced in every value and in the times, so one compilation serves
every data set of the same length ([`model_at`][satdrag_jax.estimation.model.model_at]). [`residual_function`][satdrag_jax.estimation.model.residual_function] is the
weighted residual of [`fit`][satdrag_jax.estimation.decay.fit], its Jacobian taken in one
jitted forward-mode pass; [`curve_function`][satdrag_jax.estimation.model.curve_function] is the primal model for plotting and
prediction; [`observation_weights`][satdrag_jax.estimation.model.observation_weights] gives each observation the time it stands for.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import runner
from ..atmosphere.laws import FactorHistory
from ..constants import hours_to_tau
from ..params import build
from ..results import interpolate_history
from ..scenario import SCHEMA
from .least_squares import value_and_jacfwd

OBSERVED = ("e", "hp_km")
"""The observed quantities the misfit compares, as named in [`Observations`][satdrag_jax.estimation.observations.Observations].

"""


EPOCH_WEIGHTS = ("span", "equal")
"""Per-epoch weightings offered by [`fit`][satdrag_jax.estimation.decay.fit] (see its docstring)."""


CURVE_POINTS = 200
"""Fewest points of the fitted and predicted curves returned for plotting; they have as many
as there are observations where that is more (one compiled model then serves the curves
and any evaluation at the observation times).
"""


def positive_key(key: str) -> bool:
    """Whether the schema forbids negative values of ``key`` (then it is fitted in logs)."""
    section, _, name = key.partition(".")
    field = SCHEMA.get(section, {}).get(name)
    return field is not None and field.check is not None and field.check(-1.0) is not None


def to_value(x, value0, is_log):
    """Fit variables to values: ``value0 exp(x)`` (log keys) or ``value0 + |value0| x``."""
    span = jnp.where(value0 != 0.0, jnp.abs(value0), 1.0)
    return jnp.where(is_log, value0 * jnp.exp(x), value0 + span * x)


def observation_weights(t_days: np.ndarray, how: str) -> np.ndarray:
    """Per-epoch weights, mean 1: equal, or the time each observation stands for."""
    n = t_days.shape[0]
    if how == "equal" or n < 2 or t_days[-1] <= 0.0:
        return np.ones(n)
    gaps = np.diff(t_days)
    span = 0.5 * (np.concatenate([[0.0], gaps]) + np.concatenate([gaps, [0.0]]))
    return span * (n / np.sum(span))


def model_at(values, config, model, t_hours, factor=None):
    """A [`Result`][satdrag_jax.results.Result] with ``e``, ``hp_km`` sampled at ``t_hours``.

    Traced in every value and in the times (unlike [`as_function`][satdrag_jax.runner.as_function],
    which bakes them in), so one compilation serves every data set of the same length and
    every start; differentiated in forward mode directly (the stop event by the implicit-
    function theorem, inside the integrator). ``factor``: ``None``, or a density factor in
    time ``(ln_factor (K,), t0_hours, dt_hours)`` multiplying the scenario's atmosphere
    ([`FactorHistory`][satdrag_jax.atmosphere.laws.FactorHistory], knots ``t0 + k dt`` in hours from the
    start of the run).
    """
    prm = build(values, config)
    r1 = values["atmosphere.r1_km"]
    if factor is not None:
        ln_factor, t0_h, dt_h = factor
        prm = prm._replace(atmosphere=FactorHistory(prm.atmosphere, ln_factor, hours_to_tau(t0_h, r1),
                                                    hours_to_tau(dt_h, r1)))
    if model == "exact":
        out = runner.solve_params(prm, config, model, config.max_revolutions)
        return out._replace(history=interpolate_history(out.history, t_hours))
    return runner.solve_params(prm, config, model, 0, hours_to_tau(t_hours, r1))


def sampled_elements(out):
    """Model ``e`` and ``hp_km`` at the sample times; after the stop, the final state."""
    h = out.history
    return (jnp.where(jnp.isnan(h["e"]), out.e, h["e"]),
            jnp.where(jnp.isnan(h["hp_km"]), out.hp_km, h["hp_km"]))


@functools.lru_cache(maxsize=16)
def residual_function(config, model: str, keys: tuple[str, ...], knots: int = 0) -> Callable:
    """The weighted residual of [`fit`][satdrag_jax.estimation.decay.fit], one function object per static configuration
    (so [`least_squares`][satdrag_jax.estimation.least_squares.least_squares] compiles it once per configuration and data length).

    ``residual(x, values, value0, is_log, t_hours, e_obs, hp_obs, we, wh)``; with a density
    history (``knots`` K > 0) also ``basis, t0_hours, dt_hours, penalty``: ``x`` is then the
    ``keys``' variables followed by K - 1 coordinates ``z`` of the knot values
    ``ln_factor = basis @ z`` (``basis`` (K, K - 1), orthonormal, of mean zero), and the
    residual ends with the K - 2 penalty rows ``penalty @ ln_factor``. Its derivative
    is taken in ``x`` only (the data are never differentiated): a ``custom_jvp`` whose rule is
    one jitted value-and-Jacobian, so the Levenberg-Marquardt solver, which linearises at two
    places (the start and each trial step), traces the model's forward-mode derivative once
    rather than twice. Tracing, not running, is what a fit of the averaged model spends most
    of its first second-minutes on; with the persistent compilation cache it is all that is
    left.
    """

    n_keys = len(keys)

    def raw(x, values, value0, is_log, t_hours, e_obs, hp_obs, we, wh, *history):
        vals = dict(values)
        fitted = to_value(x[:n_keys], value0, is_log)
        for j, k in enumerate(keys):
            vals[k] = fitted[j]
        factor, rows = None, []
        if knots:
            basis, t0_h, dt_h, penalty = history
            ln_factor = basis @ x[n_keys:]
            factor, rows = (ln_factor, t0_h, dt_h), [penalty @ ln_factor]
        e_m, hp_m = sampled_elements(model_at(vals, config, model, t_hours, factor))
        return jnp.concatenate([we * (e_m - e_obs), wh * (hp_m - hp_obs), *rows])

    @jax.jit
    def value_and_jac(x, *data):
        return value_and_jacfwd(lambda z: raw(z, *data), x)

    @jax.custom_jvp
    def residual(x, *data):
        return value_and_jac(x, *data)[0]  # one trace serves this and the rule below

    @residual.defjvp
    def residual_jvp(primals, tangents):
        x, *data = primals
        r, jac = value_and_jac(x, *data)
        return r, jac @ tangents[0]

    return residual


@functools.lru_cache(maxsize=16)
def curve_function(config, model: str) -> Callable:
    """Jitted ``(values, t_hours, factor=None) -> (t_end_hours, status, e, hp_km)``: the
    primal model, ``e`` and ``hp_km`` at ``t_hours`` followed by their values at the end of
    the run (``factor``: a density factor in time, as for [`model_at`][satdrag_jax.estimation.model.model_at])."""

    def run(values, t_hours, factor=None):
        out = model_at(values, config, model, t_hours, factor)
        e = jnp.append(out.history["e"], out.e)
        hp = jnp.append(out.history["hp_km"], out.hp_km)
        return out.t_hours, out.status, e, hp

    return jax.jit(run)


def evaluate_curve(fn, values, keys, fitted, t_hours, factor=None):
    vals = {k: jnp.asarray(v) for k, v in values.items()}
    for k, v in zip(keys, np.asarray(fitted)):
        vals[k] = jnp.asarray(v)
    if factor is not None:
        factor = tuple(jnp.asarray(v, dtype=jnp.float64) for v in factor)
    t, status, e, hp = fn(vals, jnp.asarray(t_hours), factor)
    return float(t), int(status), np.asarray(e), np.asarray(hp)  # samples, then the end
