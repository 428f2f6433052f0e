"""Independent check of the element propagator against a Cartesian integration.

The element propagator (``sd.run``) integrates the paper's equations (1.5)-(1.8) and (3.1) in
osculating elements. Here the same scenarios are integrated in Cartesian coordinates, written
from scratch in this file (nothing of the package's dynamics is imported): in the paper's
nondimensional units (lengths in ``r1``, time ``tau = t sqrt(mu / r1^3)``, so ``mu = 1``)

    r'' = -r / |r|^3 + eps rho(|r|) [ -Cx |v| v + Cy |v| (v x h^) + Cn |v|^2 h^ ],

``rho = exp((1 - |r|) / h)``, ``h^ = (r x v) / |r x v|``. Drag ``Cx`` acts along ``-v``; lift
``Cy`` is perpendicular to ``v`` in the orbit plane with a positive radial component (``v x h^``
is the velocity turned by 90 degrees toward ``+r``); the lateral force ``Cn`` acts along the
orbit normal ``h^``, so that ``di/dtau = +eps rho Cn cos(u) V^2 r / sqrt(p)`` (Gauss). The
switched lift laws (2.1) "perigee-raise" and (2.9) "perigee-lower" choose the sign of ``Cy`` by
the osculating true anomaly: ``0 < theta < pi`` exactly when ``r . v > 0`` (``dr/dtau = e
sin(theta) / sqrt(p)``). The integration is split at every zero of ``r . v`` (perigee and
apogee) by a diffrax event, so the switched right-hand side is smooth inside each piece and
Dopri8 keeps its order; the stop at ``e = e_stop`` is a second event, located by Newton's
method on the solver's dense output.

Osculating elements from ``(r, v)``: ``p = |h|^2``, ``e = v x h - r / |r|``, ``i`` and the node
from ``h``, the argument of perigee from the node to the ``e`` vector.

The requirement checked: eccentricity to 1e-6 absolute and time to 1e-5 relative. The other
dimensionless elements are held to the same 1e-6: the Laplace-vector components ``e cos``,
``e sin`` of the line of apsides (which fix ``e`` and ``sigma``), ``p / r1`` and ``rp / r1``
relative (an error of 1e-6 in ``e`` alone moves ``rp = p / (1 + e)`` by ``1e-6 / (1 + e)``
relative), and ``i``, the node in rad. At a fixed time the phase along the orbit is turned into
time (``delta t = delta theta / (dtheta/dtau)``) and held to 1e-5 relative like the time.

The reference is converged far below these: with the Dopri8 tolerances used (rtol = atol =
1e-14) the elements differ from a run at 5e-15 by < 3e-10 and the event time by < 3e-10
relative (measured; at 1e-12 the error is ~1e-8, still 100 times
under the requirement), so a failure reports the element propagator, not the reference.
"""

import jax

jax.config.update("jax_enable_x64", True)

import math

import diffrax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import satdrag_jax as sd

MU_KM3_S2 = 398600.4418
DEG = math.pi / 180.0

E_TOL = 1e-6  # the requirement: eccentricity, absolute
T_RTOL = 1e-5  # the requirement: time, relative
ELEM_TOL = 1e-6  # the other dimensionless elements, held to the same standard as e

ODE_RTOL = 1e-14
ODE_ATOL = 1e-14
ROOT_TOL = 1e-12  # Newton on the dense output: event times to ~1e-12 relative; tighter stalls on
# the round-off of t (its ulp at t ~ 300 moves r.v by ~1e-14)
MAX_STEPS = 20000  # per half revolution; a half revolution takes a few hundred

# Indices of the coefficient vector passed to the Cartesian right-hand side.
EPS, HSCALE, CX, CY, CN = range(5)


# --------------------------------------------------------------------------------------------
# The Cartesian reference, written independently of the package.
# --------------------------------------------------------------------------------------------


