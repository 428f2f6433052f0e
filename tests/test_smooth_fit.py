"""Fits on a fixed step grid: the solver on a grid, and a cost smooth in its parameters.

The averaged models' adaptive steps move when a parameter moves, so a cost evaluated with them
jumps by round-off-sized steps and its autodiff gradient (of a frozen grid) disagrees with its
own finite differences; a fit then stalls at a noise floor. On a grid held fixed during a pass
the cost is as smooth as the model, which these tests measure on the Kosmos 482 NRLMSIS fit
(the case that stalled) and on the exact solution of a test equation.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared_data import KOSMOS_TLE, needs_kosmos_tle, needs_space_weather

import satdrag_jax as sd
from satdrag_jax.estimation import cost as fit_costs
from satdrag_jax.estimation.start import fit_scenario
from satdrag_jax.integrate.dopri import solve_adaptive, solve_on_grid

MSIS_KEYS = ("vehicle.eps", "atmosphere.flux_exponent", "atmosphere.flux_curvature")
DOCUMENTED_START = {"vehicle.eps": 1.667e-6, "atmosphere.flux_exponent": 0.0,
                    "atmosphere.flux_curvature": 0.0}


def _decay(x, y, k):
    return -k * y


def test_the_grid_solver_is_fifth_order_and_locates_the_stop():
    """y' = -k y, y(0) = 1, stopped at y = 0.3: the error at t = 1 falls as h^5 (the
    Dormand-Prince pair's order; slope within 0.3 of 5), and the stop lies at ln(1/0.3) / k
    to the accuracy of the steps."""
    errs, hs = [], []
    for n in (8, 16, 32):
        grid = jnp.linspace(0.0, 1.0, n + 1)
        sol = solve_on_grid(_decay, grid, jnp.array([1.0]), 2.0, lambda y: y[0] + 1.0)
        errs.append(abs(float(sol.samples[-1, 0]) - np.exp(-2.0)))
        hs.append(1.0 / n)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(slope - 5.0) < 0.3, (slope, errs)
    grid = jnp.linspace(0.0, 2.0, 81)
    sol = solve_on_grid(_decay, grid, jnp.array([1.0]), 1.0, lambda y: y[0] - 0.3)
    assert bool(sol.hit) and bool(sol.finished)
    assert float(sol.x) == pytest.approx(np.log(1.0 / 0.3), abs=1e-9)
    after = np.asarray(grid) > float(sol.x)
    assert np.all(np.isnan(np.asarray(sol.samples)[after])), "states after the stop are NaN"


def test_padding_a_grid_with_its_last_point_changes_nothing():
    grid = jnp.linspace(0.0, 1.0, 21)
    padded = jnp.concatenate([grid, jnp.full(11, 1.0)])
    a = solve_on_grid(_decay, grid, jnp.array([1.0]), 1.5, lambda y: y[0] + 1.0)
    b = solve_on_grid(_decay, padded, jnp.array([1.0]), 1.5, lambda y: y[0] + 1.0)
    assert np.array_equal(np.asarray(a.y), np.asarray(b.y))
    assert np.array_equal(np.asarray(a.samples), np.asarray(b.samples)[:21])
    assert int(a.steps) == int(b.steps) == 20  # zero-length steps are not counted


def test_the_stop_on_a_grid_is_differentiable_and_the_derivative_is_its_own():
    """The stop time on a fixed grid is a smooth function of k: its forward-mode derivative
    equals a central difference of the same grid solution to 1e-7 (the grid does not move)."""
    grid = jnp.linspace(0.0, 2.0, 41)

    def t_stop(k):
        return solve_on_grid(_decay, grid, jnp.array([1.0]), k, lambda y: y[0] - 0.3).x

    d = float(jax.jacfwd(t_stop)(1.0))
    h = 1e-5
    fd = (float(t_stop(1.0 + h)) - float(t_stop(1.0 - h))) / (2 * h)
    assert d == pytest.approx(fd, rel=1e-7)
    assert d == pytest.approx(-np.log(1.0 / 0.3), rel=1e-8)


def test_the_adaptive_solver_records_its_steps():
    sol = solve_adaptive(_decay, 0.0, 2.0, jnp.array([1.0]), 1.0, lambda y: y[0] + 1.0,
                         h0=0.1, rtol=1e-6, record_steps=64)
    ends = np.asarray(sol.step_ends)
    taken = ends[np.isfinite(ends)]
    assert taken.size == int(sol.steps) and np.all(np.diff(taken) > 0.0)
    assert taken[-1] == pytest.approx(2.0)


# --- the Kosmos 482 NRLMSIS fit ---------------------------------------------------------------


SETTLED_SIGMA = {"e": 6.51e-4, "hp_km": 2.38}
"""The misfit scales the full fit settles on (measured from the documented start: 6.507e-4 and
2.381 km after its passes, 72 iterations): fixed, the fit is one pass of a few iterations."""


@pytest.fixture(scope="module")
def packaged_fit():
    """The three-parameter kosmos482-msis fit started at the packaged values under the
    settled scales (its own answer: five iterations)."""
    return sd.fit(sd.load_observations(KOSMOS_TLE), "kosmos482-msis", params=MSIS_KEYS,
                  sigma=SETTLED_SIGMA)


@pytest.fixture(scope="module")
def msis_cost(packaged_fit):
    return fit_costs.fit_cost(packaged_fit)


@pytest.mark.slow
@needs_kosmos_tle
@needs_space_weather
def test_the_packaged_fit_follows_the_observed_decay_far_closer_than_the_exponential():
    """The packaged eps, flux exponent and curvature (the fit's) against the 2000-2025 TLEs:
    the rms timing residual (span weights) within the target of 30 days (measured 18.3, 13.8
    unweighted, at most 38.9), against hundreds of days for the constant exponential fit
    (kosmos482: 416)."""
    obs = sd.load_observations(KOSMOS_TLE)
    msis = sd.timing_residuals(fit_scenario(obs, "kosmos482-msis"), obs, "averaged")
    exp = sd.timing_residuals(fit_scenario(obs, "kosmos482"), obs, "averaged")
    assert msis.rms_days <= 30.0, msis
    assert exp.rms_days > 300.0 and exp.rms_days > 10.0 * msis.rms_days, exp


@pytest.mark.slow
@needs_kosmos_tle
@needs_space_weather
def test_the_packaged_values_are_the_fit_s_own_answer(packaged_fit):
    """Started at the packaged values the fit stays there (well inside a tenth of a standard
    error) and stops by its tests: they are a converged answer of this cost."""
    res = packaged_fit
    assert res.converged and res.reliable, res.message
    assert res.stopped_by in ("gauss_newton_decrement", "cost_and_parameters"), res.stopped_by
    packaged = sd.load_scenario("kosmos482-msis")
    for k in MSIS_KEYS:
        assert abs(res.params[k] - packaged[k]) < 0.1 * res.stderr[k], (k, res.params[k])


@pytest.mark.nightly
@needs_kosmos_tle
@needs_space_weather
def test_the_msis_fit_converges_from_the_documented_start():
    """From eps = 1.667e-6, beta = gamma = 0 (docs/fitting.md; about five minutes on two
    cores, hence the nightly tier) to the packaged values."""
    res = sd.fit(sd.load_observations(KOSMOS_TLE), "kosmos482-msis", params=MSIS_KEYS,
                 start=DOCUMENTED_START)
    assert res.converged and res.reliable, res.message
    assert res.stopped_by in ("gauss_newton_decrement", "cost_and_parameters"), res.stopped_by
    assert res.gradient_norm < 1e-2, res.gradient_norm
    # The answer re-solved with adaptive steps moves the observables by a part of their misfit
    # scales no larger than the adaptive solver's own error at its tolerance (rtol 1e-7:
    # against rtol 1e-10 it is 0.09 km in perigee and 1.6e-4 in e at the last TLE, 0.15 of
    # the e scale; the check measured 0.24 of it).
    assert res.adaptive_check["in_sigma"] < 0.5, res.adaptive_check
    day = np.datetime64(res.predicted_reentry_utc)
    assert np.datetime64("2025-01-02") < day < np.datetime64("2026-01-01")
    assert 0.0 < res.reentry_stderr_days < 30.0
    packaged = sd.load_scenario("kosmos482-msis")
    for k in MSIS_KEYS:
        assert abs(res.params[k] - packaged[k]) < 0.1 * res.stderr[k], (k, res.params[k])


def _difference(cost, x, direction, h):
    """Fourth-order central difference of ``cost`` at ``x`` along ``direction``, steps ``h``
    and ``2 h`` (Richardson): its truncation is O(h^4)."""
    d1 = (cost(x + h * direction) - cost(x - h * direction)) / (2.0 * h)
    d2 = (cost(x + 2 * h * direction) - cost(x - 2 * h * direction)) / (4.0 * h)
    return (4.0 * d1 - d2) / 3.0


@pytest.mark.slow
@needs_kosmos_tle
@needs_space_weather
@pytest.mark.parametrize("z", [(2.0, 0.0, 0.0), (-3.0, 0.0, 2.0), (2.5, 2.5, -2.5)],
                         ids=["2", "3.6", "4.3"])
def test_the_cost_gradient_equals_its_finite_differences(msis_cost, z):
    """At points 2-5 standard errors from the optimum (``x = L z``, ``L`` the Cholesky factor
    of the covariance the cost's curvature gives, so ``|z|`` standard errors in every
    direction), the autodiff gradient of the cost equals its finite differences along the
    columns of ``L`` to 1e-6 of the gradient's norm.

    The differences are fourth-order central ones over 1e-2 and 2e-2 standard errors
    (measured: 4e-8 to 2e-7 at eight such points). Over 1e-3 the cost's own round-off
    (2e-9 of 230, from the e residuals, whose scale 3e-4 amplifies e's 1e-14) already makes
    5e-7 to 1.4e-6 of the gradient. With adaptive steps the cost jumps by ~1e-8 of itself where a
    step changes, and the same differences are off by the gradient itself or more."""
    fc = msis_cost
    chol = np.linalg.cholesky(fc.covariance)
    x = chol @ np.asarray(z)
    g = chol.T @ fc.gradient(x)  # the gradient in the whitened coordinates z
    fd = np.array([_difference(fc.cost, x, chol[:, j], 1e-2) for j in range(3)])
    assert np.linalg.norm(g - fd) <= 1e-6 * np.linalg.norm(g), (g, fd)


@pytest.mark.slow
@needs_kosmos_tle
@needs_space_weather
def test_the_cost_along_a_line_through_the_optimum_is_a_smooth_curve(msis_cost):
    """48 points over +-3 standard errors along ``L (1, 1, 1) / sqrt(3)``: the cost deviates
    from the degree-8 polynomial fitted to the points by less than 1e-8 of its range
    (measured 1.3e-9; the cost's real shape is not a quartic there: a quartic leaves 6e-5).
    The adaptive steps' cost, with its jumps, leaves 0.29 of the range for every degree up
    to 10."""
    fc = msis_cost
    s = np.linspace(-3.0, 3.0, 48)
    u = np.linalg.cholesky(fc.covariance) @ (np.ones(3) / np.sqrt(3.0))
    c = fc.costs(s[:, None] * u[None, :])
    assert np.ptp(c) > 1.0  # the cost rises by about 4.5 s^2 over 3 standard errors
    smooth = np.polyval(np.polyfit(s, c, 8), s)
    assert np.max(np.abs(c - smooth)) < 1e-8 * np.ptp(c), (np.max(np.abs(c - smooth)), np.ptp(c))
