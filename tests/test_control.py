"""The lift schedule in the averaged rates, and its optimisation against the control (2.1).

One optimisation (paper-2-raise, 5 days, from ``Cy = 0``) is run once per module and its
compiled gradient reused by the finite-difference check, so the module compiles the
averaged model's gradient once.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from satdrag_jax import ScenarioError, load_scenario, optimize_control
from satdrag_jax import control as ctl
from satdrag_jax.dynamics import averaged as avg
from satdrag_jax.dynamics.exact import Forces
from satdrag_jax.params import build, split

HORIZON_DAYS = 5.0
HARMONICS = 2
# The saturated schedule flies (2.1) node for node; the two runs differ only in the rounding
# of the rates (test_bang_bang_lift_equals_control: 1e-14 relative), and the gain is the
# difference of two perigee radii of 6.5e3 km (ulp 1e-12 km): 3e-12 km measured at 5 to 110
# days. An unsaturated schedule falls short by far more (3e-5 km at the 5-day horizon when
# Adam stalls at A = 700, the deficit pi^2/(12 (A theta_s)^2) of the module docstring).
GAIN_TOL_KM = 1e-10


def _prm(name="paper-2-raise", **overrides):
    config, values = split(load_scenario(name, **overrides))
    return config, build(values, config)


def _state(prm):
    # A state with its line of apsides off the x axis (sigma = 0.7 rad), inclined, so the
    # node angles and the lateral force are exercised.
    e, sigma = 0.35, 0.7
    return jnp.array([float(prm.p0), e * np.cos(sigma), e * np.sin(sigma), 0.0, 0.6, 0.3, 0.2])


def _rates(prm, before, after, lift=None, lateral=True):
    return np.asarray(avg.rates(_state(prm), before, after, prm.atmosphere, prm.cutoff, lateral,
                                16, lift=lift))


def test_constant_lift_equals_constant_cy():
    _, prm = _prm("paper-3-lateral")
    cy = 0.37
    forces = Forces(prm.eps, prm.cx, jnp.asarray(cy), prm.cn)
    old = _rates(prm, forces, forces)
    new = _rates(prm, forces._replace(cy=jnp.asarray(5.0)), forces._replace(cy=jnp.asarray(-5.0)),
                 lift=lambda theta: jnp.full_like(theta, cy))
    assert np.any(old[:3] != 0.0) and np.any(old[4:] != 0.0)
    np.testing.assert_allclose(new, old, rtol=1e-14, atol=1e-14 * np.max(np.abs(old[:3])))


def test_bang_bang_lift_equals_control():
    """``Cy(theta) = -C1 sign(theta)`` as a schedule is the control (2.1) ("perigee-raise")."""
    config, prm = _prm()
    c1 = float(prm.c1)
    from satdrag_jax.dynamics.lift import lift_pair

    cy_before, cy_after = lift_pair(config.control, prm.cy, prm.c1)
    assert (float(cy_before), float(cy_after)) == (c1, -c1)
    control = _rates(prm, Forces(prm.eps, prm.cx, cy_before, prm.cn),
                     Forces(prm.eps, prm.cx, cy_after, prm.cn), lateral=False)
    zero = Forces(prm.eps, prm.cx, jnp.asarray(0.0), prm.cn)
    scheduled = _rates(prm, zero, zero, lift=lambda th: jnp.where(th > 0.0, -c1, c1), lateral=False)
    scale = np.max(np.abs(control[:3]))
    np.testing.assert_allclose(scheduled, control, rtol=1e-14, atol=1e-14 * scale)
    # The lift matters: without it the rates differ at first order.
    no_lift = _rates(prm, zero, zero, lateral=False)
    assert np.max(np.abs(no_lift - control)[:3]) > 1e-3 * scale


@pytest.fixture(scope="module")
def optimised():
    return optimize_control("paper-2-raise", HORIZON_DAYS, harmonics=HARMONICS, init_amplitude=0.0)


def test_optimised_schedule_matches_bang_bang(optimised):
    r = optimised
    assert r.status == 0 and r.status_bang_bang == 0
    # From Cy = 0 (drag alone lowers the perigee) the optimiser finds a schedule at least as
    # good as (2.1), which raises it by 2.84 km in 5 days.
    assert r.history[0] < 0.0
    assert r.gain_bang_bang_km > 2.0
    assert r.gain_km >= r.gain_bang_bang_km - GAIN_TOL_KM
    # It is (2.1): -C1 after perigee, +C1 before, over the drag arc (theta_c = 0.9 rad)
    # outside the switching layer at perigee.
    arc = (np.abs(r.theta) > 0.02) & (np.abs(r.theta) < 0.9)
    np.testing.assert_allclose(r.cy[arc], -r.c1 * np.sign(r.theta[arc]), atol=1e-9)
    assert np.all(np.abs(r.cy) <= r.c1)


def test_gradient_matches_central_differences(optimised):
    """Forward-mode gradient of the gain vs central differences, at a smooth interior point.

    The difference quotient's truncation error is O(h^2): ``|fd(h) - g|`` is about a third of
    ``|fd(2h) - fd(h)|``, which bounds it here; the round-off floor is ``1e-15 * 6.5e3 km / h``.
    """
    sc = load_scenario("paper-2-raise")
    config, values = ctl.horizon_problem(sc, HORIZON_DAYS)
    vg = ctl.value_and_grad(config, 32)  # the fixture's compiled function
    x = jnp.array([0.3, -0.2, -4.0, 0.5, -1.5])
    grad, _ = vg(x, values)

    def gain_at(v):
        return float(vg(v, values)[1][0])

    h = 1e-3
    for j in range(x.shape[0]):
        step = jnp.zeros_like(x).at[j].set(1.0)
        fd = (gain_at(x + h * step) - gain_at(x - h * step)) / (2 * h)
        fd2 = (gain_at(x + 2 * h * step) - gain_at(x - 2 * h * step)) / (4 * h)
        bound = abs(fd2 - fd) + 1e-15 * 6.5e3 / h
        assert abs(float(grad[j]) - fd) <= bound, (j, float(grad[j]), fd, fd2)
        assert abs(float(grad[j])) > 1e-3  # every coefficient matters away from symmetry
    assert ctl.value_and_grad(config, 32)._cache_size() == 1  # no recompilation


def test_new_horizon_does_not_recompile(optimised):
    r = optimize_control("paper-2-raise", 3.0, harmonics=HARMONICS, steps=2)
    assert r.iterations == 2 and np.isfinite(r.gain_km)
    config, _ = ctl.horizon_problem(load_scenario("paper-2-raise"), 3.0)
    assert ctl.value_and_grad(config, 32)._cache_size() == 1
    assert ctl.bang_bang(config, 32)._cache_size() == 1


def test_rk4_horizon_converged(optimised):
    """The default 32 RK4 steps are converged: 16 steps agree to 1e-10 km at 5 days."""
    sc = load_scenario("paper-2-raise")
    config, values = ctl.horizon_problem(sc, HORIZON_DAYS)
    g32 = float(ctl.bang_bang(config, 32)(values)[0])
    g16 = float(ctl.bang_bang(config, 16)(values)[0])
    assert g32 == pytest.approx(optimised.gain_bang_bang_km, abs=0.0)
    # Order 4: halving the step divides the error by 16, so |g16 - g32| bounds g32's error.
    assert abs(g16 - g32) < 1e-10  # measured 4e-12 km


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizon_days": 0.0}, "horizon_days = 0.0: must be a positive"),
        ({"horizon_days": float("nan")}, "horizon_days = nan"),
        ({"harmonics": 0}, "harmonics = 0: must be an integer from 1 to 16"),
        ({"harmonics": 2.0}, "harmonics = 2.0"),
        ({"objective": "lifetime"}, "objective = 'lifetime': must be 'perigee'"),
        ({"steps": 0}, "steps = 0: must be an integer >= 1"),
        ({"learning_rate": -1.0}, "learning_rate = -1.0: must be a positive"),
        ({"init_amplitude": float("inf")}, "init_amplitude = inf"),
        ({"init": [0.0, 1.0]}, r"init = \[0.0, 1.0\]: must be 5 finite coefficients"),
        ({"rk4_steps": 0}, "rk4_steps = 0: must be an integer >= 1"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = {"horizon_days": 5.0, **kwargs}
    with pytest.raises(ScenarioError, match=match):
        optimize_control("paper-2-raise", **args)


def test_bad_bound_and_coefficients():
    sc = load_scenario("paper-2-raise", **{"vehicle.c1": 0.0})
    with pytest.raises(ScenarioError, match=r"vehicle.c1 = 0.0: must be > 0"):
        optimize_control(sc, 5.0)
    with pytest.raises(ScenarioError, match=r"coeffs: shape \(4,\)"):
        ctl.fourier_lift(jnp.zeros(4), 1.0)
