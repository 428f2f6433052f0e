"""Section 4: motion about the centre of mass, resonances and stationary regimes.

The exact coupled system (1.5)-(1.8), (4.1)-(4.4) against the averaged systems (4.8)-(4.10),
(4.14), the stationary regimes (4.12)-(4.13), the regime classification and the command line.
Orbit of the built-in attitude scenarios: e0 = 0.2, perigee at r1 = 6520 km, H = 20 km
(lambda = 65.2), starting at apogee.
"""

import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import satdrag_jax as sd
from satdrag_jax.atmosphere.laws import Exponential
from satdrag_jax.cli import main
from satdrag_jax.dynamics import attitude as dyn
from satdrag_jax.integrate.rk4 import rk4_segment
from satdrag_jax.propagators import attitude as att

P0, E0, H0 = 1.2, 0.2, 20.0 / 6520.0
B_CAPTURE = 6.25  # b of attitude-resonance-1: C2 = 2.13, two stationary regimes
STEPS = 256  # RK4 steps per revolution: converged to 1e-10 in gamma for this orbit


def _setup(kappa, b=B_CAPTURE, **over):
    """attitude-resonance-1 at another kappa, with b fixed (eps = kappa^2 / b), eq. (4.1)."""
    values = {"attitude.kappa": kappa, "vehicle.eps": kappa**2 / b,
              "attitude.steps_per_rev": STEPS}
    values.update(over)
    return att.setup("attitude-resonance-1", **values)


def _start_at(kappa, x0, **over):
    """A set-up starting at x = sigma - gamma = x0 with d gamma / d tau = 0 (s = n = 1)."""
    st = _setup(kappa, **over)
    phi0 = st.sigma0 - x0 + st.m0  # gamma = phi - M
    return _setup(kappa, **over, **{"attitude.phi0_deg": math.degrees(phi0)})


def _slope(kappas, errors):
    return np.polyfit(np.log(kappas), np.log(errors), 1)[0]


# --- the averaged right-hand sides against the exact ones -----------------------------------

@functools.partial(jax.jit, static_argnums=3)
def _periods(y0, L0, prm, steps, L1):
    return rk4_segment(dyn.rates_longitude, L0, L1, y0, steps, prm).y


@pytest.mark.parametrize("n, s", [(1, 1), (2, 1), (1, 2), (3, 2), (1, 3)])
def test_averaged_rates_are_the_average_of_the_exact_rates(n, s):
    """(4.8): over one period 2 pi s in M with the slow variables frozen (kappa = 1e-4), the
    exact changes of z and q over the period equal the averaged rates. kappa = 1e-4 moves x by
    ~1e-7 over the period and eps = kappa^2 / b the orbit by ~1e-8: hence 1e-5. The sign the
    paper prints for C1 (Cx0 - C1 cos 2x) would be off by 5 to 80 per cent here."""
    kappa, b, f, cx0, c1 = 1e-4, 6.25, -1.0, 1.0, 0.3
    atm = Exponential(h=jnp.asarray(H0))
    res = dyn.resonance_coefficients(P0, E0, atm, n, s)
    omega0 = float(dyn.mean_motion(P0, E0))
    big_omega = n * omega0 / s
    prm = dyn.AttitudeParams(*(jnp.asarray(v) for v in (kappa, f, cx0, c1, big_omega,
                                                          kappa**2 / b)), atm)
    sigma = 0.3
    for x0 in (0.0, 0.7, 2.0, -2.6):
        phi0 = sigma - x0 + n * math.pi / s  # start at apogee, M0 = pi
        y0 = jnp.array([P0, E0 * math.cos(sigma), E0 * math.sin(sigma), 0, 0, 0, 0, 0.0, phi0])
        L0 = sigma + math.pi
        y1 = _periods(y0, jnp.asarray(L0), prm, 1536, jnp.asarray(L0 + 2 * math.pi * s))
        t = float(y1[3])
        e1, p1 = float(jnp.hypot(y1[1], y1[2])), float(y1[0])
        dz = float(y1[dyn.Z]) / t
        dq = (n * float(dyn.mean_motion(p1, e1)) / s - big_omega) / kappa / t
        want_z = -kappa * f * float(res.a1) * math.cos(x0)
        want_q = kappa / b * (cx0 * float(res.a0) + c1 * float(res.a2) * math.cos(2 * x0))
        printed_q = kappa / b * (cx0 * float(res.a0) - c1 * float(res.a2) * math.cos(2 * x0))
        assert abs(dz - want_z) <= 1e-5 * kappa * float(res.a1 if s == 1 else res.a0)
        assert dq == pytest.approx(want_q, rel=1e-5)
        if s <= 2 and abs(math.cos(2 * x0)) > 0.1:
            assert abs(printed_q / want_q - 1) > 0.05