def _rhs(t, y, c):
    r, v = y[:3], y[3:]
    rn = jnp.linalg.norm(r)
    vn = jnp.linalg.norm(v)
    hv = jnp.cross(r, v)
    hhat = hv / jnp.linalg.norm(hv)
    rho = jnp.exp((1.0 - rn) / c[HSCALE])
    k = c[EPS] * rho
    acc = (
        -r / rn**3
        - k * c[CX] * vn * v
        + k * c[CY] * vn * jnp.cross(v, hhat)
        + k * c[CN] * vn**2 * hhat
    )
    return jnp.concatenate([v, acc])


def _ecc_vector(y):
    r, v = y[:3], y[3:]
    return jnp.cross(v, jnp.cross(r, v)) - r / jnp.linalg.norm(r)


def _switch(t, y, args, **kwargs):
    # args[1] is the sign of r.v on the current half revolution: this is positive inside it
    # and falls through zero at its end (perigee or apogee).
    return args[1] * jnp.dot(y[:3], y[3:])


def _e_event(t, y, args, **kwargs):
    return jnp.linalg.norm(_ecc_vector(y)) - args[2]


_TERM = diffrax.ODETerm(lambda t, y, args: _rhs(t, y, args[0]))
_EVENT = diffrax.Event(
    (_switch, _e_event),
    root_finder=optx.Newton(rtol=ROOT_TOL, atol=ROOT_TOL),
    # Only a fall through zero stops a piece: the state a piece starts from has r.v = 0 up to
    # the root finder's tolerance, of either sign, and must not stop it again at once.
    direction=(False, False),
)


@jax.jit
def _piece(y0, t0, t_end, coeffs, sign, e_stop):
    """Integrate from ``t0`` to the next zero of ``r . v``, ``e = e_stop`` or ``t_end``."""
    sol = diffrax.diffeqsolve(
        _TERM, diffrax.Dopri8(), t0, t_end, None, y0, args=(coeffs, sign, e_stop),
        stepsize_controller=diffrax.PIDController(rtol=ODE_RTOL, atol=ODE_ATOL),
        saveat=diffrax.SaveAt(t1=True), event=_EVENT, max_steps=MAX_STEPS,
    )
    switched, e_hit = sol.event_mask
    ok = (sol.result == diffrax.RESULTS.successful) | (sol.result == diffrax.RESULTS.event_occurred)
    return sol.ts[-1], sol.ys[-1], switched, e_hit, ok


def _initial_state(sc):
    """Cartesian state (units of r1 and tau) from the scenario's initial elements."""
    v = sc.values
    r1 = v["atmosphere.r1_km"]
    e = v["orbit.e0"]
    p = v["orbit.p0_km"] / r1
    theta = v["orbit.theta0_deg"] * DEG
    omega = v["orbit.sigma0_deg"] * DEG  # delta = omega - sigma starts at 0
    inc = v["orbit.i0_deg"] * DEG
    node = v["orbit.node0_deg"] * DEG
    u = omega + theta
    r = p / (1.0 + e * math.cos(theta))
    vr = e * math.sin(theta) / math.sqrt(p)
    vt = (1.0 + e * math.cos(theta)) / math.sqrt(p)
    # Unit vectors along the radius and the transverse direction at argument of latitude u.
    cO, sO, ci, si = math.cos(node), math.sin(node), math.cos(inc), math.sin(inc)
    def direction(a):
        return np.array([cO * math.cos(a) - sO * math.sin(a) * ci,
                         sO * math.cos(a) + cO * math.sin(a) * ci,
                         math.sin(a) * si])
    er, et = direction(u), direction(u + 0.5 * math.pi)
    return np.concatenate([r * er, vr * er + vt * et]), theta


def _lift(control, cy, c1, sign):
    """Cy on a half revolution with r.v of the given sign (+1: 0 < theta < pi)."""
    if control == "none":
        return cy
    raise_sign = -1.0 if sign > 0 else 1.0  # (2.1): -C1 on 0 < theta < pi, +C1 after
    return raise_sign * c1 if control == "perigee-raise" else -raise_sign * c1


