"""The decay model behind the re-entry prediction: the averaged equations under NRLMSIS 2.1.

Functions of a few arrays, jitted and vmapped: the orbit-averaged Gauss equations
([`averaged_rates`][satdrag_jax.propagators.averaged.averaged_rates]) with the NRLMSIS 2.1 global-mean density driven by its daily
inputs, the F10.7 of the day before, the 81-day mean and the daily Ap, and the season
([`MsisActivity`][satdrag_jax.atmosphere.msis_activity.MsisActivity]). The object enters through its ballistic coefficient
``B = Cd A / m`` (m^2/kg): with ``cx = 1`` the library's ``eps`` is ``rho(r1) r1 B / 2``.
Re-entry is the perigee height [`REENTRY_PERIGEE_KM`][satdrag_jax.reentry.model.REENTRY_PERIGEE_KM]: below 120 km the rest of the decay
takes hours, so the exact value hardly matters.

The same decay runs three ways: with adaptive steps sampled at given times
([`decay_function`][satdrag_jax.reentry.model.decay_function], the ensemble), recording its adaptive steps
([`steps_function`][satdrag_jax.reentry.model.steps_function]), and on a fixed grid of steps
([`grid_function`][satdrag_jax.reentry.model.grid_function]), where it is smooth in ``ln B`` and the start, for the fit.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..atmosphere.laws import geodetic
from ..atmosphere.msis import msis_flux_nodes
from ..atmosphere.msis_activity import MSIS_DAILY_RANGE, MsisActivity, msis_activity_tables
from ..constants import R_E_KM, hours_to_tau
from ..params import build
from ..propagators import averaged as slow
from ..runner import prepare, slow_rates, solve_params
from ..scenario import build_scenario

REENTRY_PERIGEE_KM = 80.0
"""Mean perigee height (km) taken as re-entry."""

DRAG_RADIUS_KM = R_E_KM + 150.0
"""``r1``, where the density is normalised (the nondimensional time unit), km."""

FLUX_RANGE = (60.0, 280.0)
"""The 81-day mean F10.7 (sfu) the tables cover: every solar cycle since 1998 lies inside;
a flux outside is clamped to the ends (the daily offsets likewise, to ``MSIS_DAILY_RANGE``)."""

STEP_RECORD = 1024
"""Adaptive steps a fit's grid is chosen from at most."""


@functools.lru_cache(maxsize=1)
def activity_tables():
    """The NRLMSIS 2.1 tables over [`FLUX_RANGE`][satdrag_jax.reentry.model.FLUX_RANGE] and every daily offset
    ([`msis_activity_tables`][satdrag_jax.atmosphere.msis_activity.msis_activity_tables]), as device arrays.

    They enter the decay functions as an argument (the last of ``inputs``), not as constants:
    a few megabytes of constants in every compiled program made each process spend seconds
    hashing and loading them."""
    tables = msis_activity_tables(msis_flux_nodes(*FLUX_RANGE), *MSIS_DAILY_RANGE)
    return jax.tree_util.tree_map(jnp.asarray, tables)


@functools.lru_cache(maxsize=4)
def _prepared(rtol: float):
    sc = build_scenario("reentry", {
        "orbit": {"e0": 0.001, "hp0_km": 300.0},
        "atmosphere": {"model": "exponential", "r1_km": DRAG_RADIUS_KM},
        "vehicle": {"eps": 1e-5, "cx": 1.0},
        "stop": {"perigee_altitude_km": REENTRY_PERIGEE_KM, "days": 1.0},
        "solver": {"averaged_rtol": rtol}}, {})
    p = prepare(sc, ("orbit.e0", "orbit.hp0_km", "vehicle.eps"), "averaged")
    return p.config, {k: jnp.asarray(v) for k, v in p.fixed.items()}


def orbit_shape(e0, i_deg=0.0, argp_deg=0.0):
    """The ``orbit`` argument of the decay functions: ``(e0, i_deg, argp_deg)`` as float64
    arrays, the mean eccentricity at the start, the inclination and the argument of perigee
    (deg). NRLMSIS is read at geodetic heights, so the latitudes an orbit passes through move
    its density; ``i_deg = 0`` reads it on the equator."""
    return tuple(jnp.asarray(v, dtype=jnp.float64) for v in (e0, i_deg, argp_deg))