def test_second_order_forms_follow_from_4_8():
    """(4.9)/(4.10) is d/dtau of dgamma/dtau = kappa (z - q) under (4.8); (4.14) is its
    1/b = 0 limit; phase_potential is minus the integral of x'' = -gamma''."""
    for s_ in (1, 2, 3):
        st = _setup(0.02, **{"attitude.s": s_})
        args = st.averaged_args()
        for gamma in (-2.0, 0.3, 1.7):
            w = jnp.array([0.4, -0.1, gamma, 0.0])
            r = dyn.averaged_rates(0.0, w, args)
            want = args.kappa * (r[dyn.AZ] - r[dyn.AQ])
            assert float(dyn.gamma_acceleration(gamma, args)) == pytest.approx(float(want),
                                                                              rel=1e-13)
            x = float(args.sigma) - gamma
            du = jax.grad(dyn.phase_potential)(jnp.asarray(x), args)
            assert float(du) == pytest.approx(float(want), rel=1e-12)  # U' = -x'' = gamma'
        limit = args._replace(inv_b=jnp.asarray(0.0))
        acc = dyn.simplified_rates(0.0, jnp.array([0.3, 0.0]), limit)[1]
        assert float(acc) == pytest.approx(float(dyn.gamma_acceleration(0.3, limit)), rel=1e-13)


def test_laplace_coefficients_are_the_leading_term_of_the_averages():
    """(4.8) as printed is the Laplace leading term: its relative error falls like 1/lambda."""
    lams, errs = [], []
    for h_km in (40.0, 20.0, 10.0, 5.0):
        atm = Exponential(h=jnp.asarray(h_km / 6520.0))
        quad = dyn.resonance_coefficients(P0, E0, atm, 1, 1)
        lap = dyn.resonance_coefficients(P0, E0, atm, 1, 1, method="laplace")
        lams.append(E0 * 6520.0 / h_km)
        errs.append([abs(float(lap[i] / quad[i]) - 1.0) for i in (1, 2, 3)])
    errs = np.array(errs)
    for j in range(3):
        assert _slope(lams, errs[:, j]) == pytest.approx(-1.0, abs=0.1)
    assert errs.max() < 5e-3


def test_no_average_of_z_without_a_main_resonance():
    """Non-resonant and s >= 2: the mean of dz/dtau over phi (or over 2 pi s in M) is zero."""
    atm = Exponential(h=jnp.asarray(H0))
    for n, s in ((1, 2), (3, 2), (1, 3), (2, 5)):
        assert float(dyn.resonance_coefficients(P0, E0, atm, n, s).a1) == 0.0
    # Independent phases: average the exact rate over phi at fixed orbit points.
    prm = dyn.AttitudeParams(*(jnp.asarray(v) for v in (0.01, 1.0, 1.0, 0.3, 0.7, 1e-4)), atm)
    phis = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    ys = jnp.asarray([[P0, E0, 0.0, 0, 0, 0, 0, 0.0, ph] for ph in phis])
    rate = jax.jit(jax.vmap(lambda y, L: dyn.rates_tau(L, y, prm)[dyn.Z], in_axes=(0, None)))
    for L in (0.0, 0.05, 0.2, -0.1):
        dz = rate(ys, L)
        assert abs(float(jnp.mean(dz))) < 1e-14 * float(jnp.max(jnp.abs(dz)))


# --- averaged against exact over tau ~ 1/kappa ----------------------------------------------

KAPPAS = (0.04, 0.02, 0.01, 0.005)


