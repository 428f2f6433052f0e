"""The re-entry predictor's fit: ``ln B`` and the mean semi-major axis at the first set, to the
sets' mean semi-major axis, on a fixed step grid.

A scan over ``ln B`` (one vmapped batch, adaptive steps) finds the start; the grid is then the
adaptive solver's steps from there with the sets' times added, held fixed while
Levenberg-Marquardt ([`least_squares`][satdrag_jax.estimation.least_squares.least_squares], forward-mode Jacobians through the solver)
moves the two parameters, so the cost is smooth in them and its Jacobian is its derivative.
After a re-entry inside the span the model is held at its final state, so the misfit stays
finite and continuous. The answer is re-solved with adaptive steps (``adaptive_check_m``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..constants import R_E_KM
from ..estimation.least_squares import least_squares
from ..estimation.model import grid_size, padded_grid
from .model import (
    FIT_LANES,
    REENTRY_PERIGEE_KM,
    batch_function,
    device_count,
    grid_function,
    jitted_decay,
    orbit_shape,
    steps_function,
)

FIT_SAMPLES = 64
"""Sets used by one fit at most (evenly thinned beyond): one compiled shape for all."""

LN_B_RANGE = (float(np.log(1e-4)), 0.0)
"""``ln B`` (B in m^2/kg) a satellite can have: from a dense sphere to a sheet of foil. The fit
starts from a scan over it and a result outside is refused."""

GRID_POINTS = 256
"""The fit's step grid is padded to this many points (more only where its steps need it): one
compiled fit for every window."""

FIT_TOL = 1e-12
"""Levenberg-Marquardt's relative tolerance (the Gauss-Newton decrement): far below the
misfit of a few tens of metres."""


class BallisticFit(NamedTuple):
    """A fit of ``(ln B, a0)``.

    Attributes:
        x: ``(ln B, a0)``, B in m^2/kg, ``a0`` the mean semi-major axis at the first set, km.
        cov: their covariance from the Gauss-Newton curvature, ``(2, 2)``.
        rms_km: the rms misfit of the mean semi-major axis, km.
        rho: the lag-1 correlation of the misfits (0 to 0.98).
        n: sets fitted.
        iterations: Levenberg-Marquardt iterations.
        stopped_by: the test that ended it ([`FitResult`][satdrag_jax.estimation.least_squares.FitResult]).
        adaptive_check_m: the largest change of the model at a set when the answer is re-solved
            with adaptive steps, m.
    """

    x: np.ndarray
    cov: np.ndarray
    rms_km: float
    rho: float
    n: int
    iterations: int
    stopped_by: str
    adaptive_check_m: float


@functools.lru_cache(maxsize=4)
def residual_function(rtol: float = 1e-7):
    """``r(x, orbit, inputs, start, t, a_obs, w, grid, a_ref)``: the weighted misfit (km) of the
    mean semi-major axis at the sets, ``x = (ln B, a0 - a_ref)``."""
    decay = grid_function(rtol)

    def residual(x, orbit, inputs, start, t, a_obs, w, grid, a_ref):
        a, _, _ = decay(x[0], a_ref + x[1], orbit, inputs, start, t, grid)
        return w * (a - a_obs)

    return residual


def _thin(t, a):
    n = t.size
    if n > FIT_SAMPLES:
        keep = np.unique(np.linspace(0, n - 1, FIT_SAMPLES).round().astype(int))
        t, a = t[keep], a[keep]
    return t, a


def scan_ln_b(t, a, orbit, inputs, start, ln_b_range) -> float:
    """The ``ln B`` of least misfit of a [`FIT_LANES`][satdrag_jax.reentry.model.FIT_LANES]-point scan over ``ln_b_range``, the
    orbit started at the first set's ``a``."""
    d = device_count()
    lanes = -(-FIT_LANES // d) * d
    grid = np.linspace(*ln_b_range, lanes)
    ts, a_obs, w = _padded(t, a)
    f107, f107a, ap, phase0, tables, correction = inputs
    members = tuple(jnp.broadcast_to(jnp.asarray(v), (lanes, np.size(v))) for v in (f107, f107a, ap))
    am, _, _, _ = batch_function(False)(jnp.asarray(grid), jnp.full(lanes, a[0]), orbit,
                                        (*members, phase0, tables, correction), start,
                                        jnp.asarray(ts),
                                        float(ts[-1]) + 0.01)
    am = np.asarray(am)
    # a run that re-enters before a set is far from it: the re-entry's a stands in
    sse = np.sum((np.where(np.isnan(am), R_E_KM + REENTRY_PERIGEE_KM, am) - a_obs) ** 2 * w, axis=1)
    return float(grid[int(np.nanargmin(sse))])


def _padded(t, a):
    n = t.size
    ts = np.full(FIT_SAMPLES, t[-1] - t[0])
    ts[:n] = t - t[0]
    a_obs = np.full(FIT_SAMPLES, a[-1])
    a_obs[:n] = a
    return ts, a_obs, (np.arange(FIT_SAMPLES) < n).astype(np.float64)


def fit_ballistic(t, a, orbit, inputs, start, x0=None, ln_b_range=None,
                  rtol: float = 1e-7) -> BallisticFit:
    """Fit ``(ln B, a0)`` to the mean semi-major axis ``a`` (km) of sets at ``t`` (days).

    Args:
        t, a: the sets' times (days, increasing) and mean semi-major axes (km).
        orbit: ``(e0, i_deg, argp_deg)``, the eccentricity at the first set, the inclination
            and the argument of perigee ([`orbit_shape`][satdrag_jax.reentry.model.orbit_shape]); ``e`` evolves, the angles are held.
        inputs: NRLMSIS's daily inputs ``(f107, f107a, ap, phase0, tables, correction)`` (see
            [`decay_function`][satdrag_jax.reentry.model.decay_function]).
        start: the first set's time, days after 00:00 UT of the inputs' day 0.
        x0: the start ``(ln B, a0)``; ``None``: a scan over ``ln_b_range`` with the first
            set's ``a``.
        ln_b_range: the scan's range of ``ln B`` (default [`LN_B_RANGE`][satdrag_jax.reentry.fit.LN_B_RANGE]).
        rtol: the solver's tolerance (its grid's, and the check's).

    Returns:
        A [`BallisticFit`][satdrag_jax.reentry.fit.BallisticFit].
    """
    t, a = _thin(np.asarray(t, dtype=np.float64), np.asarray(a, dtype=np.float64))
    orbit = orbit_shape(*orbit)
    n = t.size
    ts, a_obs, w = _padded(t, a)
    inputs_j = (*(jnp.asarray(v, dtype=jnp.float64) for v in inputs[:4]), *inputs[4:])
    if x0 is None:
        rng = LN_B_RANGE if ln_b_range is None else ln_b_range
        x0 = (scan_ln_b(t, a, orbit, inputs, start, rng), float(a[0]))
    a_ref = float(a[0])
    span = float(ts[-1])
    ends = np.asarray(steps_function(rtol)(x0[0], x0[1], orbit, inputs_j, start, span + 0.01))
    ends = ends[np.isfinite(ends) & (ends < span)]
    grid = np.union1d(np.concatenate([[0.0], ts[:n]]), ends)
    grid = padded_grid(grid, max(GRID_POINTS, grid_size(grid.size)))
    args = (orbit, inputs_j, jnp.asarray(start), jnp.asarray(ts), jnp.asarray(a_obs),
            jnp.asarray(w), jnp.asarray(grid), jnp.asarray(a_ref))
    res = least_squares(residual_function(rtol), jnp.asarray([x0[0], x0[1] - a_ref]), args=args,
                        max_iter=50, tol=FIT_TOL)
    x = np.asarray(res.x) + np.array([0.0, a_ref])
    r = np.asarray(res.residual)[:n]
    jac = np.asarray(res.jacobian)[:n]
    s2 = float(r @ r) / max(n - 2, 1)
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if n > 4 and np.std(r) > 0 else 0.0
    check = _adaptive_check(x, orbit, inputs_j, start, ts, n, a_obs + np.asarray(res.residual), rtol)
    return BallisticFit(x, cov, float(np.sqrt(s2)), float(np.clip(rho, 0.0, 0.98)), n,
                        res.iterations, res.stopped_by, check)


def _adaptive_check(x, orbit, inputs, start, ts, n, a_grid, rtol) -> float:
    """The largest change (m) of the model at the sets when re-solved with adaptive steps."""
    f = jitted_decay(float(rtol))
    a, _, _, _ = f(x[0], x[1], orbit, inputs, start, jnp.asarray(ts), float(ts[-1]) + 0.01)
    a = np.asarray(a)[:n]
    return float(np.nanmax(np.abs(a - a_grid[:n]))) * 1e3 if np.isfinite(a).any() else np.nan