def cartesian(sc, tau_end, e_stop=-1.0):
    """Integrate the scenario to ``tau_end`` or to the first fall of e to ``e_stop``.

    Returns ``(tau, y, revolutions)``; ``revolutions`` counts true-anomaly turns from the start.
    """
    v = sc.values
    r1 = v["atmosphere.r1_km"]
    y, theta0 = _initial_state(sc)
    t = 0.0
    sign = 1.0 if (theta0 % (2 * math.pi)) < math.pi else -1.0
    perigees = 0
    control, cy, c1 = v["vehicle.control"], v["vehicle.cy"], v["vehicle.c1"]
    h = v["atmosphere.H_km"] / r1
    for _ in range(100000):
        coeffs = jnp.array([v["vehicle.eps"], h, v["vehicle.cx"], _lift(control, cy, c1, sign),
                            v["vehicle.cn"]])
        t_new, y_new, switched, e_hit, ok = _piece(
            jnp.asarray(y), jnp.asarray(t), jnp.asarray(tau_end), coeffs, jnp.asarray(sign),
            jnp.asarray(e_stop))
        assert bool(ok), "Cartesian reference: diffrax did not finish a piece"
        t, y = float(t_new), np.asarray(y_new)
        if bool(e_hit) or t >= tau_end:
            break
        assert bool(switched)
        if sign < 0:
            perigees += 1
        sign = -sign
    else:
        raise AssertionError("Cartesian reference: too many pieces")
    el = elements(y)
    # Continuous true anomaly: the piece fixes the half revolution, theta its position in it.
    th = el["theta"] % (2 * math.pi)
    if sign > 0 and th > 1.5 * math.pi:  # just past perigee, theta rounded below 2 pi
        th -= 2 * math.pi
    if sign < 0 and th < 0.5 * math.pi:  # just before perigee, theta rounded past 0
        th += 2 * math.pi
    revolutions = perigees + (th - theta0) / (2 * math.pi)
    return t, y, revolutions


def elements(y):
    """Osculating elements of a nondimensional Cartesian state (mu = 1)."""
    y = np.asarray(y)
    r, v = y[:3], y[3:]
    rn = np.linalg.norm(r)
    hv = np.cross(r, v)
    hn = np.linalg.norm(hv)
    p = hn**2
    ev = np.cross(v, hv) - r / rn
    e = np.linalg.norm(ev)
    inc = math.acos(hv[2] / hn)
    node = math.atan2(hv[0], -hv[1]) if math.hypot(hv[0], hv[1]) > 1e-14 * hn else 0.0
    n_hat = np.array([math.cos(node), math.sin(node), 0.0])  # ascending node direction
    m_hat = np.cross(hv / hn, n_hat)  # 90 degrees ahead of the node in the orbit plane
    ecos, esin = float(ev @ n_hat), float(ev @ m_hat)  # e cos(omega), e sin(omega)
    theta = math.atan2(math.sqrt(p) * float(r @ v) / rn, p / rn - 1.0)
    return {"p": p, "e": e, "rp": p / (1.0 + e), "i": inc, "node": node, "ecos": ecos,
            "esin": esin, "theta": theta, "theta_dot": hn / rn**2}


# --------------------------------------------------------------------------------------------
# Units shared by both sides.
# --------------------------------------------------------------------------------------------


def tau_unit_hours(sc):
    r1 = sc.values["atmosphere.r1_km"]
    return math.sqrt(r1**3 / MU_KM3_S2) / 3600.0


def package_elements(sc, res):
    r1 = sc.values["atmosphere.r1_km"]
    om = float(res.omega_deg) * DEG
    e = float(res.e)
    return {"p": float(res.p_km) / r1, "e": e, "rp": float(res.rp_km) / r1,
            "i": float(res.i_deg) * DEG, "node": float(res.node_deg) * DEG,
            "ecos": e * math.cos(om), "esin": e * math.sin(om),
            "revolutions": float(res.revolutions)}


def compare(sc, res, tau, y, revolutions, lateral):
    """Discrepancies between the element propagator's result and the Cartesian state."""
    a = package_elements(sc, res)
    b = elements(y)
    d = {
        "e": abs(a["e"] - b["e"]),
        "ecos": abs(a["ecos"] - b["ecos"]),
        "esin": abs(a["esin"] - b["esin"]),
        "p_rel": abs(a["p"] / b["p"] - 1.0),
        "rp_rel": abs(a["rp"] / b["rp"] - 1.0),
        # Phase along the orbit, as the time it takes to cover it, relative to the elapsed time.
        "phase_t_rel": abs(a["revolutions"] - revolutions) * 2 * math.pi / b["theta_dot"] / tau,
    }
    if lateral:
        d["i"] = abs(a["i"] - b["i"])
        d["node"] = abs(a["node"] - b["node"])
    return d


