"""Property tests of the physics over random valid scenarios, for every model.

Hypothesis draws the *values* of 32 scenarios at a time (11 of them fixed, below); each batch
goes through the one compiled batched function of the model (``tests/_hardening.py``), so
the tests cost one compilation per model however many scenarios they try. Runs are short (a time stop of 0.2-3
days), hence cheap for the exact model too. The draws are derandomized (the same in every
run) and never shrunk (a failure prints the members it failed on).

What each test checks, and the bound it uses:

- ``test_physics``: the contract (a valid scenario ends "stopped" on its time stop or
  "reentered" with the perigee located on the surface; every field finite) and the physics:
  eps = 0 leaves the orbit unchanged; drag never raises the semi-major axis (energy); with no
  lift (``cy = 0``) it never raises the apogee nor the perigee either (Gauss's equations for
  tangential drag: ``d r_a = 2 a (1 + e)(1 + cos theta) T / ((1 - e) v) dt``,
  ``d r_p = 2 a (1 - e)(1 - cos theta) T / ((1 + e) v) dt``, both <= 0 for ``T <= 0``);
  lift and the lateral force alone (``cx = 0``) keep the semi-major axis, and the lateral
  force alone keeps p and e.
- ``test_averaged_within_first_order_bound_of_exact``: first-order averaging (section 1).
- ``test_laplace_inside_its_validity_agrees_with_averaged``: the ``in_validity`` flag.
- ``test_batch_members_are_independent``: batched equals looped (see its docstring).
- ``test_physics_under_controls_atmospheres_solvers``, ``test_variant_batch_members_are_independent``:
  the same contract and physics, and the switched lift laws' own inequalities
  (``_check_switched_lift``), for the static variants of tests/_hardening.py (the laws (2.1),
  (2.9); the piecewise-exponential atmosphere; the RK4 and adaptive exact solvers): one more
  compilation each, however many members. msis is left to tests/test_msis.py (its tables).
"""

from __future__ import annotations

import numpy as np
import pytest
from _hardening import (
    ROUND,
    VARIANTS,
    N,
    final_elements,
    initial_elements,
    one_revolution_bound,
    run_members,
    varied,
)
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from satdrag_jax.constants import MU_KM3_S2
from satdrag_jax.dynamics.laplace import VALID_LAMBDA_P_BY_CONTROL

# A batch costs well under a second once compiled: several batches per test. (Hypothesis
# starts with the simplest batch - every drawn member at the low ends of its ranges - and
# repeats values within a list; hence the FIXED members below.)
SETTINGS = settings(max_examples=5, derandomize=True, database=None, deadline=None,
                    phases=(Phase.explicit, Phase.generate),
                    suppress_health_check=list(HealthCheck))
FEW = settings(SETTINGS, max_examples=3)
TWO = settings(SETTINGS, max_examples=2)

# Without drag a is an exact invariant of every model's equations; the exact model's RK4 /
# collocation truncation is the error (bound of tests/test_exact.py; measured 2e-15 here).
INVARIANT = 1e-10


def _maybe_zero(strategy):
    """``strategy``, or exactly 0.0 (about one time in five: the last branch, which the
    generator's bias towards the first branch makes the rarer)."""
    return st.one_of(strategy, strategy, strategy, st.just(0.0))


_angle = st.floats(0.0, 360.0)

#: One valid member of the "time" family (keys of tests/_hardening.py).
member = st.fixed_dictionaries({
    "orbit.e0": _maybe_zero(st.floats(1e-4, 0.95)),  # e0 < 1e-4: tests/test_edge_cases.py
    "orbit.hp0_km": st.floats(120.0, 700.0),
    "orbit.sigma0_deg": _angle,
    "orbit.theta0_deg": _angle,
    "orbit.i0_deg": st.floats(1.0, 179.0),
    "orbit.node0_deg": _angle,
    "atmosphere.H_km": st.floats(5.0, 80.0),
    # eps = 0 and cx = 0 are in FIXED (and cx = 0 is an end of its range).
    "vehicle.eps": st.floats(-7.0, -3.0).map(lambda x: 10.0**x),
    "vehicle.cx": st.floats(0.0, 2.0),
    "vehicle.cy": _maybe_zero(st.floats(-1.0, 1.0)),
    "vehicle.cn": _maybe_zero(st.floats(-1.0, 1.0)),
    "stop.days": st.floats(0.2, 3.0),
})

