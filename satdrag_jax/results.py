"""The outcome of a run: [`Result`][satdrag_jax.results.Result], in km, hours and degrees, from any propagator.

Every model ends in nondimensional elements (units of ``r1``, ``tau``, rad); the functions
here convert them, mask the fields of an invalid trajectory with NaN, and resample histories.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .constants import R_E_KM, tau_to_hours
from .dynamics import laplace
from .dynamics.exact import DELTA, INC, NODE, TAU, P, eccentricity
from .params import Config, Params
from .propagators.averaged import SlowFinal
from .propagators.exact import Final, initial_state
from .status import INVALID, STATUS_NAMES

SLOW_HISTORY_SAMPLES = 400
"""Samples of the history of the averaged models when ``history=True`` (evenly spaced in time)."""
RAD_TO_DEG = 180.0 / math.pi


RESULT_FIELDS = (
    "status", "revolutions", "t_hours", "e", "p_km", "rp_km", "drp_km", "hp_km", "sigma_deg",
    "i_deg", "node_deg", "omega_deg", "lambda_p_min", "in_validity",
)
"""The fields of a [`Result`][satdrag_jax.results.Result], in the order tables list them."""
HISTORY_FIELDS = ("t_hours", "p_km", "e", "sigma_deg", "i_deg", "node_deg", "omega_deg", "rp_km", "hp_km")
"""The columns of a run's history (hours, km, deg)."""


class Result(NamedTuple):
    """The outcome of one trajectory (or, from [`run_batch`][satdrag_jax.runner.run_batch], arrays of them).

    Attributes:
        status: 0 stopped (a stop condition reached), 1 reentered (perigee below the Earth's
            surface), 2 step_limit, 3 invalid (see [`STATUS_NAMES`][satdrag_jax.status.STATUS_NAMES]).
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
            threshold of [`VALID_LAMBDA_P_BY_CONTROL`][satdrag_jax.dynamics.laplace.VALID_LAMBDA_P_BY_CONTROL]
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


def lambda_p(y, prm: Params):
    """``lambda p = e p / h(r_pi)``: the large parameter of the Laplace asymptotics (1.13)."""

    return laplace.lambda_p(y, prm)


def history_dict(h, r1):
    """Rows ``tau, p, e, sigma, i, node, omega, rp`` (nondimensional) to named arrays."""
    return {
        "t_hours": tau_to_hours(h[:, 0], r1), "p_km": h[:, 1] * r1, "e": h[:, 2],
        "sigma_deg": h[:, 3] * RAD_TO_DEG, "i_deg": h[:, 4] * RAD_TO_DEG,
        "node_deg": h[:, 5] * RAD_TO_DEG, "omega_deg": h[:, 6] * RAD_TO_DEG,
        "rp_km": h[:, 7] * r1, "hp_km": h[:, 7] * r1 - R_E_KM,
    }


def from_elements(prm: Params, status, revolutions, tau, e, p, sigma, inc, node, omega, lambda_p_min,
            in_validity, history=None) -> Result:
    """A [`Result`][satdrag_jax.results.Result] in km, hours and degrees from nondimensional end values."""
    r1 = prm.r1_km
    rp_km = p / (1.0 + e) * r1
    rp0_km = prm.p0 / (1.0 + prm.e0) * r1
    # Every model: an end state that is not finite, or a negative time, is invalid whatever
    # the model's own status says (e.g. the closed forms at eps = 0 give t = inf).
    sane = jnp.isfinite(tau) & (tau >= 0.0) & jnp.isfinite(e) & jnp.isfinite(p) & jnp.isfinite(r1)
    status = jnp.where(sane, status, INVALID)
    ok = status != INVALID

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


def initial_y(prm: Params):
    return initial_state(prm)[0]


def from_exact(final: Final, prm: Params) -> Result:

    y = final.y
    history = None if final.history is None else history_dict(final.history, prm.r1_km)
    lp = jnp.minimum(lambda_p(initial_y(prm), prm), lambda_p(y, prm))
    # Turns of L, not of theta = L - sigma: on a nearly circular orbit (e below ~1e-5) the
    # osculating line of apsides wanders (by 4 turns in 16 revolutions at e0 = 0), and the
    # true-anomaly count with it; L, the integration variable, is defined at any e.
    return from_elements(
        prm, final.status, (final.L - initial_state(prm)[1]) / (2.0 * jnp.pi), y[TAU],
        eccentricity(y), y[P], final.sigma, y[INC], y[NODE], final.sigma + y[DELTA], lp,
        jnp.array(True), history,
    )


def from_averaged(final: SlowFinal, prm: Params, config: Config, model: str) -> Result:

    y = final.y
    lp = jnp.minimum(lambda_p(initial_y(prm), prm), lambda_p(y, prm))
    if model == "averaged":
        inside = jnp.array(True)
    else:
        # With a non-isothermal atmosphere the asymptotics use the local scale height at
        # perigee: an approximation, never reported as inside the validity domain.
        inside = (lp >= laplace.VALID_LAMBDA_P_BY_CONTROL[config.control]) & (
            config.atmosphere == "exponential")
    history = None if final.samples is None else history_dict(final.samples, prm.r1_km)
    return from_elements(
        prm, final.status, final.revolutions, y[TAU], eccentricity(y), y[P], final.sigma,
        y[INC], y[NODE], final.sigma + y[DELTA], lp, inside, history,
    )


def interpolate_history(history: dict, t_hours):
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
