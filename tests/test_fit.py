"""The least-squares core: solutions, Gauss-Newton uncertainties, transforms, robustness."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from satdrag_jax.estimation.least_squares import (
    FitResult,
    LogTransform,
    least_squares,
    propagate_covariance,
)

# A smooth nonlinear problem of the fit's shape: y = A exp(-t / tau), fitted in log variables.
T = jnp.linspace(0.0, 10.0, 40)
TRUE = jnp.array([3.0, 2.5])  # A, tau
SIGMA = 0.05
TRACES = [0]


def decay(values, t):
    return values[0] * jnp.exp(-t / values[1])


def decay_residual(x, value0, t, y):
    """Weighted residual in x = log(value / value0), as the model fit will build it."""
    TRACES[0] += 1  # counts traces (not calls): a retrace shows as an increase
    return (decay(LogTransform(value0).to_value(x), t) - y) / SIGMA


def noisy(seed):
    rng = np.random.default_rng(seed)
    return decay(TRUE, T) + SIGMA * rng.standard_normal(T.shape[0])


def linear_residual(x, a, b):
    return a @ x - b


def fit_decay(y, value0=TRUE, **kw):
    return least_squares(decay_residual, jnp.zeros(2), args=(jnp.asarray(value0), T, y), **kw)


def test_linear_problem_matches_the_normal_equations():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((30, 3)) * np.array([1.0, 1e3, 1e-3])  # badly scaled columns
    b = a @ np.array([1.0, -2e-3, 5e2]) + 0.1 * rng.standard_normal(30)
    fit = least_squares(linear_residual, jnp.zeros(3), args=(a, b))
    assert isinstance(fit, FitResult) and fit.converged, fit.message
    x_ref = np.linalg.lstsq(a, b, rcond=None)[0]
    r = a @ x_ref - b
    cov_ref = (r @ r / (30 - 3)) * np.linalg.inv(a.T @ a)
    # Tolerances: the normal-equations reference loses digits as cond(a)^2 ~ 1e12 (unscaled).
    np.testing.assert_allclose(fit.x, x_ref, rtol=1e-9)
    np.testing.assert_allclose(fit.covariance, cov_ref, rtol=1e-6)
    np.testing.assert_allclose(fit.stderr, np.sqrt(np.diag(cov_ref)), rtol=1e-6)
    np.testing.assert_allclose(fit.jacobian, a, rtol=1e-14)
    np.testing.assert_allclose(fit.cost, 0.5 * r @ r, rtol=1e-12)
    assert fit.iterations <= 6  # a linear problem: damped Gauss-Newton, mu shrinking 3x a step


def test_stderr_is_the_scatter_of_repeated_fits():
    """Monte Carlo over 600 seeded noise draws: the reported stderr is the spread of the fits.

    Statistical tolerances (N = 600): the sample standard deviation has a relative standard
    error 1 / sqrt(2 (N - 1)) = 2.9 %, allowed 4 of them (12 %); the coverage of +-1 stderr
    is 0.68 with a standard error of 1.9 %, allowed 4 (0.076); the mean reported stderr is
    averaged over N fits so it is checked against the linearised covariance at the truth,
    sigma^2 (J^T J)^-1, to 3 % (its E[s] / sigma bias c4(38) = 0.993 and the fits' spread of J).
    """
    n = 600
    xs, errs = [], []
    for seed in range(n):
        fit = fit_decay(noisy(seed))
        assert fit.converged, fit.message
        xs.append(fit.x)
        errs.append(fit.stderr)
    xs, errs = np.array(xs), np.array(errs)
    tr = LogTransform(TRUE)
    values, value_errs = tr.to_value(xs), tr.value_stderr(xs, errs)
    jac = jax.jacfwd(lambda x: decay_residual(x, TRUE, T, 0.0))(jnp.zeros(2))
    expected = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac)))  # s = 1: residuals / SIGMA
    spread = xs.std(axis=0, ddof=1)
    np.testing.assert_allclose(spread / errs.mean(axis=0), 1.0, atol=0.12)
    np.testing.assert_allclose(errs.mean(axis=0) / expected, 1.0, atol=0.03)
    coverage = np.mean(np.abs(xs) <= errs, axis=0)  # the truth is x = 0
    np.testing.assert_allclose(coverage, 0.683, atol=0.076)
    assert np.all(np.abs(xs.mean(axis=0)) < 4.0 * spread / math.sqrt(n))  # unbiased
    # Delta method in physical units: 1 % relative errors, so first order is exact to 1e-4.
    np.testing.assert_allclose(values.std(axis=0, ddof=1) / value_errs.mean(axis=0), 1, atol=0.12)


def test_converges_from_a_poor_start_with_the_log_transform():
    y = noisy(7)
    good = fit_decay(y)
    for start in ([0.3, 10.0], [30.0, 0.8]):  # A and tau a factor 3 to 10 off
        fit = fit_decay(y, value0=start)
        assert fit.converged, fit.message
        assert fit.iterations < 60
        v = LogTransform(jnp.array(start)).to_value(fit.x)
        # The same minimum: to far better than its uncertainty (stopping test: 2e-4 sigma).
        np.testing.assert_allclose(v, LogTransform(TRUE).to_value(good.x), rtol=1e-6)
        np.testing.assert_allclose(fit.stderr, good.stderr, rtol=1e-5)
    # Levenberg-Marquardt with Moré's scaling does not care how x is scaled
    scaled = fit_decay(y, scale=jnp.array([10.0, 0.1]))
    assert scaled.converged, scaled.message
    np.testing.assert_allclose(scaled.x, good.x, rtol=1e-6)


def test_lbfgs_finds_the_same_minimum():
    y = noisy(3)
    lm = fit_decay(y)
    bfgs = fit_decay(y, value0=[2.0, 4.0], method="lbfgs")
    assert bfgs.converged, bfgs.message
    x_bfgs = LogTransform(jnp.array([2.0, 4.0])).to_value(bfgs.x)
    x_lm = LogTransform(TRUE).to_value(lm.x)
    err = LogTransform(TRUE).value_stderr(lm.x, lm.stderr)
    assert np.all(np.abs(x_bfgs - x_lm) < 1e-3 * err)
    np.testing.assert_allclose(bfgs.cost, lm.cost, rtol=1e-9)


def test_new_data_and_start_do_not_recompile():
    fit_decay(noisy(0))
    traces = TRACES[0]
    fit_decay(noisy(1), value0=[1.0, 1.0], max_iter=50, tol=1e-8)
    assert TRACES[0] == traces


def test_max_iter_stops_and_says_so():
    fit = fit_decay(noisy(0), value0=[0.3, 10.0], max_iter=2)
    assert not fit.converged and fit.iterations == 2 and "max_iter" in fit.message


def test_steps_into_an_undefined_region_are_rejected():
    """r = (sqrt(x) - 0.1) t: the Gauss-Newton step from x = 4 lands at x = -3.6 (NaN)."""

    def residual(x):
        return (jnp.sqrt(x[0]) - 0.1) * T

    fit = least_squares(residual, jnp.array([4.0]))
    assert fit.converged, fit.message
    np.testing.assert_allclose(fit.x, [0.01], rtol=1e-10)


def test_non_finite_start_is_reported():
    fit = fit_decay(noisy(0).at[3].set(jnp.nan))
    assert not fit.converged and "not finite" in fit.message
    assert fit.iterations == 0


def test_undetermined_parameters_are_reported():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((30, 3))
    a[:, 2] = a[:, 1]  # x1 and x2 enter only as their sum
    fit = least_squares(linear_residual, jnp.zeros(3), args=(a, rng.standard_normal(30)))
    assert "rank-deficient" in fit.message
    few = least_squares(linear_residual, jnp.zeros(3), args=(np.eye(3), np.ones(3)))
    assert few.converged and "no uncertainties" in few.message
    assert np.all(np.isnan(few.stderr))
    np.testing.assert_allclose(few.x, 1.0, rtol=1e-12)


def test_log_transform_and_delta_method():
    tr = LogTransform(jnp.array([60.0, 1e-3]))
    values = jnp.array([45.0, 2e-3])
    x = tr.to_x(values)
    np.testing.assert_allclose(tr.to_value(x), values, rtol=1e-15)
    np.testing.assert_allclose(tr.to_x(tr.value0), 0.0, atol=0)
    cov_x = jnp.array([[0.01, 0.002], [0.002, 0.04]])
    v, cov_v = propagate_covariance(tr.to_value, x, cov_x)
    np.testing.assert_allclose(v, values, rtol=1e-15)
    np.testing.assert_allclose(cov_v, tr.value_covariance(x, cov_x), rtol=1e-14)
    np.testing.assert_allclose(
        jnp.sqrt(jnp.diag(cov_v)), tr.value_stderr(x, jnp.sqrt(jnp.diag(cov_x))), rtol=1e-14
    )
    g = jnp.array([[1.0, 2.0], [0.5, -1.0], [3.0, 0.0]])
    y, cov_y = propagate_covariance(lambda x: g @ x, x, cov_x)
    np.testing.assert_allclose(y, g @ x, rtol=1e-15)
    np.testing.assert_allclose(cov_y, g @ cov_x @ g.T, rtol=1e-14)
    _, var = propagate_covariance(lambda x: x[0] - x[1], x, cov_x)  # scalar: its variance
    np.testing.assert_allclose(var, 0.01 + 0.04 - 2 * 0.002, rtol=1e-14)


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"method": "newton"}, ["method", "'newton'", "lm"]),
        ({"max_iter": 0}, ["max_iter", "0"]),
        ({"tol": 0.0}, ["tol", "positive"]),
        ({"scale": -1.0}, ["scale", "positive"]),
        ({"x0": jnp.zeros((2, 2))}, ["x0", "(2, 2)"]),
    ],
)
def test_bad_arguments(kw, words):
    x0 = kw.pop("x0", jnp.zeros(3))
    with pytest.raises(ValueError) as info:
        least_squares(linear_residual, x0, args=(np.eye(4, 3), np.ones(4)), **kw)
    for w in words:
        assert w in str(info.value)


def test_residual_must_be_a_vector():
    with pytest.raises(ValueError, match="must be a vector"):
        least_squares(lambda x: jnp.sum(x**2), jnp.zeros(2))