#: Members every batch holds, so that every property has cases: no drag at all; lift and
#: lateral force alone; the lateral force alone; pure drag near re-entry; drag with lift;
#: ballistic decays at six eccentricities.
FIXED = [
    {"vehicle.eps": 0.0, "orbit.e0": 0.3, "vehicle.cy": 0.5, "stop.days": 2.0},
    {"vehicle.cx": 0.0, "vehicle.cy": -0.8, "vehicle.cn": 0.7, "vehicle.eps": 1e-3,
     "orbit.hp0_km": 150.0, "orbit.e0": 0.1},
    {"vehicle.cx": 0.0, "vehicle.cy": 0.0, "vehicle.cn": -1.0, "vehicle.eps": 1e-3,
     "orbit.hp0_km": 150.0, "orbit.e0": 0.05},
    {"vehicle.cx": 1.0, "vehicle.cy": 0.0, "vehicle.eps": 1e-3, "orbit.hp0_km": 140.0,
     "orbit.e0": 0.02, "stop.days": 3.0},
    {"vehicle.cx": 1.5, "vehicle.cy": 0.6, "vehicle.eps": 3e-4, "orbit.e0": 0.4},
] + [  # ballistic decays from circular to near-parabolic, ending anywhere in a revolution
    {"orbit.e0": e0, "orbit.hp0_km": hp, "vehicle.eps": eps, "vehicle.cy": 0.0,
     "orbit.theta0_deg": th, "stop.days": days}
    for e0, hp, eps, th, days in ((0.0, 250.0, 1e-4, 0.0, 2.0), (0.05, 200.0, 1e-4, 90.0, 1.3),
                                  (0.2, 180.0, 3e-4, 200.0, 2.7), (0.5, 200.0, 1e-3, 300.0, 1.1),
                                  (0.8, 150.0, 1e-4, 30.0, 2.2), (0.95, 200.0, 1e-3, 180.0, 3.0))
]

batches = st.lists(member, min_size=N - len(FIXED), max_size=N - len(FIXED)).map(
    lambda drawn: FIXED + drawn)

#: The "e" family for the closed forms: start at perigee, stop at e = stop.e < e0.
member_e = st.fixed_dictionaries({
    "orbit.e0": st.floats(0.02, 0.95),
    "stop_fraction": st.floats(0.2, 0.99),
    "orbit.hp0_km": st.floats(120.0, 700.0),
    "orbit.sigma0_deg": _angle,
    "orbit.i0_deg": st.floats(1.0, 179.0),
    "orbit.node0_deg": _angle,
    "atmosphere.H_km": st.floats(5.0, 80.0),
    "vehicle.eps": st.floats(-7.0, -3.0).map(lambda x: 10.0**x),  # eps = 0: test_edge_cases
    "vehicle.cx": st.floats(0.1, 2.0),  # the closed forms use e as the variable: cx > 0
    "vehicle.cy": _maybe_zero(st.floats(-1.0, 1.0)),
    "vehicle.cn": _maybe_zero(st.floats(-1.0, 1.0)),
}).map(lambda m: {**{k: v for k, v in m.items() if k != "stop_fraction"},
                  "stop.e": m["orbit.e0"] * m["stop_fraction"]})

batches_e = st.lists(member_e, min_size=N, max_size=N)

FLOAT_FIELDS = ("t_hours", "e", "p_km", "rp_km", "drp_km", "hp_km", "sigma_deg", "i_deg",
                "node_deg", "omega_deg", "lambda_p_min")