def _params(config, fixed, ln_b, a0, orbit, inputs, start, stop_days):
    """The built parameters of one decay: NRLMSIS with the daily ``inputs`` ``(f107, f107a,
    ap, phase0, tables, correction)`` from ``start`` (days after 00:00 UT of day 0), read at
    geodetic heights, ``ln B``, the ``orbit`` ([`orbit_shape`][satdrag_jax.reentry.model.orbit_shape])."""
    f107, f107a, ap, phase0, tables, correction = inputs
    e0, i_deg, argp_deg = orbit
    law, ln_rho1 = MsisActivity.from_tables(tables, f107, f107a, ap, phase0, DRAG_RADIUS_KM,
                                            start, correction=correction)
    eps = jnp.exp(ln_rho1 + ln_b) * DRAG_RADIUS_KM * 1e3 / 2.0
    values = {**fixed, "orbit.e0": e0, "orbit.hp0_km": a0 * (1.0 - e0) - R_E_KM,
              "orbit.i0_deg": i_deg, "orbit.sigma0_deg": argp_deg, "vehicle.eps": eps, "stop.days": jnp.asarray(stop_days, dtype=jnp.float64)}
    return build(values, config)._replace(atmosphere=geodetic(law, DRAG_RADIUS_KM))


def _tau(days):
    return hours_to_tau(jnp.asarray(days) * 24.0, DRAG_RADIUS_KM)


def decay_function(rtol: float = 1e-7):
    """``f(ln_b, a0, orbit, inputs, start, t, stop_days) -> (a, e, t_end, reentered)``, traceable.

    Args (of ``f``):
        ln_b: ``ln B``, B the ballistic coefficient ``Cd A / m`` in m^2/kg.
        a0: mean semi-major axis (km) at the start.
        orbit: ``(e0, i_deg, argp_deg)``, [`orbit_shape`][satdrag_jax.reentry.model.orbit_shape]: the eccentricity at the start, the
            inclination and argument of perigee (held: the model has no J2 or lateral force).
        inputs: ``(f107, f107a, ap, phase0, tables, correction)``: NRLMSIS's daily inputs
            from 00:00 UT of day 0, ``(k,)`` each (held beyond), the phase of the year then
            ([`ActivitySeries`][satdrag_jax.atmosphere.activity.ActivitySeries], [`day_of_year_phase`][satdrag_jax.atmosphere.msis_activity.day_of_year_phase]),
            [`activity_tables`][satdrag_jax.reentry.model.activity_tables], and a density correction on the same days
            ([`CorrectionTerm`][satdrag_jax.atmosphere.correction.CorrectionTerm]) or ``None``.
        start: the start, days after 00:00 UT of day 0.
        t: sample times after the start, days, ``(m,)``.
        stop_days: the run ends this long after the start at the latest, days.

    Returns (of ``f``):
        ``a`` (km) and ``e`` at ``t`` (NaN after re-entry), the time of re-entry after the
        start (days; ``stop_days`` if none), and whether it re-entered.
    """
    config, fixed = _prepared(float(rtol))

    def f(ln_b, a0, orbit, inputs, start, t, stop_days):
        prm = _params(config, fixed, ln_b, a0, orbit, inputs, start, stop_days)
        out = solve_params(prm, config, "averaged", 0, _tau(t))
        h = out.history
        a = h["p_km"] / (1.0 - h["e"] ** 2)
        reentered = out.hp_km <= REENTRY_PERIGEE_KM + 1.0
        return a, h["e"], out.t_hours / 24.0, reentered

    return f


@functools.lru_cache(maxsize=4)
def jitted_decay(rtol: float = 1e-7):
    """[`decay_function`][satdrag_jax.reentry.model.decay_function] jitted, once per tolerance: the central run, the fit's adaptive
    check and anything else that runs one decay share its compiled program."""
    return jax.jit(decay_function(float(rtol)))