def check(d):
    limits = {"e": E_TOL, "ecos": ELEM_TOL, "esin": ELEM_TOL, "p_rel": ELEM_TOL,
              "rp_rel": ELEM_TOL, "phase_t_rel": T_RTOL, "i": ELEM_TOL, "node": ELEM_TOL,
              "t_rel": T_RTOL}
    bad = {k: x for k, x in d.items() if not x <= limits[k]}
    assert not bad, f"element propagator vs Cartesian: {bad} (all: {d})"


# --------------------------------------------------------------------------------------------
# The cases. Every package run uses the same set of keys (stop.e and stop.days) so that runs
# with the same control law share one compiled propagator.
# --------------------------------------------------------------------------------------------

E_STOP = 0.35  # paper-1 from e = 0.4: about 110 revolutions, 13.6 days
FIXED_DAYS = 5.0


def test_ballistic_time_to_eccentricity():
    """paper-1 to e = 0.35: the time the osculating e reaches it, and the perigee radius there."""
    sc = sd.load_scenario("paper-1", **{"stop.e": E_STOP, "stop.days": 1000.0})
    res = sd.run(sc)
    assert res.status_name == "stopped" and abs(float(res.e) - E_STOP) < 1e-12
    unit = tau_unit_hours(sc)
    tau_pkg = float(res.t_hours) / unit
    tau, y, revolutions = cartesian(sc, tau_end=2.0 * tau_pkg, e_stop=E_STOP)
    assert abs(elements(y)["e"] - E_STOP) < 1e-12, "the Cartesian run did not stop on e"
    d = compare(sc, res, tau, y, revolutions, lateral=False)
    del d["phase_t_rel"]  # both runs stop on e, not at a common time: compare the times
    d["t_rel"] = abs(tau_pkg / tau - 1.0)
    print(f"\npaper-1 to e = {E_STOP}: t = {tau * unit:.6f} h, revolutions {revolutions:.6f}",
          {k: f"{x:.2e}" for k, x in d.items()})
    check(d)


CASES = [
    # (scenario, days, lateral)
    ("paper-1", FIXED_DAYS, False),
    ("paper-2-raise", 4.0, False),
    ("paper-3-lateral", 4.0, True),
]


@pytest.mark.parametrize("name,days,lateral", CASES, ids=[c[0] for c in CASES])
def test_fixed_time(name, days, lateral):
    """Osculating elements after a fixed time (the e stop set to 0, never reached)."""
    sc = sd.load_scenario(name, **{"stop.e": 0.0, "stop.days": days})
    res = sd.run(sc)
    assert res.status_name == "stopped"
    unit = tau_unit_hours(sc)
    tau_end = days * 24.0 / unit
    assert abs(float(res.t_hours) / unit / tau_end - 1.0) < 1e-12
    tau, y, revolutions = cartesian(sc, tau_end=tau_end)
    assert tau == pytest.approx(tau_end, rel=1e-14)
    d = compare(sc, res, tau, y, revolutions, lateral)
    b = elements(y)
    print(f"\n{name} after {days} d: e = {b['e']:.9f}, i = {b['i'] / DEG:.9f} deg, "
          f"node = {b['node'] / DEG:.9f} deg, revolutions {revolutions:.6f}",
          {k: f"{x:.2e}" for k, x in d.items()})
    # The control and the lateral force must have changed the orbit by far more than the
    # tolerance, or the comparison would not test them.
    if name == "paper-2-raise":
        ballistic = sd.run(sd.load_scenario("paper-1", **{"stop.e": 0.0, "stop.days": days}))
        assert abs(float(ballistic.e) - b["e"]) > 1e2 * E_TOL
    if lateral:
        assert abs(b["i"] - sc.values["orbit.i0_deg"] * DEG) > 1e2 * ELEM_TOL
    check(d)