def _fail(res, bad, what):
    """An assertion message naming the failing members and their inputs."""
    idx = np.flatnonzero(bad)[:5]
    rows = []
    for i in idx:
        inputs = {k[3:]: float(res[k][i]) for k in res if k.startswith("in:")}
        rows.append(f"member {i}: {res['status_name'][i]}, t {res['t_hours'][i]!r} h, "
                    f"e {res['e'][i]!r}, p {res['p_km'][i]!r} km; inputs {inputs}")
    return f"{what}: {int(np.sum(bad))} member(s)\n" + "\n".join(rows)


def _check_contract(model, res):
    name = res["status_name"]
    bad = ~np.isin(name, ("stopped", "reentered"))
    assert not bad.any(), _fail(res, bad, "a valid short run must stop or re-enter")
    fields = FLOAT_FIELDS + (() if model == "analytic" else ("revolutions",))
    for f in fields:
        bad = ~np.isfinite(res[f])
        assert not bad.any(), _fail(res, bad, f"{f} not finite")
    if model == "analytic":
        assert np.all(np.isnan(res["revolutions"]))  # the closed forms count no revolutions
        np.testing.assert_allclose(res["e"], res["in:stop.e"], rtol=0, atol=1e-12)
    else:
        stopped = name == "stopped"
        # The only stop before re-entry is the time stop: it ends exactly there.
        t_stop = 24.0 * res["in:stop.days"]
        bad = stopped & ~(np.abs(res["t_hours"] / t_stop - 1.0) <= 1e-12)
        assert not bad.any(), _fail(res, bad, "time stop not at stop.days")
        reent = name == "reentered"
        # The event is located: the perigee is on the surface (not a step past it).
        bad = reent & ~((np.abs(res["hp_km"]) <= 1e-6) & (res["t_hours"] <= t_stop * (1 + 1e-12)))
        assert not bad.any(), _fail(res, bad, "re-entry not located on the surface")
    if model in ("laplace", "analytic"):
        want = res["lambda_p_min"] >= VALID_LAMBDA_P_BY_CONTROL["none"]
        assert np.array_equal(res["in_validity"], want)
    else:
        assert res["in_validity"].all()


def _check_physics_free(res):
    """eps = 0: the orbit does not change (p, e, a to 1e-12; i, node, sigma to 1e-9 deg)."""
    x0, x1 = initial_elements(res), final_elements(res)
    free = res["in:vehicle.eps"] == 0.0
    assert free.any()
    for k in ("p", "e", "a"):
        bad = free & ~(np.abs(x1[k] - x0[k]) <= 1e-12 * np.maximum(x0[k], 1e-3))
        assert not bad.any(), _fail(res, bad, f"eps = 0 changed {k}")
    for f, k in (("i_deg", "orbit.i0_deg"), ("node_deg", "orbit.node0_deg")):
        bad = free & ~(np.abs(res[f] - res["in:" + k]) <= 1e-9)
        assert not bad.any(), _fail(res, bad, f"eps = 0 changed {f}")
    round_ = x0["e"] == 0.0
    bad = free & ~round_ & ~(np.abs(res["sigma_deg"] - res["in:orbit.sigma0_deg"]) <= 1e-9)
    assert not bad.any(), _fail(res, bad, "eps = 0 turned the line of apsides")


