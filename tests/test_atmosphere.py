"""The piecewise-exponential (non-isothermal) atmosphere and its use by every model."""

import numpy as np
import pytest

import satdrag_jax as sd
from satdrag_jax.atmosphere.laws import STANDARD_TABLE, PiecewiseExponential
from satdrag_jax.constants import R_E_KM
from satdrag_jax.scenario import load_scenario

R1 = 6520.0


def _rho_table(alt_km):
    """Vallado's layer law rho0 exp(-(h - h0)/H) in the layer holding alt_km, kg/m^3."""
    base = [row for row in STANDARD_TABLE if row[0] <= alt_km][-1]
    return base[1] * np.exp(-(alt_km - base[0]) / base[2])


def test_profile_hits_the_table_at_its_nodes_and_is_monotone():
    atm = PiecewiseExponential.standard(R1, R_E_KM)
    alt = np.array([row[0] for row in STANDARD_TABLE])
    ratio = np.asarray(atm.density((R_E_KM + alt) / R1))
    ratio = ratio / ratio[alt == 200.0]
    expected = np.array([row[1] for row in STANDARD_TABLE]) / 2.789e-10
    np.testing.assert_allclose(ratio, expected, rtol=1e-12)
    r = np.linspace((R_E_KM + 90.0) / R1, (R_E_KM + 2000.0) / R1, 4001)
    assert np.all(np.diff(np.asarray(atm.density(r))) < 0.0)
    assert abs(float(atm.density(1.0)) - 1.0) < 1e-12  # normalised at r1


def test_between_nodes_the_profile_stays_near_the_layer_law():
    # Joining the tabulated densities instead of using each layer's H removes the table's
    # jumps; the two differ by at most the table's own inconsistency (under 15 % below 1000 km).
    atm = PiecewiseExponential.standard(R1, R_E_KM)
    ref = float(atm.density((R_E_KM + 200.0) / R1)) / 2.789e-10
    for alt in np.linspace(100.0, 990.0, 90):
        got = float(atm.density((R_E_KM + alt) / R1)) / ref
        assert abs(got / _rho_table(alt) - 1.0) < 0.15, alt


def test_scale_height_and_cutoff():
    atm = PiecewiseExponential.standard(R1, R_E_KM)
    r = (R_E_KM + 205.0) / R1  # layer 200-250 km
    h = float(atm.scale_height(r)) * R1
    assert abs(h - 50.0 / np.log(2.789e-10 / 7.248e-11)) < 1e-9
    rc = atm.cutoff_radius(r, 40.0)
    assert abs(np.log(float(atm.density(r)) / float(atm.density(rc))) - 40.0) < 1e-9


@pytest.fixture(scope="module")
def runs():
    sc = load_scenario("paper-1", **{"atmosphere.model": "piecewise-exponential",
                                     "orbit.hp0_km": 200.0, "stop.e": 0.3, "vehicle.eps": 2e-3})
    return sc, {m: sd.run(sc, model=m) for m in ("exact", "averaged", "laplace")}


def test_every_model_runs_on_it(runs):
    sc, r = runs
    ex, av, la = r["exact"], r["averaged"], r["laplace"]
    assert ex.status_name == av.status_name == la.status_name == "stopped"
    # The first approximation: O(eps) relative (eps = 2e-3 here).
    assert abs(av.t_hours / ex.t_hours - 1.0) < 2e-3
    assert abs(av.drp_km - ex.drp_km) < 0.05
    # Laplace uses the local scale height at perigee: flagged, never "inside validity".
    assert not la.in_validity and av.in_validity
    # The closed forms with the local scale height at the initial perigee: flagged too.
    an = sd.run(sc, model="analytic")
    assert an.status_name == "stopped" and not an.in_validity
    assert abs(an.t_hours / ex.t_hours - 1.0) < 0.05  # measured 3.2 %: H varies 22-30 km here


def test_quadrature_converges_despite_the_layer_kinks(runs):
    # ln rho has kinks at the layer bases, so the Gauss-Legendre average converges only
    # algebraically here (measured: 16 nodes 2.2e-4, 32: 7e-4, 64: 6.9e-5, 128: 2.8e-5
    # against 256). At the default 16 nodes the quadrature error stays under the first
    # approximation's own O(eps) error; more nodes (solver.quadrature_nodes) buy accuracy.
    sc, r = runs
    fine = sd.run(sc.replace(**{"solver.quadrature_nodes": 128}), model="averaged")
    mid = sd.run(sc.replace(**{"solver.quadrature_nodes": 64}), model="averaged")
    model_error = abs(r["averaged"].t_hours / r["exact"].t_hours - 1.0)
    assert abs(r["averaged"].t_hours / fine.t_hours - 1.0) < max(model_error, 5e-4)
    assert abs(mid.t_hours / fine.t_hours - 1.0) < 1.5e-4