@pytest.fixture(scope="module")
def scaling():
    """Exact and averaged runs of attitude-resonance-1 over kappa tau = 10 for several kappa."""
    out = []
    for kappa in KAPPAS:
        st = _setup(kappa, **{"attitude.span_kappa_tau": 10.0})
        ex = att.integrate_exact(st)
        av = att.integrate_averaged(st, float(ex["tau"][-1]))
        out.append((st, ex, av))
    return out


def test_averaged_follows_exact_to_order_kappa(scaling):
    """The first approximation: exact minus averaged (gamma, z, q and the mean-anomaly
    perturbation dM) is O(kappa) over tau ~ 1/kappa. Measured log-log slope 1.00-1.04 (the
    pairwise slopes 1.07, 1.03, 1.01 approach 1 as the O(kappa^2) remainder dies out), so
    the window 1 +- 0.1; and the error stays below 0.1 kappa (measured <= 0.09 kappa)."""
    errors = {k: [] for k in ("gamma", "z", "q", "dM")}
    for st, ex, av in scaling:
        for k, errs in errors.items():
            errs.append(np.max(np.abs(ex[k] - np.interp(ex["tau"], av["tau"], av[k]))))
        # Over kappa tau = 10 the motion itself is O(1): the agreement is not trivial.
        assert np.ptp(ex["gamma"]) > 0.3 and np.ptp(ex["q"]) > 0.1
    for k, errs in errors.items():
        assert _slope(KAPPAS, errs) == pytest.approx(1.0, abs=0.1), (k, errs)
        assert max(e / kappa for e, kappa in zip(errs, KAPPAS)) < 0.2, (k, errs)
    assert max(e / k for e, k in zip(errors["gamma"], KAPPAS)) < 0.1


def test_mean_anomaly_perturbation_4_11(scaling):
    """(4.11): the double integral along the averaged gamma equals the dM of the averaged
    system (to the trapezoidal error, here < 1e-8 rad), and the exact dM to O(kappa): the end
    values differ by 0.16 kappa at each kappa (the scaling test has the slope), so 0.25 kappa."""
    for st, ex, av in scaling:
        dm = np.asarray(dyn.mean_anomaly_perturbation(jnp.asarray(av["tau"]),
                                                      jnp.asarray(av["gamma"]), av["args"]))
        assert np.max(np.abs(dm - av["dM"])) < 1e-8
        assert np.max(np.abs(ex["dM"])) > 1e-2  # a real perturbation
        assert abs(ex["dM"][-1] - dm[-1]) < 0.25 * st.kappa


def test_no_recompilation_when_only_values_change(scaling):
    before = att.exact_history._cache_size()
    st = _setup(0.03, b=5.0, **{"attitude.span_kappa_tau": 3.0, "attitude.f": -1})
    att.integrate_exact(st)
    att.integrate_averaged(st)
    assert att.exact_history._cache_size() == before


# --- stationary regimes and their stability --------------------------------------------------

def _numeric_regimes(cx0, c1, c2):
    """Roots of Cx0 + C1 cos 2x + C2 cos x on (-pi, pi] by bracketing; stable where G' < 0."""

    def g(x):
        return cx0 + c1 * np.cos(2 * x) + c2 * np.cos(x)

    xs = np.linspace(-math.pi, math.pi, 20001)
    gs = g(xs)
    roots = [brentq(g, a, b, xtol=1e-14) for a, b, ga, gb in zip(xs, xs[1:], gs, gs[1:])
             if ga * gb < 0]
    roots = [math.pi if r <= -math.pi + 1e-12 else r for r in roots]

    def dg(x):
        return -2 * c1 * np.sin(2 * x) - c2 * np.sin(x)

    return sorted(roots), [bool(dg(r) < 0) for r in sorted(roots)]