def _check_physics(model, res):
    x0, x1 = initial_elements(res), final_elements(res)
    eps, cx, cy = (res[f"in:vehicle.{k}"] for k in ("eps", "cx", "cy"))
    if model != "analytic":
        _check_physics_free(res)
    drag = (cx > 0.0) & (eps > 0.0)
    bad = drag & ~(x1["a"] <= x0["a"] * (1.0 + ROUND))
    assert not bad.any(), _fail(res, bad, "drag raised the semi-major axis")
    ballistic = drag & (cy == 0.0) if model != "analytic" else drag
    for k in ("ra", "rp"):
        bad = ballistic & ~(x1[k] <= x0[k] * (1.0 + ROUND))
        assert not bad.any(), _fail(res, bad, f"drag raised {k}")
    if model != "analytic":
        no_drag = cx == 0.0
        bad = no_drag & ~(np.abs(x1["a"] / x0["a"] - 1.0) <= INVARIANT)
        assert not bad.any(), _fail(res, bad, "lift / lateral force changed a")
        lateral_only = no_drag & (cy == 0.0)
        for k in ("p", "e"):
            bad = lateral_only & ~(np.abs(x1[k] - x0[k]) <= INVARIANT * np.maximum(x0[k], 1e-3))
            assert not bad.any(), _fail(res, bad, f"the lateral force alone changed {k}")
        # The properties are not vacuous: the batch holds moving orbits of each kind.
        moved = np.abs(x1["a"] / x0["a"] - 1.0) > 1e-6
        assert (drag & moved).any()
        assert (no_drag & (eps > 0) & (np.abs(res["i_deg"] - res["in:orbit.i0_deg"]) > 1e-6)).any()


@pytest.mark.parametrize("model", ["exact", "averaged", "laplace"])
@SETTINGS
@given(members=batches)
def test_physics(model, members):
    res = run_members(model, members)
    _check_contract(model, res)
    _check_physics(model, res)


@SETTINGS
@given(members=batches_e)
def test_physics_analytic(members):
    res = run_members("analytic", members)
    _check_contract("analytic", res)
    _check_physics("analytic", res)


def _period_h(a_km):
    return 2.0 * np.pi * np.sqrt(a_km**3 / MU_KM3_S2) / 3600.0


@FEW
@given(members=batches)
def test_averaged_within_first_order_bound_of_exact(members):
    """The first approximation (section 1) against the exact equations, member by member.

    The bound. To first order the exact (osculating) elements are the averaged ones plus a
    periodic part, ``y(t) = ybar(t) + eps u(ybar, theta) + O(eps^2 t)``; the averaged model
    starts from ``ybar(0) = y(0)``, so it is off by ``eps (u(theta) - u(theta0))``. For an
    element whose rate has one sign along the orbit - the semi-major axis under drag (and,
    with no lift, the perigee and apogee radii: module docstring) - the exact element is a
    staircase, dropping at each perigee pass, and the averaged one a line through it, so the
    peak-to-peak of that periodic part is one step: the change over one revolution. So

        |x_exact(t) - x_averaged(t)| <= delta_rev(end) (1 + delta_rp / H) + round-off,

    with ``delta_rev`` the averaged change of x over one revolution at the end of the run,
    at most the mean step ``|dx_averaged| / N`` times the growth of the perigee density over
    the run, ``exp(|d r_p| / H)`` (N: the averaged mean revolution count), and
    ``delta_rp / H`` the relative change of the perigee density over one revolution, the
    relative size of the neglected ``O(eps^2)`` rates. It applies where averaging does: the
    perigee falls by less than H per revolution. Measured over 256 random members: the ratio
    of error to bound is at most 0.98 (the staircase's full step, reached when a run ends just
    before a perigee pass). Where both re-enter, they do so within one revolution of each
    other (measured: 0.14 of a revolution at most).
    """
    ex = run_members("exact", members)
    av = run_members("averaged", members)
    x0, xe, xa = initial_elements(ex), final_elements(ex), final_elements(av)
    H = ex["in:atmosphere.H_km"]
    eps, cx, cy = ex["in:vehicle.eps"], ex["in:vehicle.cx"], ex["in:vehicle.cy"]
    applies = (np.abs(av["drp_km"]) / av["revolutions"] < H) & (cx > 0.0) & (eps > 0.0)
    both = applies & (ex["status_name"] == "stopped") & (av["status_name"] == "stopped")
    checked = 0
    for k, which in (("a", both), ("rp", both & (cy == 0.0)), ("ra", both & (cy == 0.0))):
        d_av = xa[k] - x0[k]
        d_ex = xe[k] - x0[k]
        bound = one_revolution_bound(x0[k], d_av, av["revolutions"], av["drp_km"], H)
        bad = which & ~(np.abs(d_ex - d_av) <= bound)
        assert not bad.any(), _fail(ex, bad, f"exact - averaged in {k} beyond one revolution's step")
        checked += int(np.sum(which & (np.abs(d_av) > 1e-9 * x0[k])))
    assert checked >= 12  # at least the fixed ballistic members, in a, r_p and r_a
    # Re-entry: the two end within one revolution of each other.
    reent = applies & ((ex["status_name"] == "reentered") | (av["status_name"] == "reentered"))
    bad = reent & ~(np.abs(ex["t_hours"] - av["t_hours"]) <= _period_h(x0["a"]))
    assert not bad.any(), _fail(ex, bad, "re-entry times more than a revolution apart")


