"""run_batch and as_function: batched equals looped, one compilation, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import satdrag_jax as sd
from satdrag_jax import runner
from satdrag_jax.params import split

SHORT = {"stop.e": 0.0, "stop.days": 0.5}  # about five revolutions: cheap to loop over


def test_batch_of_1024_equals_the_loop_and_compiles_once():
    sc = sd.load_scenario("paper-1", **SHORT)
    H = np.linspace(15.0, 25.0, 1024)
    batch = sd.run_batch(sc, {"atmosphere.H_km": H})
    fn = runner.batch_function(*_batch_key(sc, ("atmosphere.H_km",)))
    sd.run_batch(sc, {"atmosphere.H_km": H[::-1].copy()})
    assert fn._cache_size() == 1  # new values, same shape: no recompilation
    looped = [sd.run(sd.load_scenario(sc, **{"atmosphere.H_km": h})) for h in H]
    for field in ("t_hours", "e", "p_km", "rp_km", "sigma_deg", "revolutions"):
        loop = np.array([getattr(r, field) for r in looped])
        np.testing.assert_allclose(getattr(batch, field), loop, rtol=1e-12, atol=1e-12)
    # drp = rp - rp0 is a difference of two ~6530 km numbers: its round-off is 1e-12 of rp.
    loop = np.array([r.drp_km for r in looped])
    np.testing.assert_allclose(batch.drp_km, loop, rtol=0, atol=1e-12 * 6530.0)
    assert np.all(batch.status == 0)


def _batch_key(sc, keys):
    config, _ = split(sc)
    return config, "exact", keys


def test_one_bad_member_does_not_spoil_the_batch():
    sc = sd.load_scenario("paper-1", **SHORT)
    e0 = np.array([0.4, 1.5, 0.3, -0.2, 0.35])
    out = sd.run_batch(sc, {"orbit.e0": e0})
    assert list(out.status_name) == ["stopped", "invalid", "stopped", "invalid", "stopped"]
    good = sd.run(sd.load_scenario(sc, **{"orbit.e0": 0.3}))
    assert out.t_hours[2] == pytest.approx(good.t_hours, rel=1e-12)
    assert np.isnan(out.e[1])


def test_batch_can_vary_a_different_size_key():
    sc = sd.load_scenario("paper-1", **SHORT)
    out = sd.run_batch(sc, {"orbit.rp0_km": np.array([6530.0, 6560.0])})
    assert np.all(out.status == 0)
    assert out.drp_km[0] < out.drp_km[1] < 0  # the lower perigee loses more


def test_stopped_members_cost_a_batch_nothing(monkeypatch):
    """Under vmap the loops run for every member until the last one stops; a member that has
    stopped must integrate nothing. Counted in evaluations of the exact right-hand side (a
    callback in it): for each step of a batched loop the batch takes the larger of its
    members' step counts, so a batch costs at most what its members cost in batches of copies
    of themselves. The low member re-enters after 6 h; integrated on, its state below the
    surface would drive the adaptive steps to the step limit on every pass the high one still
    makes (this pair over 2 days: 10 s against 0.04 s; the count would exceed the bound many
    times over)."""
    from satdrag_jax.dynamics import exact

    calls, limit = [0], [np.inf]
    rates = exact.rates_longitude

    def tick(_):
        calls[0] += 1
        if calls[0] > limit[0]:  # fail at once rather than after minutes of steps
            raise RuntimeError(f"over {limit[0]} evaluations of the right-hand side")

    def counted(*args, **kwargs):
        out = rates(*args, **kwargs)
        jax.debug.callback(tick, out[0])
        return out

    monkeypatch.setattr(exact, "rates_longitude", counted)
    runner.batch_function.cache_clear()  # trace the counted rates, and untrace them after
    try:
        sc = sd.load_scenario("paper-1", **{"solver.method": "adaptive", "orbit.e0": 0.02,
                                            "stop.e": 0.0, "stop.days": 1.0})

        def cost(hp):
            calls[0] = 0
            out = sd.run_batch(sc, {"orbit.hp0_km": np.array(hp)}, model="exact")
            return calls[0], list(out.status_name)

        low, high = 136.45, 300.0
        n_low, s_low = cost([low, low])
        n_high, s_high = cost([high, high])
        limit[0] = n_low + n_high
        n_mixed, s_mixed = cost([low, high])
    finally:
        runner.batch_function.cache_clear()
    assert s_low == ["reentered"] * 2 and s_high == ["stopped"] * 2
    assert s_mixed == ["reentered", "stopped"]
    assert n_mixed <= n_low + n_high, (n_mixed, n_low, n_high)


@pytest.mark.slow
def test_gradients_of_lifetime_match_finite_differences_both_modes():
    """d t_stop / d(H, eps) on paper-1, where the stop falls near the centre of a perigee pass.

    (e(t) is a staircase: constant between passes. Where the stop level falls at the edge of a
    pass, t_stop(H) jumps by a coast when the crossing slips to the next pass; the derivative
    is the local one, and finite differences must not straddle such a jump.)
    """
    f = sd.as_function("paper-1", ("atmosphere.H_km", "vehicle.eps"))
    x = jnp.array([20.0, 1e-3])

    @jax.jit
    def t(x):
        return f(x).t_hours

    rev = jax.jit(jax.grad(t))(x)
    fwd = jax.jit(jax.jacfwd(t))(x)
    steps = np.array([1e-4, 1e-9])
    fd = np.array([(t(x + s * jnp.eye(2)[j]) - t(x - s * jnp.eye(2)[j])) / (2 * s) for j, s in enumerate(steps)])
    np.testing.assert_allclose(rev, fd, rtol=1e-4)
    np.testing.assert_allclose(fwd, fd, rtol=1e-4)


@pytest.mark.slow
def test_adaptive_exact_gradient_matches_finite_differences_and_collocation():
    """The exact model with solver.method = 'adaptive' (diffrax, forward-mode adjoint) is
    differentiable through ``as_function`` like the others: d t_stop / d(H, eps) on paper-1
    against central differences to 1e-4, and against the collocation solver's derivative (the
    test above) to 1e-5: two independent integrators, measured 1e-7 apart."""
    sc = sd.load_scenario("paper-1").replace(**{"solver.method": "adaptive"})
    f = sd.as_function(sc, ("atmosphere.H_km", "vehicle.eps"))
    x = jnp.array([20.0, 1e-3])

    @jax.jit
    def t(x):
        return f(x).t_hours

    fwd = np.asarray(jax.jit(jax.jacfwd(t))(x))
    steps = np.array([1e-4, 1e-9])
    fd = np.array([(t(x + s * jnp.eye(2)[j]) - t(x - s * jnp.eye(2)[j])) / (2 * s) for j, s in enumerate(steps)])
    np.testing.assert_allclose(fwd, fd, rtol=1e-4)
    colloc = sd.as_function("paper-1", ("atmosphere.H_km", "vehicle.eps"))
    ref = np.asarray(jax.jit(jax.jacfwd(lambda v: colloc(v).t_hours))(x))
    np.testing.assert_allclose(fwd, ref, rtol=1e-5)