def _grid():
    rng = np.random.default_rng(4)
    cases = [(cx0, c1, c2) for cx0 in (0.5, 1.0, 2.0) for c1 in (0.0, 0.2, 0.45, 0.9)
             for c2 in (-4.0, -2.3, -1.5, -0.6, 0.6, 1.5, 2.3, 4.0)]
    cases += [tuple(v) for v in rng.uniform([0.1, 0.0, -5.0], [3.0, 2.0, 5.0], size=(200, 3))]
    good = []
    for cx0, c1, c2 in cases:  # leave out tangencies, where a bracketing search cannot see roots
        disc = c2 * c2 - 8 * c1 * (cx0 - c1)
        if c1 > 0 and abs(disc) < 1e-3:
            continue
        if min(abs(cx0 + c1 - c2), abs(cx0 + c1 + c2)) < 1e-3:
            continue
        good.append((cx0, c1, c2))
    return good


def test_stationary_regimes_match_numerical_roots_of_4_12():
    found = 0
    for cx0, c1, c2 in _grid():
        got = dyn.stationary_regimes(cx0, c1, c2)
        roots, stable = _numeric_regimes(cx0, c1, c2)
        assert [r["x_rad"] for r in got] == pytest.approx(roots, abs=1e-9), (cx0, c1, c2)
        assert [r["stable"] for r in got] == stable, (cx0, c1, c2)
        found += len(roots)
    assert found > 100


def test_printed_root_formula_and_existence_conditions():
    """The paper's (4.12), Cx0 - C1 cos 2x + C2 cos x = 0, is our equation with -C1. Its roots
    are c = (C2 +- sqrt(C2^2 + 8 C1 (Cx0 + C1))) / (4 C1): the printed '(Cx0 - C1)' under the
    root is the misprint; the printed conditions 'exist if Cx0 - C1 < -+C2' hold."""
    for cx0, c1, c2 in ((1.0, 0.3, -2.5), (1.0, 0.3, 2.5), (1.0, 0.5, 0.8), (2.0, 0.4, -3.0)):
        got = sorted(math.cos(r["x_rad"]) for r in dyn.stationary_regimes(cx0, -c1, c2))
        sq = math.sqrt(c2 * c2 + 8 * c1 * (cx0 + c1))
        plus, minus = (c2 + sq) / (4 * c1), (c2 - sq) / (4 * c1)
        want = [c for c, exists in ((plus, cx0 - c1 < -c2), (minus, cx0 - c1 < c2)) if exists]
        assert all(abs(c) <= 1 for c in want)
        # each c gives x = +-arccos(c): two regimes
        assert got == pytest.approx(sorted(want + want), abs=1e-12)
        misprint = (c2 + math.sqrt(c2 * c2 + 8 * c1 * (cx0 - c1))) / (4 * c1)
        assert all(abs(misprint - c) > 1e-3 for c in got)


@pytest.mark.parametrize("f", [1, -1])
def test_integration_confirms_the_stability_of_4_13(f):
    """Exact runs (kappa = 0.04, kappa tau = 25, about 0.7 of a small oscillation and 4.5
    e-foldings at the saddle) started 0.15 rad off each stationary regime with d gamma/d tau =
    0: off a centre x stays within 0.15 + 0.02 (the averaging error at this kappa, measured
    0.007) of it; off a saddle it leaves by more than 1 rad."""
    kappa = 0.04
    st = _setup(kappa, **{"attitude.f": f})
    _, c1p, c2 = (float(v) for v in dyn.phase_coefficients(st.averaged_args()))
    regs = dyn.stationary_regimes(st.cx0, c1p, c2)
    assert sorted(r["stable"] for r in regs) == [False, True]
    for reg in regs:
        for d in (0.15, -0.15):
            s2 = _start_at(kappa, reg["x_rad"] + d, **{"attitude.f": f,
                                                       "attitude.span_kappa_tau": 25.0})
            ex = att.integrate_exact(s2)
            dev = np.max(np.abs(s2.sigma0 - ex["gamma"] - reg["x_rad"]))
            regime, _ = att.classify(reg["x_rad"] + d, 0.0, s2.averaged_args())
            if reg["stable"]:
                assert dev < 0.17
                assert regime == "oscillation"
            else:
                assert dev > 1.0


