"""The adaptive Dormand-Prince solver on problems with known solutions (nothing about orbits)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from satdrag_jax.integrate.dopri import dopri5_dense, dopri5_stages, dopri5_step, solve_adaptive


def _rotation(x, y, args):  # y'' = -y: y = (cos x, -sin x)
    return jnp.stack([y[1], -y[0]])


def test_dense_output_ends_on_the_step_and_is_fourth_order():
    y0 = jnp.asarray([1.0, 0.0])
    errs = []
    hs = [0.4, 0.2, 0.1, 0.05]
    for h in hs:
        ks = dopri5_stages(_rotation, 0.0, y0, h, None)
        y_new, _, _ = dopri5_step(_rotation, 0.0, y0, h, None)
        np.testing.assert_allclose(dopri5_dense(y0, h, ks, h), y_new, rtol=0, atol=1e-15)
        np.testing.assert_allclose(dopri5_dense(y0, h, ks, 0.0), y0, rtol=0, atol=0)
        s = 0.37 * h
        errs.append(np.max(np.abs(np.asarray(dopri5_dense(y0, h, ks, s))
                                  - np.array([np.cos(s), -np.sin(s)]))))
    # A fourth-order interpolant has a local error O(h^5): log-log slope 5.
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 4.7 < slope < 5.5, slope


def _decay_stop(a, rtol=1e-10):
    """y' = -a y from 1 until y = 1/2: the stop at x = ln 2 / a."""
    sol = solve_adaptive(lambda x, y, args: -args * y, 0.0, 1e9, jnp.asarray([1.0]), a,
                         lambda y: y[0] - 0.5, h0=0.1, rtol=rtol, atol=1e-14, max_steps=1000,
                         refine_iterations=4)
    return sol.x, sol


def test_event_time_and_its_derivative_are_exact_to_the_tolerance():
    a = jnp.asarray(1.7)
    x, sol = jax.jit(_decay_stop)(a)
    assert bool(sol.hit) and bool(sol.finished)
    assert float(x) == pytest.approx(np.log(2.0) / 1.7, rel=1e-9)
    assert float(sol.y[0]) == pytest.approx(0.5, abs=1e-12)  # on the event surface
    # Implicit-function derivative of the stop: d/da (ln 2 / a) = -ln 2 / a^2.
    dx = jax.jacfwd(lambda a: _decay_stop(a)[0])(a)
    assert float(dx) == pytest.approx(-np.log(2.0) / 1.7 ** 2, rel=1e-7)


def test_event_location_converges_with_the_tolerance():
    exact = np.log(2.0) / 1.7
    errs = [abs(float(_decay_stop(jnp.asarray(1.7), rtol)[0]) - exact) for rtol in (1e-5, 1e-7, 1e-9)]
    assert errs[0] < 1e-4 and errs[1] < 1e-6 and errs[2] < 1e-8, errs


# -- Gauss collocation -----------------------------------------------------------------------

from satdrag_jax.integrate.collocation import collocation_crossed, collocation_solve


def test_collocation_is_spectral():
    """y'' = -y over [0, 1]: Gauss collocation has order 2n at the end, so the n-node end
    value gains orders of magnitude per node (2 nodes ~ h^4 scale, 8 nodes at round-off), and
    the node states are those of the exact solution to the interpolant's accuracy."""
    y0 = jnp.asarray([1.0, 0.0])
    errs = []
    for n in (2, 4, 6, 8):
        c = collocation_solve(_rotation, 0.0, 1.0, y0, None, n, 60)
        errs.append(np.max(np.abs(np.asarray(c.y1) - [np.cos(1.0), -np.sin(1.0)])))
    assert errs[0] > 1e-4 and errs[1] < 1e-7 and errs[2] < 1e-11 and errs[3] < 1e-14, errs
    c = collocation_solve(_rotation, 0.0, 1.0, y0, None, 12, 60)
    x = np.asarray(c.nodes)
    np.testing.assert_allclose(c.ys, np.stack([np.cos(x), -np.sin(x)]), atol=1e-14)


def test_collocation_residual_estimates_the_error_left():
    """Picard sweeps on y' = -a y: the residual (r^2 / r_prev) tracks the true error of the
    node states, and falls by about h a per sweep."""
    a, y0 = 0.3, jnp.asarray([1.0])
    exact = collocation_solve(lambda x, y, a: -a * y, 0.0, 1.0, y0, a, 8, 80)
    for sweeps in (3, 5, 7):
        c = collocation_solve(lambda x, y, a: -a * y, 0.0, 1.0, y0, a, 8, sweeps)
        err = float(jnp.max(jnp.abs(c.ys - exact.ys)) / jnp.max(jnp.abs(exact.ys - 1.0)))
        assert 0.1 < float(c.residual) / err < 10.0, (sweeps, float(c.residual), err)


def test_collocation_warm_start_and_crossing():
    """A first iterate from a similar segment (the increments of a = 0.31 for a = 0.3) leaves
    a smaller error after the same sweeps than a cold start; crossings are seen at the nodes."""
    f = lambda x, y, a: -a * y
    y0 = jnp.asarray([1.0])
    exact = collocation_solve(f, 0.0, 1.0, y0, 0.3, 8, 80)
    guess = collocation_solve(f, 0.0, 1.0, y0, 0.31, 8, 80).ys - y0[:, None]
    cold = collocation_solve(f, 0.0, 1.0, y0, 0.3, 8, 2)
    warm = collocation_solve(f, 0.0, 1.0, y0, 0.3, 8, 2, guess)
    assert float(jnp.max(jnp.abs(warm.ys - exact.ys))) < 0.1 * float(jnp.max(jnp.abs(cold.ys - exact.ys)))
    assert bool(collocation_crossed(exact, lambda y: y[0] - 0.8))  # e^-0.3 = 0.74 at the end
    assert not bool(collocation_crossed(exact, lambda y: y[0] - 0.7))
