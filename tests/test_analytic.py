"""Tests of the closed forms in ``satdrag_jax.propagators.analytic``.

The closed forms come from the averaged systems (1.16)-(1.19), (2.2)-(2.3) and (3.2) by
expansions in the small parameter ``h = H / r1`` (or ``h^{1/2}``). The tests integrate those
averaged systems numerically (scipy's DOP853, tolerances far below every error measured) and
check that the closed forms converge to them at the order the expansion promises, measured as
a log-log slope over ``h, h/2, h/4``. A slope is asserted to within ``SLOPE_TOL`` of the
promised order: the first neglected term is smaller than the leading error by a further
factor ``h^{1/2} < 0.06`` (or ``h / e``), which moves a local slope by a few hundredths;
0.1 stays far from the neighbouring half-integer orders.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from satdrag_jax.propagators import analytic

# The paper's section-1 example (SEED-NOTES.md): p r1 = 9142 km, e0 = 0.4, perigee 10 km
# above r1 = 6520 km, H = 20 km, eps = 1e-3, Cx = 1, Cy = 0.
MU_KM3_S2 = 398600.4418
R1_KM = 6520.0
H0 = 20.0 / R1_KM
E0 = 0.4
RP0 = 9142.0 / (1.0 + E0) / R1_KM
EPS = 1.0e-3
CX = 1.0
E_END = 0.084685
SECONDS_PER_TAU = 1.0 / np.sqrt(MU_KM3_S2 / R1_KM**3)

SLOPE_TOL = 0.1
# DOP853 tolerances. Loosening rtol to 1e-11 moves the perigee change by < 2e-13 and tau by
# < 5e-10 relative, so at 1e-13 the numerical error is far below the smallest closed-form
# errors compared with it (2e-10 in the perigee change, 8e-7 relative in tau).
ODE_TOL = {"method": "DOP853", "rtol": 1e-13, "atol": 1e-18}


def rho0_of(h, rp0=RP0):
    """Initial perigee density over rho1 in the exponential atmosphere (1.3)."""
    return np.exp((1.0 - rp0) / h)


def tau_to_hours(tau):
    return tau * SECONDS_PER_TAU / 3600.0


def slope(errors, hs):
    """Log-log slopes of successive errors against h."""
    errors, hs = np.abs(np.asarray(errors)), np.asarray(hs)
    return np.diff(np.log(errors)) / np.diff(np.log(hs))


HS = H0 / np.array([1.0, 2.0, 4.0])


# --- the averaged systems, in numpy, with e as the independent variable -------------------


def averaged_ballistic(e_out, h, rp0=RP0, e0=E0, cx=CX, cy=0.0, eps=EPS):
    """Integrate (1.17)-(1.19) from e0: (perigee change, tau, sigma - sigma0) at e_out.

    ``rho2 = rho0 exp(-(rp - rp0)/h)``, ``p = rp (1 + e)``, ``lambda = e / h``; the state
    carries ``rp - rp0`` to keep its small value free of cancellation.
    """
    rho0 = rho0_of(h, rp0)

    def rhs(e, y):
        d = y[0]
        rp = rp0 + d
        p = rp * (1.0 + e)
        lam = e / h
        rho2 = rho0 * np.exp(-d / h)
        common = eps * rho2 * (1.0 - e * e) ** 1.5 / np.sqrt(2.0 * np.pi * lam)
        de = -2.0 * cx * common * (1.0 + e) / p * (1.0 + (3 * e * e - 4 * e - 3) / (8 * lam * p))
        drp = -cx * common / (lam * p) * (1.0 + 3.0 * (1 - 4 * e - e * e) / (8 * lam * p))
        dsig = -cy * common * (1.0 + e) / (p * e) * (1.0 + (3 * e * e + 4 * e - 3) / (8 * lam * p))
        return [drp / de, 1.0 / de, dsig / de]

    e_out = np.atleast_1d(e_out)
    sol = solve_ivp(rhs, [e0, e_out.min()], [0.0, 0.0, 0.0], t_eval=e_out, **ODE_TOL)
    assert sol.success
    return sol.y


def lift_de_dtau(e, d, h, c1, rp0=RP0, cx=CX, eps=EPS):
    """Right-hand side of (2.2) at perigee change ``d = rp - rp0``."""
    rp = rp0 + d
    p = rp * (1.0 + e)
    lam = e / h
    rho2 = rho0_of(h, rp0) * np.exp(-d / h)
    common = eps * rho2 * (1.0 - e * e) ** 1.5 / np.sqrt(2.0 * np.pi * lam)
    return -common * (1.0 + e) / p * (2 * cx + 2 * (1 - e) * c1 / np.sqrt(2 * np.pi * lam * p))


def lift_drp_dtau(e, d, h, c1, rp0=RP0, cx=CX, eps=EPS):
    """Right-hand side of (2.3) at perigee change ``d = rp - rp0``."""
    rp = rp0 + d
    p = rp * (1.0 + e)
    lam = e / h
    rho2 = rho0_of(h, rp0) * np.exp(-d / h)
    common = eps * rho2 * (1.0 - e * e) ** 1.5 / np.sqrt(2.0 * np.pi * lam)
    return -common * (
        cx / (lam * p) - c1 * (1.0 + e * e / (lam * p)) * np.sqrt(2.0 / (np.pi * lam * p))
    )


def averaged_lift(e_out, h, c1, dense=False, **tol):
    """Integrate (2.2)-(2.3) from E0: the solution, with (perigee change, tau) at e_out."""

    def rhs(e, y):
        de = lift_de_dtau(e, y[0], h, c1)
        return [lift_drp_dtau(e, y[0], h, c1) / de, 1.0 / de]

    e_out = np.atleast_1d(e_out)
    sol = solve_ivp(
        rhs, [E0, e_out.min()], [0.0, 0.0], t_eval=e_out, dense_output=dense, **(tol or ODE_TOL)
    )
    assert sol.success
    return sol


def averaged_lateral(e_out, h, i0, omega0, node0, cn, rp0=RP0, e0=E0, cx=CX):
    """Integrate (3.2) with (1.17), (1.19) from e0: (i, node, omega) at e_out."""

    def rhs(e, y):
        d, inc, _, omega = y
        rp = rp0 + d
        p = rp * (1.0 + e)
        lam = e / h
        b17 = 1.0 + (3 * e * e - 4 * e - 3) / (8 * lam * p)
        b32 = 1.0 + (3 * e * e - 8 * e - 3) / (8 * lam * p)
        b19 = 1.0 + 3.0 * (1 - 4 * e - e * e) / (8 * lam * p)
        # (3.2) and (1.19) over (1.17): the common factor eps rho2 (1-e^2)^{3/2} / sqrt(2 pi
        # lambda) cancels.
        de = -2.0 * cx * (1.0 + e) / p * b17
        di = cn * np.cos(omega) / p * b32
        dnode = cn * np.sin(omega) / (p * np.sin(inc)) * b32
        drp = -cx / (lam * p) * b19
        return [drp / de, di / de, dnode / de, -np.cos(inc) * dnode / de]

    e_out = np.atleast_1d(e_out)
    sol = solve_ivp(rhs, [e0, e_out.min()], [0.0, i0, node0, omega0], t_eval=e_out, **ODE_TOL)
    assert sol.success
    return sol.y[1:]


# --- dtype, paper figures ------------------------------------------------------------------


def test_float64_outputs():
    h, rho0 = H0, rho0_of(H0)
    outs = [
        analytic.perigee_radius(0.2, E0, RP0, h),
        analytic.perigee_radius(0.2, E0, RP0, h, first_order=True),
        analytic.apsidal_angle(0.2, E0, 0.1, RP0, h, CX, 0.5),
        analytic.perigee_density(0.2, E0, rho0, RP0, h),
        analytic.duration(0.2, E0, RP0, rho0, h, EPS, CX),
        analytic.duration(0.2, E0, RP0, rho0, h, EPS, CX, first_order=True),
        analytic.lift_threshold(0.2, 1.2, h, CX),
        analytic.perigee_radius_lift(0.2, E0, RP0, h, CX, 1.0),
        analytic.duration_lift(0.2, E0, RP0, rho0, h, EPS, CX, 1.0),
        analytic.duration_lift(0.2, E0, RP0, rho0, h, EPS, CX, 1.0, paper_form=True),
        analytic.lateral_phase(0.2, E0, RP0, h, CX, 0.5),
        analytic.lateral_inclination(0.2, E0, 0.8, 0.5, RP0, h, CX, 0.5),
        analytic.lateral_argument_of_perigee(0.2, E0, 0.8, 0.5, RP0, h, CX, 0.5),
        analytic.lateral_node(0.2, E0, 0.8, 0.5, 0.3, RP0, h, CX, 0.5),
        analytic.lateral_inclination_particular(0.2, E0, 0.8, RP0, h, CX, 0.5),
    ]
    for out in outs:
        assert out.dtype == jnp.float64


def test_paper_section1_perigee_loss():
    """(1.23) at e = 0.084685: the paper prints 13.094 km (its exact run: 13.120 km)."""
    rp = analytic.perigee_radius(E_END, E0, RP0, H0)
    loss_km = R1_KM * (RP0 - rp)
    assert abs(loss_km - 13.094) < 0.01


def test_paper_section1_duration():
    """(1.26) at e = 0.084685: the paper prints 1256.708 h (its exact run: 1256.695 h).

    We get 1257.39 h (+0.055 %). The averaged system (1.17), (1.19), integrated numerically,
    gives 1257.41 h: the closed form agrees with the equations it solves to 2e-5, the O(h^2)
    it promises, so the 0.05 % gap to the printed figure is not in the quadrature (the printed
    J1 weight (1-e)^{1/2} would give 1256.19 h, -0.041 %).
    """
    tau = analytic.duration(E_END, E0, RP0, rho0_of(H0), H0, EPS, CX)
    hours = tau_to_hours(float(tau))
    assert abs(hours / 1256.708 - 1.0) < 1e-3
    _, tau_num, _ = averaged_ballistic(E_END, H0)
    # O(h^2) = 9.4e-6 relative, with the coefficient 1.8 measured by the slope test below.
    assert abs(float(tau) / tau_num[0] - 1.0) < 2.0 * H0**2


# --- section 1: convergence to the averaged system -----------------------------------------


@pytest.mark.parametrize("e", [0.2, E_END])
def test_section1_closed_forms_converge_at_promised_order(e):
    """(1.23) O(h^3), El'iasberg O(h^2); (1.26) O(h^2), El'iasberg O(h) relative; (1.24),
    (1.25) O(h^2), against (1.16)-(1.19) integrated numerically."""
    cy = 0.7
    errs = {k: [] for k in ("rp", "rp1", "tau", "tau1", "sigma", "rho")}
    for h in HS:
        d_num, tau_num, sig_num = (v[0] for v in averaged_ballistic(e, h, cy=cy))
        rho0 = rho0_of(h)
        rp = analytic.perigee_radius(e, E0, RP0, h)
        rp1 = analytic.perigee_radius(e, E0, RP0, h, first_order=True)
        errs["rp"].append(float(rp - RP0) - d_num)
        errs["rp1"].append(float(rp1 - RP0) - d_num)
        tau = analytic.duration(e, E0, RP0, rho0, h, EPS, CX)
        tau1 = analytic.duration(e, E0, RP0, rho0, h, EPS, CX, first_order=True)
        errs["tau"].append(float(tau) / tau_num - 1.0)
        errs["tau1"].append(float(tau1) / tau_num - 1.0)
        errs["sigma"].append(float(analytic.apsidal_angle(e, E0, 0.0, RP0, h, CX, cy)) - sig_num)
        rho = analytic.perigee_density(e, E0, rho0, RP0, h)
        errs["rho"].append(float(rho) / (rho0 * np.exp(-d_num / h)) - 1.0)
    expected = {"rp": 3, "rp1": 2, "tau": 2, "tau1": 1, "sigma": 2, "rho": 2}
    for key, order in expected.items():
        np.testing.assert_allclose(slope(errs[key], HS), order, atol=SLOPE_TOL, err_msg=key)
    # The second-order forms beat El'iasberg's at the paper's h.
    assert abs(errs["rp"][0]) < abs(errs["rp1"][0])
    assert abs(errs["tau"][0]) < abs(errs["tau1"][0])


def test_first_order_forms_differ_by_relative_O_h():
    """El'iasberg's forms drop exactly the O(h) relative terms: the relative difference is
    proportional to h (the ratio at h and h/2 is 2 up to round-off, ~1e-13 here)."""
    e = E_END

    def rel_diffs(h):
        rho0 = rho0_of(h)
        full = analytic.perigee_radius(e, E0, RP0, h) - RP0
        first = analytic.perigee_radius(e, E0, RP0, h, first_order=True) - RP0
        tau = analytic.duration(e, E0, RP0, rho0, h, EPS, CX)
        tau1 = analytic.duration(e, E0, RP0, rho0, h, EPS, CX, first_order=True)
        return np.array([float(full / first - 1.0), float(tau / tau1 - 1.0)])

    d1, d2 = rel_diffs(H0), rel_diffs(H0 / 2)
    np.testing.assert_allclose(d1 / d2, 2.0, rtol=1e-9)
    # On the paper's example: 0.93 % in the perigee loss, 0.36 % in the lifetime.
    np.testing.assert_allclose(d1, [0.0093149058, 0.0035576866], rtol=1e-8)


def test_perigee_radius_derivative_matches_1_20():
    """d(1.23)/de (jax.grad) against the right-hand side of (1.20) at rp(e): they differ by
    h^2 (...) (1/rp0 - 1/rp) = O(h^3), one order better than the O(h^2) asked for."""
    grad = jax.grad(analytic.perigee_radius)
    for e in (0.3, 0.1):
        diffs = []
        for h in HS:
            rp = analytic.perigee_radius(e, E0, RP0, h)
            rhs = h / (2 * e * (1 + e)) * (1 + h * (3 - 4 * e - 3 * e * e) / (4 * e * (1 + e) * rp))
            diffs.append(float(grad(e, E0, RP0, h) - rhs))
        np.testing.assert_allclose(slope(diffs, HS), 3.0, atol=SLOPE_TOL)


def test_apsidal_angle_without_lift_is_constant():
    e = jnp.linspace(0.05, 0.4, 9)
    sigma = analytic.apsidal_angle(e, E0, 0.3, RP0, H0, CX, 0.0)
    np.testing.assert_array_equal(sigma, 0.3)


def _as_float(fn):
    return lambda *args: float(fn(*args))


def test_quadrature_converged():
    """The Gauss-Legendre sums match adaptive quadrature to round-off over the domain
    0.01 <= e <= e0 <= 0.95; half the node count already does (convergence check)."""
    cases = [(0.4, E_END), (0.4, 0.01), (0.7, 0.05), (0.9, 0.05), (0.95, 0.05), (0.4, 0.39)]
    integrand = lambda x: float(analytic.j1_integrand(x))
    for e0, e in cases:
        ref = quad(integrand, e0, e, epsabs=0.0, epsrel=1e-13, limit=200)[0]
        for n in (analytic.GAUSS_LEGENDRE_NODES, analytic.GAUSS_LEGENDRE_NODES * 3 // 4):
            np.testing.assert_allclose(analytic.j1(e, e0, n), ref, rtol=1e-12)
    h, rho0 = H0, rho0_of(H0)
    for c1 in (1.0, -1.0, 0.3):
        for e0, e in [(0.4, 0.2), (0.4, 0.05), (0.9, 0.05)]:
            args = (e0, RP0, rho0, h, EPS, CX, c1)
            pairs = ((analytic.lift_integrand, False), (analytic.lift_integrand_printed, True))
            for fn, paper in pairs:
                ref = quad(_as_float(fn), e0, e, args=args, epsabs=0.0, epsrel=1e-13)[0]
                got = analytic.duration_lift(e, *args, paper_form=paper)
                np.testing.assert_allclose(got, ref, rtol=1e-12)


# --- section 2 -----------------------------------------------------------------------------


@pytest.mark.parametrize("c1", [1.0, 0.5, -1.0])
def test_perigee_radius_lift_converges_at_order_3_2(c1):
    """(2.7) solves (2.6), the O(h) truncation of (2.3)/(2.2) in powers of h^{1/2}: its
    error against (2.2)-(2.3) integrated numerically is O(h^{3/2})."""
    es = np.array([0.3, 0.2, 0.1]) if c1 > 0 else np.array([0.39, 0.37, 0.35])
    errs = []
    for h in HS:
        d_num = averaged_lift(es, h, c1).y[0]
        errs.append(np.asarray(analytic.perigee_radius_lift(es, E0, RP0, h, CX, c1) - RP0) - d_num)
    errs = np.array(errs)
    for j in range(len(es)):
        np.testing.assert_allclose(slope(errs[:, j], HS), 1.5, atol=SLOPE_TOL)


@pytest.mark.parametrize("c1", [1.0, -1.0])
def test_duration_lift_within_its_integrand_error(c1):
    """duration_lift integrates 1/(2.2) along (2.7); the numerical solution integrates the
    same along the exact rp(e). Both integrands keep one sign, so the relative error of the
    time is a weighted mean of the integrands' relative difference R(x) - 1 and must lie
    between its min and max (plus the quadrature and ODE error, 1e-9). R - 1 is ~ (error of
    (2.7)) / h = O(h^{1/2}): the bound shrinks with slope 1/2."""
    e_end = 0.2 if c1 > 0 else 0.35
    x = np.linspace(e_end, E0, 401)
    spread = []
    for h in HS:
        sol = averaged_lift(np.array([e_end]), h, c1, dense=True)
        args = (E0, RP0, rho0_of(h), h, EPS, CX, c1)
        f_closed = np.asarray(analytic.lift_integrand(jnp.asarray(x), *args))
        # The integrand is 1/(2.2), as written in this file, along (2.7).
        d_closed = np.asarray(analytic.perigee_radius_lift(x, E0, RP0, h, CX, c1)) - RP0
        np.testing.assert_allclose(f_closed, 1.0 / lift_de_dtau(x, d_closed, h, c1), rtol=1e-12)
        f_num = 1.0 / lift_de_dtau(x, sol.sol(x)[0], h, c1)
        r = f_closed / f_num - 1.0
        err = float(analytic.duration_lift(e_end, *args)) / sol.y[1, -1] - 1.0
        assert r.min() - 1e-9 <= err <= r.max() + 1e-9
        spread.append(np.abs(r).max())
    np.testing.assert_allclose(slope(spread, HS), 0.5, atol=SLOPE_TOL)


def test_printed_2_8_drops_the_second_order_density_factor():
    """For C1 = 0 the printed (2.8) differs from El'iasberg's lifetime by the pointwise factor
    [e0 (1+x) / (x (1+e0))]^{1/2} >= 1 in the integrand, so its ratio to it lies between 1
    and that factor at the final e (the reading of (2.8) documented in duration_lift)."""
    h, rho0 = H0, rho0_of(H0)
    for e in (0.3, 0.2, 0.1):
        printed = analytic.duration_lift(e, E0, RP0, rho0, h, EPS, CX, 0.0, paper_form=True)
        eli = analytic.duration(e, E0, RP0, rho0, h, EPS, CX, first_order=True)
        ratio = float(printed / eli)
        assert 1.0 < ratio < np.sqrt(E0 * (1 + e) / (e * (1 + E0)))


def test_lift_forms_without_lift_reduce_to_eliasberg():
    """C1 = 0: (2.7) is El'iasberg's perigee law exactly, and the quadrature differs from
    El'iasberg's lifetime only by the factor rp(x)/rp0 = 1 + h xi(x)/rp0 in the integrand,
    with h xi in [h xi(e), 0]."""
    h, rho0 = H0, rho0_of(H0)
    e = jnp.array([0.3, 0.2, 0.1, 0.05])
    np.testing.assert_allclose(
        analytic.perigee_radius_lift(e, E0, RP0, h, CX, 0.0),
        analytic.perigee_radius(e, E0, RP0, h, first_order=True),
        rtol=1e-15,
    )
    ratio = analytic.duration_lift(e, E0, RP0, rho0, h, EPS, CX, 0.0) / analytic.duration(
        e, E0, RP0, rho0, h, EPS, CX, first_order=True
    )
    lower = 1.0 + (analytic.perigee_radius(e, E0, RP0, h, first_order=True) - RP0) / RP0
    assert np.all(ratio - 1.0 <= 1e-13)
    assert np.all(ratio >= lower - 1e-13)


def test_lift_threshold_is_the_zero_of_2_3():
    """(2.5) zeroes the bracket of (2.3) up to the relative (e h / p)^2 (< 1e-5 here): a lift
    1e-3 above (below) it raises (lowers) the perigee."""
    h = H0
    for e in (0.1, 0.2, 0.4, 0.7):
        p = RP0 * (1 + e)
        lam = e / h
        c1 = float(analytic.lift_threshold(e, p, h, CX))
        assert (e * h / p) ** 2 < 1e-5

        # The sign of the bracket of (2.3), with its overall minus: d(rp)/d(tau).
        signs = [
            np.sign(c * (1 + e * e / (lam * p)) * np.sqrt(2 / (np.pi * lam * p)) - CX / (lam * p))
            for c in (c1 * (1 + 1e-3), c1 * (1 - 1e-3))
        ]
        assert signs == [1.0, -1.0]


def test_paper_section2_claims():
    """Paper, section 2 (C1 = Cx = 1): with (2.1), e 0.4 -> 0.2 raises the perigee by more
    than 40 km (we get 40.45 km from (2.7), 40.65 km from (2.2)-(2.3); the time, "about
    120 days", comes out 125.8 days from duration_lift and 126.5 from (2.2)-(2.3)); with (2.9)
    (c1 = -1) the satellite lives less than 21 days (to a perigee 80 km high: 20.1 days)."""
    h, rho0 = H0, rho0_of(H0)
    rise_km = R1_KM * float(analytic.perigee_radius_lift(0.2, E0, RP0, h, CX, 1.0) - RP0)
    assert rise_km > 40.0
    # (2.9): the eccentricity where (2.7) reaches 80 km altitude, by bisection.
    rp_low = (6378.137 + 80.0) / R1_KM
    lo, hi = 0.01, E0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if float(analytic.perigee_radius_lift(mid, E0, RP0, h, CX, -1.0)) < rp_low:
            lo = mid
        else:
            hi = mid
    tau = float(analytic.duration_lift(hi, E0, RP0, rho0, h, EPS, CX, -1.0))
    days = tau * SECONDS_PER_TAU / 86400.0
    assert days < 21.0


# --- section 3 -----------------------------------------------------------------------------


def test_particular_solution_satisfies_first_integrals():
    """omega0 = 0 (apse on the node line): (3.3) gives omega = 0, node = node0 and
    i = i0 - Phi, which is (3.4)."""
    e = jnp.linspace(0.05, 0.4, 8)
    for i0, cn in ((np.pi / 4, 0.5), (1.2, -3.0)):
        args = (e, E0, i0, 0.0, RP0, H0, CX, cn)
        np.testing.assert_allclose(
            analytic.lateral_inclination(*args),
            analytic.lateral_inclination_particular(e, E0, i0, RP0, H0, CX, cn),
            rtol=0,
            atol=1e-14,
        )
        np.testing.assert_allclose(analytic.lateral_argument_of_perigee(*args), 0.0, atol=1e-15)
        node = analytic.lateral_node(e, E0, i0, 0.0, 0.7, RP0, H0, CX, cn)
        np.testing.assert_allclose(node, 0.7, atol=1e-15)


def test_first_integrals_equal_printed_arcsines_on_their_branch():
    """On a branch where cos(omega) > 0 and sin(omega) cos(i) > 0, the implemented forms
    equal (3.3) as printed (minus sign between the arcsines), to round-off."""
    i0, omega0, node0, cn = 0.9, 0.5, 0.2, 0.5
    e = jnp.linspace(0.06, 0.4, 7)
    inc = analytic.lateral_inclination(e, E0, i0, omega0, RP0, H0, CX, cn)
    omega = analytic.lateral_argument_of_perigee(e, E0, i0, omega0, RP0, H0, CX, cn)
    node = analytic.lateral_node(e, E0, i0, omega0, node0, RP0, H0, CX, cn)
    phi = analytic.lateral_phase(e, E0, RP0, H0, CX, cn)
    c = np.sqrt(1 - np.sin(i0) ** 2 * np.sin(omega0) ** 2)
    assert np.all(np.cos(omega) > 0) and np.all(np.cos(inc) > 0)
    np.testing.assert_allclose(np.sin(omega), np.sin(i0) * np.sin(omega0) / np.sin(inc), atol=1e-14)
    np.testing.assert_allclose(
        node - node0, np.arcsin(np.cos(omega) / c) - np.arcsin(np.cos(omega0) / c), atol=1e-13
    )
    np.testing.assert_allclose(
        np.arcsin(np.cos(inc) / c) - np.arcsin(np.cos(i0) / c), phi, atol=1e-13
    )


def test_lateral_first_integrals_converge_at_order_2():
    """(3.3) against (3.2) with (1.17), (1.19) integrated numerically: O(h^2) (the bracket
    of (3.3) uses rp0 for rp and truncates the ratio of the brackets of (3.2) and (1.17)).
    Cn = 10 turns the plane by ~70 degrees, through i = 90 degrees, past the branch of the
    printed arcsines."""
    i0, omega0, node0, cn = 0.9, 0.5, 0.2, 10.0
    es = np.array([0.3, 0.15, 0.06])
    errs = []
    for h in HS:
        inc_n, node_n, om_n = averaged_lateral(es, h, i0, omega0, node0, cn)
        args = (es, E0, i0, omega0, RP0, h, CX, cn)
        errs.append(
            [
                np.asarray(analytic.lateral_inclination(*args)) - inc_n,
                np.asarray(analytic.lateral_node(es, E0, i0, omega0, node0, RP0, h, CX, cn))
                - node_n,
                np.asarray(analytic.lateral_argument_of_perigee(*args)) - om_n,
            ]
        )
        assert np.cos(inc_n[-1]) < 0 < np.cos(i0)
    errs = np.array(errs)  # (h, element, e)
    for k in range(3):
        for j in range(len(es)):
            np.testing.assert_allclose(slope(errs[:, k, j], HS), 2.0, atol=SLOPE_TOL)


# --- differentiation, batching -------------------------------------------------------------


def _fd_cases():
    h, rho0 = H0, rho0_of(H0)
    return [
        (analytic.perigee_radius, (0.2, E0, RP0, h)),
        (analytic.apsidal_angle, (0.2, E0, 0.1, RP0, h, CX, 0.5)),
        (analytic.perigee_density, (0.2, E0, rho0, RP0, h)),
        (analytic.duration, (0.2, E0, RP0, rho0, h, EPS, CX)),
        (analytic.lift_threshold, (0.2, 1.2, h, CX)),
        (analytic.perigee_radius_lift, (0.2, E0, RP0, h, CX, 1.0)),
        (analytic.duration_lift, (0.2, E0, RP0, rho0, h, EPS, CX, 1.0)),
        (analytic.lateral_inclination, (0.2, E0, 0.8, 0.5, RP0, h, CX, 0.5)),
        (analytic.lateral_argument_of_perigee, (0.2, E0, 0.8, 0.5, RP0, h, CX, 0.5)),
        (analytic.lateral_node, (0.2, E0, 0.8, 0.5, 0.3, RP0, h, CX, 0.5)),
        (analytic.lateral_inclination_particular, (0.2, E0, 0.8, RP0, h, CX, 0.5)),
    ]


@pytest.mark.parametrize("fn, args", _fd_cases(), ids=lambda v: getattr(v, "__name__", ""))
def test_gradients_match_central_differences(fn, args):
    """jax.grad in every argument against central differences with step 1e-6 |x|: their
    error is ~ (1e-6)^2 |f'''| x^2 + 2e-16 |f| / 1e-6, below 1e-9 relative here; 1e-7
    leaves a margin."""
    args = tuple(float(a) for a in args)
    grads = jax.grad(fn, argnums=tuple(range(len(args))))(*args)
    f0 = abs(float(fn(*args)))
    for k, g in enumerate(grads):
        assert np.isfinite(g)
        step = 1e-6 * abs(args[k])
        up = list(args)
        dn = list(args)
        up[k] += step
        dn[k] -= step
        fd = (float(fn(*up)) - float(fn(*dn))) / (2 * step)
        scale = max(abs(fd), f0 / abs(args[k]))
        assert abs(float(g) - fd) <= 1e-7 * scale, (k, float(g), fd)


def test_vmap_equals_loop():
    h, rho0 = H0, rho0_of(H0)
    es = jnp.array([0.35, 0.2, 0.1])
    c1s = jnp.array([1.0, 0.0, -0.5])
    batched = jax.vmap(lambda e, c1: analytic.duration_lift(e, E0, RP0, rho0, h, EPS, CX, c1))(
        es, c1s
    )
    looped = [analytic.duration_lift(e, E0, RP0, rho0, h, EPS, CX, c) for e, c in zip(es, c1s)]
    np.testing.assert_allclose(batched, looped, rtol=1e-14)
    batched = jax.vmap(lambda e: analytic.duration(e, E0, RP0, rho0, h, EPS, CX))(es)
    looped = [analytic.duration(e, E0, RP0, rho0, h, EPS, CX) for e in es]
    np.testing.assert_allclose(batched, looped, rtol=1e-14)