@FEW
@given(members=batches)
def test_laplace_inside_its_validity_agrees_with_averaged(members):
    """Where laplace reports ``in_validity`` (lambda p >= 20 at the start and the end), its
    rates are within 1e-2 of the numerical average (tests/test_laplace.py), so over a short
    run the changes of a, p, e and the perigee radius agree with the averaged model's to 1e-2
    relative (measured: 2.5e-4 at most over 256 members). Outside, it is flagged: there it
    errs by up to 270 % in the same sample (test_edge_cases.py shows worse)."""
    la = run_members("laplace", members)
    av = run_members("averaged", members)
    x0, xl, xa = initial_elements(la), final_elements(la), final_elements(av)
    inside = la["in_validity"] & (la["status_name"] == "stopped") & (av["status_name"] == "stopped")
    assert inside.sum() >= 5
    for k in ("a", "p", "e", "rp"):
        d_av, d_la = xa[k] - x0[k], xl[k] - x0[k]
        scale = np.maximum(x0[k], 1e-3)
        bad = inside & ~(np.abs(d_la - d_av) <= 1e-2 * np.abs(d_av) + ROUND * scale)
        assert not bad.any(), _fail(la, bad, f"laplace in its validity off in {k}")


FIELDS_COMPARED = ("status", "revolutions", "t_hours", "e", "p_km", "rp_km", "sigma_deg",
                   "i_deg", "node_deg", "omega_deg", "lambda_p_min", "in_validity")


def _same(a, b, i, j):
    """Member i of a and j of b agree to 1e-12 relative; an angle to 1e-12 of a turn (it is
    known to round-off in a turn, not in its own size: a line of apsides that stays near 0
    under (2.9), by (2.4), differs by 5e-12 deg of 7e-6 deg between two batches)."""
    for f in FIELDS_COMPARED:
        x, y = np.asarray(a[f][i], dtype=float), np.asarray(b[f][j], dtype=float)
        atol = 1e-12 * 360.0 if f.endswith("_deg") else 0.0
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=atol, equal_nan=True, err_msg=f)


@pytest.mark.parametrize("model", ["exact", "averaged", "laplace", "analytic"])
@TWO
@given(data=st.data())
def test_batch_members_are_independent(model, data):
    """Batched equals looped: a member's result does not depend on the rest of the batch.

    Each member is compared with itself in the batch reversed and in a batch made only of
    copies of it (then the vmapped loops run exactly as long as that member needs, as a
    single run does). The same compiled function serves all three, so this costs no
    compilation. The vmapped against the unbatched code (``run``) is compared in
    tests/test_batch.py (exact), tests/test_models.py (averaged; laplace shares its
    propagator) and tests/test_study.py (analytic).
    """
    members = data.draw(batches_e if model == "analytic" else batches)
    _independent(lambda ms: run_members(model, ms), members,
                 "t_hours" if model == "analytic" else "revolutions")


def _independent(run, members, key):
    """Each member against itself in the batch reversed, and the longest and shortest (by
    ``key``) against a batch of copies of themselves."""
    res = run(members)
    rev = run(members[::-1])
    for i in range(N):
        _same(res, rev, i, N - 1 - i)
    for i in {int(np.argmax(res[key])), int(np.argmin(res[key]))}:
        alone = run([members[i]] * N)
        _same(res, alone, i, 0)