def steps_function(rtol: float = 1e-7):
    """Jitted ``f(ln_b, a0, orbit, inputs, start, stop_days) -> step ends`` (days after the start,
    NaN-padded to [`STEP_RECORD`][satdrag_jax.reentry.model.STEP_RECORD]): the adaptive solver's accepted steps of the decay of
    [`decay_function`][satdrag_jax.reentry.model.decay_function], from which a fit's grid is chosen."""
    return _steps(float(rtol))


@functools.lru_cache(maxsize=4)
def _steps(rtol: float):
    config, fixed = _prepared(rtol)

    def f(ln_b, a0, orbit, inputs, start, stop_days):
        prm = _params(config, fixed, ln_b, a0, orbit, inputs, start, stop_days)
        final = slow.propagate(prm, config, slow_rates(prm, config, "averaged"),
                               record_steps=STEP_RECORD)
        return final.step_ends / _tau(1.0)

    return jax.jit(f)


def grid_function(rtol: float = 1e-7):
    """``f(ln_b, a0, orbit, inputs, start, t, grid) -> (a, t_end, reentered)``, traceable: the
    decay of [`decay_function`][satdrag_jax.reentry.model.decay_function] on the fixed step ends ``grid`` (days after the start,
    holding ``t``, padded with its last point), ``a`` at ``t`` held at its final value after a
    re-entry: smooth in ``ln_b`` and ``a0`` (the steps do not move with them), for a fit."""
    config, fixed = _prepared(float(rtol))

    def f(ln_b, a0, orbit, inputs, start, t, grid):
        prm = _params(config, fixed, ln_b, a0, orbit, inputs, start, grid[-1] + 1.0)
        out = solve_params(prm, config, "averaged", 0, _tau(t), _tau(grid))
        h = out.history
        a = jnp.where(jnp.isnan(h["e"]), out.p_km / (1.0 - out.e ** 2),
                      h["p_km"] / (1.0 - h["e"] ** 2))
        return a, out.t_hours / 24.0, out.hp_km <= REENTRY_PERIGEE_KM + 1.0

    return f


ENSEMBLE_RTOL = 1e-6
"""Relative tolerance of the ensemble's runs: their spread is tens of percent, so 1e-6 (a
fraction of a minute in a lifetime of months) costs nothing in the window and saves a third of
the steps; the fit keeps 1e-7."""


@functools.lru_cache(maxsize=4)
def batch_function(shared_start_orbit: bool, rtol: float = 1e-7):
    """Jitted ``f`` of [`decay_function`][satdrag_jax.reentry.model.decay_function] vmapped over members (the leading axis).

    ``ln_b`` and the daily inputs vary per member (the phase of the year is shared); ``a0``
    too unless ``shared_start_orbit`` (the ensemble: every member starts from the fitted
    orbit); ``orbit``, ``start``, ``t`` and ``stop_days`` are shared. Compiled once per shape.
    """
    axes = (0, None if shared_start_orbit else 0, None, (0, 0, 0, None, None, None), None, None,
            None)
    batch = jax.vmap(decay_function(rtol), in_axes=axes)
    devices = jax.local_devices()
    if len(devices) == 1:
        return jax.jit(batch)
    # Several devices (the command line makes one per core): each runs its share of the
    # members; the caller pads the members to a multiple of the device count.
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices, dtype=object), ("member",))

    def spec(a):
        return P() if a is None else P("member")

    # A spec is a prefix of its argument: P() stands for every leaf of the tables.
    specs = tuple(tuple(spec(b) for b in a) if isinstance(a, tuple) else spec(a) for a in axes)
    return jax.jit(jax.shard_map(batch, mesh=mesh, in_specs=specs, out_specs=P("member"),
                                 check_vma=False))


def device_count() -> int:
    """Members of a batch must be a multiple of this (the local devices)."""
    return jax.local_device_count()


FIT_LANES = 32
"""Members of the fit's first scan of ``ln B`` (rounded up to a multiple of the device count)."""