@pytest.mark.parametrize("f", [1, -1])
def test_4_14_regimes_perpendicular_to_the_apsides(f):
    """eps ~ kappa^3 (eps = kappa^3, b = 1/kappa), eq. (4.14): gamma = sigma + pi/2 is stable
    for f < 0 and gamma = sigma + 3 pi/2 for f > 0, by exact integration from 0.15 rad off.
    With b finite the drag term of (4.9) shifts the centre by
    kappa (Cx0 a0 - C1 a2) / a1 = O(kappa), so the stable run stays within 0.15 plus twice
    that shift plus 2 kappa; the unstable run leaves by more than 1.5 rad."""
    kappa = 0.02
    over = {"attitude.f": f, "attitude.span_kappa_tau": 25.0}
    st = _setup(kappa, b=1.0 / kappa, **over)
    res = st.averaged_args().res
    shift = kappa * (st.cx0 * float(res.a0) - st.c1 * float(res.a2)) / float(res.a1)
    for offset, stable in ((math.pi / 2, f < 0), (1.5 * math.pi, f > 0)):
        x_reg = -offset  # x = sigma - gamma
        s2 = _start_at(kappa, x_reg - 0.15, b=1.0 / kappa, **over)
        ex = att.integrate_exact(s2)
        dev = np.max(np.abs(ex["gamma"] - (s2.sigma0 + offset)))
        if stable:
            assert dev < 0.15 + 2 * abs(shift) + 2 * kappa
            # and (4.14) itself follows the exact motion to O(kappa)
            ws = np.asarray(att.averaged_history(jnp.array([s2.gamma0, 0.0]),
                                                 jnp.asarray(ex["tau"][-1]),
                                                 s2.averaged_args(), 4096, simplified=True))
            tau = np.linspace(0.0, ex["tau"][-1], ws.shape[0])
            assert np.max(np.abs(ex["gamma"] - np.interp(ex["tau"], tau, ws[:, 0]))) < 5 * kappa
        else:
            assert dev > 1.5
    regs = att.run_attitude("attitude-resonance-1", **{
        "attitude.kappa": kappa, "vehicle.eps": 0.0, "attitude.steps_per_rev": STEPS,
        "attitude.span_kappa_tau": 1.0, "attitude.f": f}).report["stationary_regimes"]
    assert {round(r["gamma_deg"]) % 360: r["stable"] for r in regs} == {90: f < 0, 270: f > 0}


def test_non_resonant_z_stays_within_order_kappa():
    """No resonance (1.618 rotations per revolution): the averaged dz/dtau is 0 and the exact
    max |z - z0| over kappa tau = 10 scales like kappa (slope 1 +- 0.1) while staying below
    0.5 kappa (measured 0.2 kappa)."""
    kappas, devs = (0.02, 0.01, 0.005), []
    for kappa in kappas:
        st = att.setup("attitude-nonresonant", **{"attitude.kappa": kappa,
                                                  "vehicle.eps": kappa**2,
                                                  "attitude.steps_per_rev": STEPS})
        ex = att.integrate_exact(st)
        devs.append(np.max(np.abs(ex["z"] - st.z0)))
    assert _slope(kappas, devs) == pytest.approx(1.0, abs=0.1)
    assert max(d / k for d, k in zip(devs, kappas)) < 0.5


# --- the regime classifier -------------------------------------------------------------------

def test_classify_the_phase_plane():
    st = _setup(0.01)
    args = st.averaged_args()
    a, c1p, c2 = (float(v) for v in dyn.phase_coefficients(args))
    centre = next(r["x_rad"] for r in dyn.stationary_regimes(st.cx0, c1p, c2) if r["stable"])
    regime, x_c = att.classify(centre + 0.5, 0.0, args)
    assert regime == "oscillation" and x_c == pytest.approx(centre, abs=2e-3)
    # Far from resonance in either direction: rotation (x' > 0, downhill) or passage (x' < 0).
    fast = 10 * math.sqrt(abs(a) * 10)
    assert att.classify(centre, fast, args)[0] == "rotation"
    assert att.classify(centre, -fast, args)[0] == "passage"
    # s = 2: no stationary regime, the tilt always wins
    st2 = att.setup("attitude-resonance-2")
    args2 = st2.averaged_args()
    assert att.classify(0.0, -1e-3, args2)[0] == "passage"
    assert att.classify(0.0, 1e-3, args2)[0] == "rotation"
    # observed regimes from samples
    t = np.linspace(0.0, 30.0, 400)
    assert att.observed_regime(np.sin(t), np.cos(t))[0] == "oscillation"
    assert att.observed_regime(-(t - 5) ** 2, -2 * (t - 5))[0] == "passage"
    assert att.observed_regime(t, np.ones_like(t))[0] == "rotation"
    assert att.observed_regime(0.1 * t, 0.1 * np.ones_like(t))[0] == "undetermined"