# --- the other static configurations: lift controls, the piecewise atmosphere, the solvers ---
#
# Each variant of tests/_hardening.py (VARIANTS) is one more compiled batched function: the
# exact model with RK4, the switched lift (2.1) and the piecewise-exponential atmosphere; the
# exact model with the adaptive solver and the law (2.9) (no lateral force: a smaller program);
# the averaged model with (2.1) and the piecewise atmosphere. Under a control the lift is
# +-c1 (vehicle.c1 varies, cy = 0).

#: One member of a variant. e0 >= 0.01: the laws switch at the osculating perigee and apogee,
#: which a circular orbit lacks (from e0 = 0 the switch follows a line of apsides that turns
#: by degrees a pass, and the inequalities of _check_switched_lift need not hold: measured
#: 5e-7 in r_a with (2.1)); e0 = 0 is in EXACT_SWITCHED for the contract alone.
member_switched = st.fixed_dictionaries({
    "orbit.e0": st.floats(0.01, 0.95),
    "orbit.hp0_km": st.floats(120.0, 700.0),
    "orbit.sigma0_deg": _angle,
    "orbit.theta0_deg": _angle,
    "orbit.i0_deg": st.floats(1.0, 179.0),
    "orbit.node0_deg": _angle,
    "atmosphere.H_km": st.floats(5.0, 80.0),  # the piecewise atmosphere ignores it
    "vehicle.eps": st.floats(-7.0, -3.0).map(lambda x: 10.0**x),
    "vehicle.cx": st.floats(0.0, 2.0),
    "vehicle.c1": _maybe_zero(st.floats(0.0, 2.0)),
    "vehicle.cn": _maybe_zero(st.floats(-1.0, 1.0)),
    "stop.days": st.floats(0.2, 3.0),
})

#: Members every batch of a variant holds: no force; the switched lift alone (twice); the
#: lateral force alone; drag to re-entry with c1 = 0, twice (they hold the Newton steps that
#: put the pass's ends on the perigee as e falls: diverging, they give NaN, "invalid", at
#: e0 = 0.02, and at e0 = 0.05 an orbit that gains 5 % in a); drag and lift; a start just
#: after perigee inside a wide drag arc (e0 0.9, theta0 89.5 deg: a propagator that goes back
#: to that perigee with one RK4 step raises a by 4e-8 with no lift at all); then decays under
#: the law at six eccentricities.
FIXED_SWITCHED = [
    {"vehicle.eps": 0.0, "orbit.e0": 0.3, "vehicle.c1": 1.0, "stop.days": 2.0},
    {"vehicle.cx": 0.0, "vehicle.c1": 1.5, "vehicle.cn": 0.7, "vehicle.eps": 1e-3,
     "orbit.hp0_km": 150.0, "orbit.e0": 0.1},
    {"vehicle.cx": 0.0, "vehicle.c1": 0.8, "vehicle.eps": 3e-4, "orbit.hp0_km": 130.0,
     "orbit.e0": 0.5, "orbit.theta0_deg": 300.0},
    {"vehicle.cx": 0.0, "vehicle.c1": 0.0, "vehicle.cn": -1.0, "vehicle.eps": 1e-3,
     "orbit.hp0_km": 150.0, "orbit.e0": 0.05},
    {"vehicle.cx": 1.0, "vehicle.c1": 0.0, "vehicle.eps": 1e-3, "orbit.hp0_km": 140.0,
     "orbit.e0": 0.02, "stop.days": 3.0},
    {"vehicle.cx": 1.0, "vehicle.c1": 0.0, "vehicle.eps": 1e-3, "orbit.hp0_km": 140.0,
     "orbit.e0": 0.05, "stop.days": 3.0},
    {"vehicle.cx": 1.5, "vehicle.c1": 1.0, "vehicle.eps": 3e-4, "orbit.e0": 0.4},
    {"orbit.e0": 0.9012, "orbit.hp0_km": 410.18, "orbit.sigma0_deg": 163.2,
     "orbit.theta0_deg": 89.46, "vehicle.eps": 4.294e-5, "vehicle.cx": 0.2931, "vehicle.c1": 0.0,
     "vehicle.cn": 0.0, "stop.days": 1.6267},
] + [
    {"orbit.e0": e0, "orbit.hp0_km": hp, "vehicle.eps": eps, "vehicle.c1": 1.0,
     "orbit.theta0_deg": th, "stop.days": days}
    for e0, hp, eps, th, days in ((0.01, 250.0, 1e-4, 0.0, 2.0), (0.05, 200.0, 1e-4, 90.0, 1.3),
                                  (0.2, 180.0, 3e-4, 200.0, 2.7), (0.5, 200.0, 1e-3, 300.0, 1.1),
                                  (0.8, 150.0, 1e-4, 30.0, 2.2), (0.95, 200.0, 1e-3, 180.0, 3.0))
]

