"""The exact model (1.5)-(1.8), (3.1): the paper's example, invariants, convergence, statuses."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import satdrag_jax as sd
from satdrag_jax.atmosphere.laws import Exponential
from satdrag_jax.constants import MU_KM3_S2
from satdrag_jax.dynamics import exact, kepler
from satdrag_jax.integrate.rk4 import rk4_segment


@pytest.fixture(scope="module")
def paper1():
    return sd.run("paper-1")


def test_paper_1_reproduces_the_papers_exact_integration(paper1):
    r = paper1
    assert r.status_name == "stopped"
    assert abs(r.revolutions - 530) <= 1
    assert r.e == pytest.approx(0.084685, abs=1e-12)
    assert abs(-r.drp_km - 13.120) < 0.1
    assert abs(r.t_hours / 1256.695 - 1) < 0.0015


def test_section_2_statements():
    lower = sd.run("paper-2-lower")
    assert lower.status_name == "stopped" and lower.hp_km == pytest.approx(80.0, abs=1e-6)
    assert lower.t_hours / 24 < 21.0
    raise_ = sd.run("paper-2-raise")
    assert raise_.e == pytest.approx(0.2, abs=1e-12)
    assert 100.0 < raise_.t_hours / 24 < 140.0  # "about 120 days"
    assert raise_.drp_km > 40.0
    ballistic = sd.run("paper-2-ballistic")
    assert ballistic.t_hours / 24 == pytest.approx(52.3, abs=0.1)


def test_lateral_force_turns_the_plane_about_the_apsides():
    """Eq. (3.4): with omega = node = 0 the node stays put and i - i0 = -Cn/(2Cx) ln((1+e)/(1+e0)) + O(h)."""
    r = sd.run("paper-3-lateral")
    predicted = -0.5 / 2.0 * math.log((1 + r.e) / 1.4)
    h = 20.0 / 6520.0
    assert math.radians(r.i_deg - 45.0) == pytest.approx(predicted, abs=10 * h * abs(predicted))
    assert abs(r.node_deg) < 0.01


def test_no_drag_keeps_the_elements_and_the_keplerian_period():
    """eps = 0: elements constant to 1e-12 over 1000 revolutions; 1000 periods (1.11) = 1000 turns."""
    r1 = 6520.0
    p, e = 9142.0 / r1, 0.4
    period_days = float(kepler.period(p, e)) * math.sqrt(r1**3 / MU_KM3_S2) / 86400.0
    sc = sd.load_scenario("paper-1", **{"vehicle.eps": 0.0, "stop.e": 0.0, "stop.days": 1000 * period_days})
    r = sd.run(sc)
    assert r.status_name == "stopped"
    assert abs(r.e - 0.4) < 1e-12
    assert abs(r.p_km / 9142.0 - 1) < 1e-12
    assert abs(r.revolutions - 1000.0) < 1e-10 * 1000


@pytest.mark.parametrize(
    "extra",
    [
        {"vehicle.cx": 0.0, "vehicle.cy": 1.0},
        {"vehicle.cx": 0.0, "vehicle.control": "perigee-raise"},
        {"vehicle.cx": 0.0, "vehicle.cn": 1.0, "orbit.i0_deg": 30.0, "orbit.node0_deg": 10.0},
    ],
)
def test_lift_and_lateral_force_do_no_work(extra):
    """Without drag the semi-major axis p / (1 - e^2) is an exact invariant.

    The perturbation itself changes e by ~1e-5 here; the RK4 truncation error at the default
    steps (measured ~1e-12 relative) is what the 1e-10 bound allows.
    """
    sc = sd.load_scenario("paper-1", **{"stop.e": 0.0, "stop.days": 5.0, **extra})
    r = sd.run(sc)
    a0 = 9142.0 / (1 - 0.4**2)
    assert abs(r.p_km / (1 - r.e**2) / a0 - 1) < 1e-10
    assert abs(r.e - 0.4) > 1e-7 or abs(r.i_deg - sc["orbit.i0_deg"]) > 1e-5  # something changed


def test_rk4_order_is_four():
    """Global error of RK4 over one asymmetric drag arc: log-log slope 4.

    (Over whole symmetric passes the boundary terms of the Euler-Maclaurin expansion vanish,
    because the drag pulse has decayed at both arc ends, and the error falls faster, ~h^5: the
    reason few steps per revolution suffice.)
    """
    forces = exact.Forces(*(jnp.float64(v) for v in (1e-2, 1.0, 0.3, 0.0)))
    args = (forces, Exponential(jnp.float64(20.0 / 6520.0)))
    y0 = jnp.array([9142 / 6520, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0])

    def solve(n):
        return rk4_segment(exact.rates_longitude, -0.15, 0.25, y0, n, args).y

    ref = solve(4096)
    ns = np.array([8, 16, 32, 64])
    errs = np.array([float(jnp.max(jnp.abs(solve(int(n)) - ref)[:3])) for n in ns])
    slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 3.5 < slope < 4.5, (errs, slope)


def test_default_collocation_is_converged(paper1):
    """The default method (Gauss collocation, 16 nodes, 2 warm sweeps per half arc) agrees
    with 24 nodes and 4 sweeps to 1e-8 in t and e (measured: 1.1e-10 in t)."""
    fine_keys = {"solver.collocation_nodes": 24, "solver.collocation_iterations": 4}
    fine = sd.run(sd.load_scenario("paper-1", **fine_keys))
    assert abs(paper1.t_hours / fine.t_hours - 1) < 1e-8
    days = {"stop.e": 0.0, "stop.days": 30.0}
    a = sd.run(sd.load_scenario("paper-1", **days))
    b = sd.run(sd.load_scenario("paper-1", **days, **fine_keys))
    assert abs(a.e / b.e - 1) < 1e-8


def test_default_rk4_steps_are_converged(paper1):
    """RK4's default steps per revolution agree with twice as many to 1e-8 in t (and in the
    perigee change), and with the default collocation to the same."""
    rk4 = {"solver.method": "rk4"}
    a = sd.run(sd.load_scenario("paper-1", **rk4))
    fine = sd.run(sd.load_scenario("paper-1", **rk4, **{"solver.steps_per_rev": 128}))
    assert abs(a.t_hours / fine.t_hours - 1) < 1e-8
    assert abs(a.drp_km - fine.drp_km) < 1e-8 * abs(fine.rp_km)
    assert abs(paper1.t_hours / fine.t_hours - 1) < 1e-8


def test_adaptive_solver_agrees_with_rk4():
    over = {"stop.e": 0.3}
    a = sd.run(sd.load_scenario("paper-1", **over, **{"solver.method": "rk4"}))
    b = sd.run(sd.load_scenario("paper-1", **over, **{"solver.method": "adaptive"}))
    assert b.status_name == "stopped"
    assert abs(a.t_hours / b.t_hours - 1) < 1e-8
    assert abs(a.drp_km - b.drp_km) < 1e-6


def test_reentry_is_a_status_with_an_exact_time():
    sc = sd.load_scenario("paper-2-lower", **{"stop.perigee_altitude_km": -1000.0, "stop.e": 0.0})
    r = sd.run(sc)
    assert r.status_name == "reentered"
    assert r.hp_km == pytest.approx(0.0, abs=1e-6)
    # Stopping at the surface by the altitude condition gives the same instant.
    same = sd.run(sd.load_scenario(sc, **{"stop.perigee_altitude_km": 1e-9}))
    assert same.status_name == "stopped"
    assert same.t_hours == pytest.approx(r.t_hours, rel=1e-9)


def test_step_limit_status():
    r = sd.run(sd.load_scenario("paper-1", **{"solver.max_revolutions": 5}))
    assert r.status_name == "step_limit"
    assert r.revolutions < 6


def test_time_stop_inside_the_coast_is_exact():
    """A time stop that falls at apogee, in the closed-form part of the orbit."""
    r1 = 6520.0
    period_days = float(kepler.period(9142.0 / r1, 0.4)) * math.sqrt(r1**3 / MU_KM3_S2) / 86400.0
    stop = {"stop.days": 10.5 * period_days, "stop.e": 0.0}
    r = sd.run(sd.load_scenario("paper-1", **stop))
    assert r.t_hours / 24 == pytest.approx(10.5 * period_days, rel=1e-13)
    # Drag shortens the period (by ~0.1 % a revolution here), so more than 10.5 turns are made.
    assert 10.5 < r.revolutions < 10.6
    free = sd.run(sd.load_scenario("paper-1", **stop, **{"vehicle.eps": 0.0}))
    # Same bound as the period test: 1e-10 of a turn per revolution (the RK4 quadrature of
    # dtau/dL on the drag arcs; the coast itself is solved from Kepler's equation to round-off).
    assert free.revolutions == pytest.approx(10.5, abs=1e-10 * 10.5)


def test_circular_orbits_work(tmp_path):
    """e0 = 0 exactly (where sigma is undefined) and e decaying towards 0."""
    text = sd.load_scenario("paper-1").to_toml().replace("e = 0.084685", "days = 2.0")
    path = tmp_path / "circular.toml"
    path.write_text(text)
    sc = sd.load_scenario(path, **{"orbit.e0": 0.0, "orbit.hp0_km": 400.0})
    assert "stop.e" not in sc.values
    r = sd.run(sc)
    assert r.status_name == "stopped" and r.t_hours == pytest.approx(48.0, rel=1e-12)
    assert np.isfinite(r.e) and r.e < 1e-3 and r.drp_km < 0
    r = sd.run(sd.load_scenario(sc, **{"orbit.e0": 0.002, "orbit.hp0_km": 180.0, "stop.days": 5.0}))
    assert r.status_name in ("stopped", "reentered") and np.isfinite(r.t_hours) and r.drp_km < 0


@pytest.mark.parametrize("name", ["paper-2-raise", "paper-3-lateral"])
def test_collocation_agrees_with_fine_rk4(name):
    """The switched lift (2.1) and the lateral force (3.1), 10 days: the default collocation
    and RK4 at 256 steps per drag arc agree to 1e-8 (the convergence standard of the default
    settings) in every element, angles in degrees. Measured on paper-2-raise: 8e-11 in e,
    2.9e-9 deg in sigma (16 nodes; 24 nodes and RK4 at 1024 steps agree to 1e-12)."""
    over = {"stop.days": 10.0, "stop.e": 0.0}
    a = sd.run(sd.load_scenario(name, **over))
    b = sd.run(sd.load_scenario(name, **over, **{"solver.method": "rk4", "solver.steps_per_rev": 256}))
    assert a.status_name == b.status_name == "stopped"
    for field in ("e", "p_km", "rp_km", "sigma_deg", "i_deg", "node_deg", "omega_deg", "revolutions"):
        va, vb = float(getattr(a, field)), float(getattr(b, field))
        assert abs(va - vb) <= 1e-8 * max(1.0, abs(vb)), (field, va, vb)


def test_collocation_hands_over_to_rk4_deep_in_the_atmosphere():
    """Re-entry through the surface: the last passes, where the Picard iteration stops
    converging, are integrated by RK4 and the re-entry is located exactly; the time agrees
    with an all-RK4 run."""
    over = {"stop.perigee_altitude_km": -1000.0, "stop.e": 0.0}
    a = sd.run(sd.load_scenario("paper-2-lower", **over))
    b = sd.run(sd.load_scenario("paper-2-lower", **over, **{"solver.method": "rk4"}))
    assert a.status_name == b.status_name == "reentered"
    assert a.hp_km == pytest.approx(0.0, abs=1e-6)
    assert abs(a.t_hours / b.t_hours - 1) < 1e-8
