"""The adaptive Dormand-Prince solver on problems with known solutions (nothing about orbits)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from satdrag_jax.integrate import _dopri5_stages, dopri5_dense, dopri5_step, solve_adaptive


def _rotation(x, y, args):  # y'' = -y: y = (cos x, -sin x)
    return jnp.stack([y[1], -y[0]])


def test_dense_output_ends_on_the_step_and_is_fourth_order():
    y0 = jnp.asarray([1.0, 0.0])
    errs = []
    hs = [0.4, 0.2, 0.1, 0.05]
    for h in hs:
        ks = _dopri5_stages(_rotation, 0.0, y0, h, None)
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