#: For the exact model only: a circular start under the law, whose switch then lags the
#: turning line of apsides by degrees (Newton steps that put the pass's ends on the perigee and
#: apogee can carry the state past the time stop, 2 minutes late; contract only); a
#: re-entry under drag and lift, e falling to 0. Not for the averaged model: there (2.1) holds
#: e at 0 by chattering about it once it gets there, and the run ends at the solver's step
#: limit (4096 steps, which the whole batch then waits for).
EXACT_SWITCHED = [
    {"orbit.e0": 0.0, "orbit.hp0_km": 160.79, "orbit.sigma0_deg": 312.79,
     "orbit.theta0_deg": 228.27, "orbit.i0_deg": 89.39, "orbit.node0_deg": 58.88,
     "vehicle.eps": 1.871e-6, "vehicle.cx": 1.4218, "vehicle.c1": 1.0149, "vehicle.cn": -0.8145,
     "stop.days": 0.75226},
    {"vehicle.cx": 1.0, "vehicle.c1": 1.0, "vehicle.eps": 1e-3, "orbit.hp0_km": 130.0,
     "orbit.e0": 0.02, "stop.days": 3.0},
]


def switched_batches(variant):
    model, static = VARIANTS[variant]
    keys = set(varied("time", static))
    fixed = FIXED_SWITCHED + (EXACT_SWITCHED if model == "exact" else [])
    return st.lists(member_switched, min_size=N - len(fixed), max_size=N - len(fixed)).map(
        lambda drawn: [{k: v for k, v in m.items() if k in keys} for m in fixed + drawn])


