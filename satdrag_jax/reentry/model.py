"""The decay model behind the re-entry prediction: the averaged equations under NRLMSIS 2.1.

One function of a few arrays, jitted and vmapped: the orbit-averaged Gauss equations
([`averaged_rates`][satdrag_jax.propagators.averaged.averaged_rates]) with the NRLMSIS 2.1 global-mean density driven by a daily 81-day mean
F10.7 and a daily geomagnetic factor ([`ActivityLogSpline`][satdrag_jax.atmosphere.msis.ActivityLogSpline]). The object enters through
its ballistic coefficient ``B = Cd A / m`` (m^2/kg): with ``cx = 1`` the library's ``eps`` is
``rho(r1) r1 B / 2``. Re-entry is the perigee height [`REENTRY_PERIGEE_KM`][satdrag_jax.reentry.model.REENTRY_PERIGEE_KM]: below 120 km
the rest of the decay takes hours, so the exact value hardly matters.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..atmosphere.msis import (
    MSIS_AP_GRID,
    ActivityLogSpline,
    bilinear_ln_flux_ap,
    msis_activity_table,
    msis_ap_response,
    msis_flux_nodes,
)
from ..constants import R_E_KM, hours_to_tau
from ..params import build
from ..runner import prepare, solve_params
from ..scenario import build_scenario

REENTRY_PERIGEE_KM = 80.0
"""Mean perigee height (km) taken as re-entry."""

DRAG_RADIUS_KM = R_E_KM + 150.0
"""``r1``, where the density is normalised (the nondimensional time unit), km."""

FLUX_RANGE = (60.0, 280.0)
"""The 81-day mean F10.7 (sfu) the profile table covers: every solar cycle since 1998 lies
inside; a flux outside is clamped to the ends."""

AP_REFERENCE = 15.0
"""The daily Ap of the profile table; the geomagnetic factor is relative to it."""


@functools.lru_cache(maxsize=1)
def profile_table():
    """The NRLMSIS 2.1 global-mean profiles on the lattice fluxes covering [`FLUX_RANGE`][satdrag_jax.reentry.model.FLUX_RANGE]."""
    return msis_activity_table(msis_flux_nodes(*FLUX_RANGE), AP_REFERENCE)


@functools.lru_cache(maxsize=1)
def ap_response():
    """NRLMSIS's response to the daily Ap at the table's fluxes ([`msis_ap_response`][satdrag_jax.atmosphere.msis.msis_ap_response]).

    Returns:
        ``(ln_flux, aps, ln_rho)``: the grid's ``ln F10.7a``, its Ap values, and
        ``ln rho(F, Ap) - ln rho(F, AP_REFERENCE)``, shape ``(fluxes, aps)``.
    """
    fluxes = np.asarray(profile_table().flux)
    aps = np.union1d(MSIS_AP_GRID, [AP_REFERENCE])
    ln_rho = np.asarray(msis_ap_response(tuple(fluxes), tuple(aps)))
    ref = int(np.flatnonzero(aps == AP_REFERENCE)[0])
    return np.log(fluxes), aps, ln_rho - ln_rho[:, ref:ref + 1]


def geomagnetic_log_factor(f81, ap81):
    """``ln`` of NRLMSIS's density response to the 81-day mean Ap against [`AP_REFERENCE`][satdrag_jax.reentry.model.AP_REFERENCE].

    Bilinear in ``ln F10.7a`` and Ap on [`ap_response`][satdrag_jax.reentry.model.ap_response]'s grid; any shape.
    """
    u, aps, g = ap_response()
    return bilinear_ln_flux_ap(u, aps, g, f81, ap81)


@functools.lru_cache(maxsize=4)
def _prepared(rtol: float):
    sc = build_scenario("reentry", {
        "orbit": {"e0": 0.001, "hp0_km": 300.0},
        "atmosphere": {"model": "exponential", "r1_km": DRAG_RADIUS_KM},
        "vehicle": {"eps": 1e-5, "cx": 1.0},
        "stop": {"perigee_altitude_km": REENTRY_PERIGEE_KM, "days": 1.0},
        "solver": {"averaged_rtol": rtol}}, {})
    p = prepare(sc, ("orbit.e0", "orbit.hp0_km", "vehicle.eps"), "averaged")
    return p.config, p.fixed


def decay_function(rtol: float = 1e-7):
    """``f(ln_b, a0, e0, flux, ln_factor, start, t, stop_days) -> (a, e, t_end, reentered)``, traceable.

    Args (of ``f``):
        ln_b: ``ln B``, B the ballistic coefficient ``Cd A / m`` in m^2/kg.
        a0, e0: mean semi-major axis (km) and eccentricity at the start.
        flux: daily 81-day mean F10.7 (sfu) from 00:00 UT of day 0, ``(k,)``; held beyond.
        ln_factor: ``ln`` of the daily geomagnetic density factor on the same days.
        start: the start, days after 00:00 UT of day 0.
        t: sample times after the start, days, ``(m,)``.
        stop_days: the run ends this long after the start at the latest, days.

    Returns (of ``f``):
        ``a`` (km) and ``e`` at ``t`` (NaN after re-entry), the time of re-entry after the
        start (days; ``stop_days`` if none), and whether it re-entered.
    """
    config, fixed = _prepared(float(rtol))
    table = profile_table()
    fixed = {k: jnp.asarray(v) for k, v in fixed.items()}

    def f(ln_b, a0, e0, flux, ln_factor, start, t, stop_days):
        law, ln_rho1 = ActivityLogSpline.from_table(table, flux, DRAG_RADIUS_KM, start, 0.0,
                                                    ln_factor, 0.0, None)
        eps = jnp.exp(ln_rho1 + ln_b) * DRAG_RADIUS_KM * 1e3 / 2.0
        values = {**fixed, "orbit.e0": e0, "orbit.hp0_km": a0 * (1.0 - e0) - R_E_KM,
                  "vehicle.eps": eps, "stop.days": jnp.asarray(stop_days, dtype=jnp.float64)}
        prm = build(values, config)._replace(atmosphere=law)
        out = solve_params(prm, config, "averaged", 0, hours_to_tau(t * 24.0, DRAG_RADIUS_KM))
        h = out.history
        a = h["p_km"] / (1.0 - h["e"] ** 2)
        t_end = out.t_hours / 24.0
        reentered = out.hp_km <= REENTRY_PERIGEE_KM + 1.0
        return a, h["e"], t_end, reentered

    return f


ENSEMBLE_RTOL = 1e-6
"""Relative tolerance of the ensemble's runs: their spread is tens of percent, so 1e-6 (a
fraction of a minute in a lifetime of months) costs nothing in the window and saves a third of
the steps; the fit keeps 1e-7, under its finite differences."""


@functools.lru_cache(maxsize=4)
def batch_function(shared_start_orbit: bool, rtol: float = 1e-7):
    """Jitted ``f`` of [`decay_function`][satdrag_jax.reentry.model.decay_function] vmapped over members (the leading axis).

    ``ln_b``, ``flux`` and ``ln_factor`` vary per member; ``a0`` too unless
    ``shared_start_orbit`` (the ensemble: every member starts from the fitted orbit); ``e0``,
    ``start``, ``t`` and ``stop_days`` are shared. Compiled once per shape: the fit uses one
    batch of [`FIT_LANES`][satdrag_jax.reentry.model.FIT_LANES] members for its scan, its finite-difference Jacobians and its
    trial steps, the ensemble one of its size.
    """
    axes = (0, None if shared_start_orbit else 0, None, 0, 0, None, None, None)
    batch = jax.vmap(decay_function(rtol), in_axes=axes)
    devices = jax.local_devices()
    if len(devices) == 1:
        return jax.jit(batch)
    # Several devices (the command line makes one per core): each runs its share of the
    # members; the caller pads the members to a multiple of the device count.
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices, dtype=object), ("member",))
    specs = tuple(P() if a is None else P("member") for a in axes)
    return jax.jit(jax.shard_map(batch, mesh=mesh, in_specs=specs, out_specs=P("member"),
                                 check_vma=False))


def device_count() -> int:
    """Members of a batch must be a multiple of this (the local devices)."""
    return jax.local_device_count()


FIT_LANES = 32
"""Members of the fit's batch: a 32-point scan of ``ln B``, or 6 trial steps with the
5-point stencil of each (rounded up to a multiple of the device count)."""