# --- scenarios and the command line ---------------------------------------------------------

def test_scenarios_without_attitude_are_unchanged():
    for name in sd.builtin_names():
        sc = sd.load_scenario(name)
        has = any(k.startswith("attitude.") for k in sc.values)
        assert has == name.startswith("attitude-"), name
        from satdrag_jax import params
        params.split(sc)  # float attitude keys ride along without breaking split
    sc = sd.load_scenario("paper-1", **{"attitude.kappa": 0.01, "attitude.rate0_rot_per_rev": 1.0})
    assert sc["attitude.f"] == 1 and sc["attitude.span_kappa_tau"] == 10.0
    sc = sd.load_scenario("attitude-resonance-1", **{"attitude.b": 4.0})
    assert "attitude.kappa" not in sc.values  # kappa and b are one exclusive group


def test_attitude_needs_the_exponential_atmosphere():
    """Section 4 is built on (1.3): another density law is a one-line error, not a crash."""
    from satdrag_jax.propagators import attitude

    with pytest.raises(sd.ScenarioError) as info:
        attitude.setup("attitude-resonance-1", **{"atmosphere.model": "msis"})
    assert "atmosphere.model" in str(info.value) and "exponential" in str(info.value)


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"attitude.f": 2}, ["attitude.f", "2", "-1, 1"]),
        ({"attitude.c1": 1.0}, ["attitude.c1", "below attitude.cx0"]),
        ({"attitude.kappa": 1.5}, ["attitude.kappa", "1.5", "(0.0, 1.0)"]),
        ({"attitude.s": 2, "attitude.n": 2}, ["coprime"]),
        ({"attitude.steps_per_rev": 63}, ["attitude.steps_per_rev", "even"]),
        ({"attitude.wobble": 1.0}, ["attitude.wobble", "unknown key"]),
    ],
)
def test_bad_attitude_values(overrides, words):
    with pytest.raises(sd.ScenarioError) as info:
        sd.load_scenario("attitude-resonance-1", **overrides)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize(
    "name, regime",
    [("attitude-resonance-1", "oscillation"), ("attitude-resonance-2", "passage"),
     ("attitude-nonresonant", "rotation")],
)
def test_cli_attitude_builtins(capsys, name, regime):
    assert main(["attitude", name, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["scenario"] == name and rep["status"] == "ok"
    assert rep["regime"] == regime and rep["regime_exact"] == regime
    if rep["mode"] == "resonance":
        dm = rep["dM_end_rad"]
        assert dm["formula_4_11"] == pytest.approx(dm["averaged"], rel=1e-7)  # trapezoid error
    else:
        assert rep["max_dz"] < 0.5 * rep["kappa"]


def test_cli_attitude_text_and_plot(capsys, tmp_path):
    png = tmp_path / "phase.png"
    argv = ["attitude", "attitude-resonance-1", "--plot", str(png),
            "--set", "attitude.span_kappa_tau=5", "--set", "attitude.steps_per_rev=256"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "centre" in out and "saddle" in out and str(png) in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv",
    [
        ["attitude", "paper-1"],
        ["attitude", "attitude-resonance-1", "--plot", "phase.jpg"],
        ["attitude", "attitude-resonance-1", "--plot", "/no/such/dir/phase.png"],
        ["attitude", "attitude-resonance-1", "--set", "attitude.f=0"],
        ["attitude", "attitude-resonance-1", "--set", "vehicle.cy=0.5"],
        ["attitude", "nowhere.toml"],
    ],
)
def test_cli_attitude_bad_input_exits_2_with_one_line(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("satdrag: error:") and "\n" not in err and "Traceback" not in err