def _check_switched_lift(control, res):
    """The physics under the switched laws, member by member.

    The lift does no work (a kept), and by the module docstring of satdrag_jax.control its
    share of the perigee rate is ``-eps rho V sqrt(p) Cy sin(theta) / (1 + e cos(theta))``:
    under (2.1), ``Cy = -C1 sign(sin theta)``, it is >= 0 at every instant, and so its share
    of ``d r_a = 2 da - d r_p`` is <= 0; (2.9) flips both. Drag lowers both radii (module
    docstring). Hence at every instant, with drag or without: (2.1) never raises r_a, (2.9)
    never raises r_p; with the lift alone (cx = 0) a stays, (2.1) never lowers r_p and (2.9)
    never lowers r_a. For the averaged model each holds at every quadrature node of the
    averaged rates. Slack: ROUND with no lift (c1 = 0); with lift the solver's error in the
    invariant a as well, INVARIANT (the exact model's truncation, measured 2e-14 over these
    batches; for the averaged model 1e-10 is the absolute tolerance of its solver, 1e-3
    averaged_rtol, in units of r1 < r).
    """
    x0, x1 = initial_elements(res), final_elements(res)
    eps, cx, c1 = (res[f"in:vehicle.{k}"] for k in ("eps", "cx", "c1"))
    moving = (eps > 0.0) & (x0["e"] > 0.0)  # e0 = 0: see member_switched
    lifted = c1 > 0.0
    slack = np.where(lifted, INVARIANT, ROUND)
    drag = moving & (cx > 0.0)
    bad = drag & ~(x1["a"] <= x0["a"] * (1.0 + slack))
    assert not bad.any(), _fail(res, bad, "drag raised the semi-major axis")
    down, up = ("ra", "rp") if control == "perigee-raise" else ("rp", "ra")
    bad = moving & ~(x1[down] <= x0[down] * (1.0 + slack))
    assert not bad.any(), _fail(res, bad, f"{control} raised {down}")
    for k in ("ra", "rp"):  # c1 = 0: ballistic
        bad = drag & ~lifted & ~(x1[k] <= x0[k] * (1.0 + ROUND))
        assert not bad.any(), _fail(res, bad, f"drag with c1 = 0 raised {k}")
    alone = moving & (cx == 0.0)
    bad = alone & ~(np.abs(x1["a"] / x0["a"] - 1.0) <= INVARIANT)
    assert not bad.any(), _fail(res, bad, "the switched lift / lateral force changed a")
    bad = alone & ~(x1[up] >= x0[up] * (1.0 - INVARIANT))
    assert not bad.any(), _fail(res, bad, f"{control} alone lowered {up}")
    for k in ("p", "e"):
        bad = alone & ~lifted & ~(np.abs(x1[k] - x0[k]) <= INVARIANT * np.maximum(x0[k], 1e-3))
        assert not bad.any(), _fail(res, bad, f"the lateral force alone changed {k}")
    # Not vacuous: the lift alone moves the perigee (by 1e-3 relative in FIXED_SWITCHED), drag
    # lowers a.
    assert (alone & lifted & (np.abs(x1[up] / x0[up] - 1.0) > 1e-6)).any()
    assert (drag & (x1["a"] / x0["a"] - 1.0 < -1e-6)).any()


@pytest.mark.parametrize("variant", list(VARIANTS))
@FEW
@given(data=st.data())
def test_physics_under_controls_atmospheres_solvers(variant, data):
    """test_physics's contract, eps = 0 and drag checks, and the switched laws' own
    inequalities (_check_switched_lift), for each variant of tests/_hardening.py, the time
    stops of every solver exact."""
    model, static = VARIANTS[variant]
    res = run_members(model, data.draw(switched_batches(variant)), static)
    _check_contract(model, res)
    _check_physics_free(res)
    _check_switched_lift(dict(static)["vehicle.control"], res)


@pytest.mark.parametrize("variant", list(VARIANTS))
@settings(SETTINGS, max_examples=1)
@given(data=st.data())
def test_variant_batch_members_are_independent(variant, data):
    """Batched equals looped for the variants: as test_batch_members_are_independent."""
    model, static = VARIANTS[variant]
    members = data.draw(switched_batches(variant))
    _independent(lambda ms: run_members(model, ms, static), members, "revolutions")


def test_adaptive_time_stop_inside_a_drag_arc_is_exact():
    """A time stop that falls inside a drag arc, adaptive solver, law (2.9) (a member from the
    variant's random draws; with c1 = 0 it behaves alike, so the case is the time stop's, not
    the lift's). The same segment with the time stop function alone as the event ends exactly
    on it."""
    model, static = VARIANTS["adaptive-lower"]
    m = {"orbit.e0": 0.2094362124428124, "orbit.hp0_km": 465.28661355130964,
         "orbit.sigma0_deg": 195.87831944633874, "orbit.theta0_deg": 237.08875061073923,
         "orbit.i0_deg": 21.469461555918326, "orbit.node0_deg": 45.46602573727573,
         "atmosphere.H_km": 78.16456178119681, "vehicle.eps": 0.00019284405642589045,
         "vehicle.cx": 1.6551146301909996, "vehicle.c1": 1.9212955200358284,
         "stop.days": 1.7675807544918392}
    res = run_members(model, [m], static)
    assert res["status_name"][0] == "stopped"
    assert abs(res["t_hours"][0] / (24.0 * m["stop.days"]) - 1.0) <= 1e-12, res["t_hours"][0]

