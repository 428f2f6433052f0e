"""Edge cases, each a member of a batch through the model's one compiled function
(tests/_hardening.py; shared with test_properties.py, so no compilation of its own).

Already covered elsewhere (not repeated here): e0 = 0 and a decay towards e = 0 in the exact
model (test_exact.py::test_circular_orbits_work) and the averaged one
(test_models.py::test_averaged_circular_orbit_and_lateral_force); re-entry as a status with
the instant located, against a stop at the same altitude (test_exact.py::
test_reentry_is_a_status_with_an_exact_time); laplace flagged outside its validity and the
command-line warning (test_models.py::test_laplace_flags_runs_outside_its_validity,
test_cli_warns_outside_validity); the step limit of the exact model
(test_exact.py::test_step_limit_status) and of the averaged one, whose propagator laplace
shares (test_models.py::test_slow_orbit_reaches_the_revolution_limit).

Known bugs are strict xfails: the test states the behaviour wanted, and passes (so fails as
an xfail) once the bug is fixed.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from _hardening import (
    FIELDS,
    defaults,
    final_elements,
    initial_elements,
    one_revolution_bound,
    run_members,
)

from satdrag_jax.constants import MU_KM3_S2
from satdrag_jax.dynamics.laplace import VALID_LAMBDA_P_BY_CONTROL

ODE = ("exact", "averaged", "laplace")
FLOATS = ("t_hours", "e", "p_km", "rp_km", "drp_km", "hp_km", "sigma_deg", "i_deg",
          "node_deg", "omega_deg", "lambda_p_min")

#: The edge members of the "time" family, by group (run once per model, in one list).
GROUPS = {
    "circular": [{"orbit.e0": e0} for e0 in (0.0, 5e-324, 1e-300, 1e-15, 1e-12, 1e-9, 1e-6,
                                             1e-5)],
    # Strong drag near the surface: e falls towards 0 (the apogee comes down).
    "to_zero": [{"orbit.e0": e0, "orbit.hp0_km": 165.0, "vehicle.eps": 3e-4, "vehicle.cn": 0.0,
                 "stop.days": 3.0} for e0 in (2e-5, 1e-4, 1e-3, 3e-3, 1e-2)],
    "near_one": [{"orbit.e0": e0, "orbit.theta0_deg": th, "vehicle.eps": 1e-3, "stop.days": 3.0}
                 for e0 in (0.99, 0.999, 0.999999) for th in (0.0, 180.0)],
    # Re-entry in the middle of a run (after 3.7 revolutions), with the drag arcs of the
    # eccentric passes narrower (solver.cutoff 20: shorter steps), as default (40) and wider
    # (120), and stopped 1e-9 km above the surface instead.
    "reentry": [{"orbit.e0": 0.6, "orbit.hp0_km": 110.0, "vehicle.eps": 0.03, "vehicle.cy": 0.0,
                 "stop.days": 10.0, **extra}
                for extra in ({"solver.cutoff": 20.0}, {}, {"solver.cutoff": 120.0},
                              {"stop.perigee_altitude_km": 1e-9})],
    "low_e_laplace": [{"orbit.e0": e0, "orbit.hp0_km": 300.0, "stop.days": 2.0}
                      for e0 in (1e-9, 1e-6, 1e-4, 1e-3, 0.01, 0.02)],
    "eps": [{"vehicle.eps": eps} for eps in (5e-324, 1e-300, 1e-15, 1e-9)]
           + [{"vehicle.eps": eps, "orbit.hp0_km": 250.0} for eps in (0.1, 1.0, 10.0, 1e3)],

}
_ORDER = [(g, i) for g, ms in GROUPS.items() for i in range(len(ms))]


@functools.cache
def _all(model):
    return run_members(model, [m for ms in GROUPS.values() for m in ms])


def group(model, name):
    res = _all(model)
    idx = np.array([k for k, (g, _) in enumerate(_ORDER) if g == name])
    return {k: v[idx] for k, v in res.items()}


def contract(model, r, i=slice(None)):
    """The result contract, for the members ``i``: a known status; finite fields unless
    invalid (then NaN); a step limit only after some progress; a re-entry on the surface."""
    name = np.atleast_1d(r["status_name"][i])
    assert np.isin(name, ("stopped", "reentered", "step_limit", "invalid")).all()
    inv = name == "invalid"
    fields = FLOATS + (() if model == "analytic" else ("revolutions",))
    for f in fields:
        v = np.atleast_1d(r[f][i])
        assert np.all(np.isfinite(v[~inv])), (f, v, name)
        assert np.all(np.isnan(v[inv])), (f, v, name)
    assert not np.atleast_1d(r["in_validity"][i])[inv].any()
    lim = name == "step_limit"
    assert np.all(np.atleast_1d(r["t_hours"][i])[lim] > 0.0), "step limit without progress"
    reent = name == "reentered"
    hp = np.atleast_1d(r["hp_km"][i])[reent]
    assert np.all(hp <= 1e-6) and (model == "analytic" or np.all(np.abs(hp) <= 1e-6))


# --- e0 = 0 exactly, e -> 0 ---------------------------------------------------------------------


@pytest.mark.parametrize("model", ODE)
def test_circular_and_nearly_circular_starts(model):
    r = group(model, "circular")
    if model == "laplace":
        # e -> 0 is far outside the asymptotics (lambda p -> 0): flagged, whatever it gives
        # (0 < e0 <= 1e-12 says invalid, with NaN results:
        # test_laplace_tiny_nonzero_eccentricity_runs_or_says_invalid).
        contract(model, r)
        ran = r["status_name"] != "invalid"
        assert not r["in_validity"].any() and np.all(r["lambda_p_min"][ran] < 1.0)
        return
    contract(model, r)
    assert (r["status_name"] == "stopped").all()  # 1 day at 200 km: no re-entry
    x0, x1 = initial_elements(r), final_elements(r)
    assert np.all(x1["a"] < x0["a"]) and np.all(r["drp_km"] < 0.0)
    assert np.all(r["e"] < 1e-3)
    if model == "exact":
        av = group("averaged", "circular")
        # The decay of the focal parameter, exact against averaged, within 2e-3 (the
        # osculating e of the exact orbit oscillates at O(eps) about the mean).
        dp_ex, dp_av = r["p_km"] - x0["p"], av["p_km"] - x0["p"]
        np.testing.assert_allclose(dp_ex, dp_av, rtol=2e-3)


def test_laplace_tiny_nonzero_eccentricity_runs_or_says_invalid():
    """For 0 < e0 <= 1e-12 the asymptotic rates blow up; the run says so ('invalid') rather
    than spend its step budget at h -> 0 and end 'step_limit' at t = 0."""
    r = group("laplace", "circular")
    for j, m in enumerate(GROUPS["circular"]):
        if m["orbit.e0"] in (1e-15, 1e-12):
            contract("laplace", r, j)


def test_exact_revolutions_of_a_circular_orbit():
    ex, av = group("exact", "circular"), group("averaged", "circular")
    period_h = 2 * math.pi * math.sqrt((6378.137 + 200.0) ** 3 / MU_KM3_S2) / 3600.0
    assert np.all(np.abs(av["revolutions"] - 24.0 / period_h) < 0.05)  # the mean count
    assert np.all(np.abs(ex["revolutions"] - av["revolutions"]) < 1.0)


def test_eccentricity_decays_towards_zero():
    """Strong drag from near-circular orbits down to re-entry: the averaged e falls towards 0
    (by 1/2 to 1/60), through the region where the line of apsides is undefined; the exact
    osculating e ends at the O(eps rho) its own drag forces in the last, deep pass
    (measured 0.007); both re-enter, located, within a revolution of each other."""
    ex, av = group("exact", "to_zero"), group("averaged", "to_zero")
    for model, r in (("exact", ex), ("averaged", av)):
        contract(model, r)
        assert (r["status_name"] == "reentered").all()
        x0, x1 = initial_elements(r), final_elements(r)
        assert np.all(x1["a"] < x0["a"]) and np.all(x1["ra"] < x0["ra"])
    assert np.all(av["e"] < 0.5 * av["in:orbit.e0"])
    assert np.all(ex["e"] < 0.02)
    period_h = 2 * np.pi * np.sqrt(initial_elements(ex)["a"] ** 3 / MU_KM3_S2) / 3600.0
    assert np.all(np.abs(ex["t_hours"] - av["t_hours"]) < period_h)


# --- e0 close to 1 ------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ODE)
def test_nearly_parabolic_orbits(model):
    r = group(model, "near_one")
    contract(model, r)
    assert (r["status_name"] == "stopped").all()
    x0, x1 = initial_elements(r), final_elements(r)
    assert np.all(x1["a"] <= x0["a"] * (1 + 1e-13)) and np.all(x1["ra"] <= x0["ra"] * (1 + 1e-13))
    assert np.all(r["e"] < 1.0)
    at_perigee = r["in:orbit.theta0_deg"] == 0.0
    assert np.all(x1["a"][at_perigee] < x0["a"][at_perigee])  # the first pass has drag
    if model == "exact":  # within the averaging bound of test_properties.py
        av = group("averaged", "near_one")
        xa = final_elements(av)
        for k in ("a", "ra"):
            bound = one_revolution_bound(x0[k], xa[k] - x0[k], av["revolutions"],
                                         av["drp_km"], r["in:atmosphere.H_km"])
            assert np.all(np.abs(x1[k] - xa[k]) <= bound), k


def test_analytic_nearly_parabolic_orbit():
    r = run_members("analytic", [{"orbit.e0": e0, "stop.e": 0.5} for e0 in (0.99, 0.999)])
    contract("analytic", r)
    assert (r["status_name"] == "stopped").all() and np.all(r["t_hours"] > 0.0)
    assert np.all(r["drp_km"] < 0.0)


# --- the perigee reaching the surface mid-run ---------------------------------------------------


@pytest.mark.parametrize("model", ("exact", "averaged"))
def test_reentry_mid_run_is_located(model):
    """The perigee reaches the surface after 3.7 revolutions (e 0.6 -> 0.01): re-entered,
    the perigee on the surface (the event located inside the step, not at its end: a step of
    the last, full-revolution pass is ~80 s, 2e-3 of the run), at the instant a stop 1e-9 km
    above the surface finds; and the same instant to 1e-6 with the eccentric passes
    integrated in shorter or longer steps (solver.cutoff 20 / 120 instead of 40; measured
    2.5e-7 and 1.6e-6: the integration error of those passes, ~h^4)."""
    r = group(model, "reentry")
    contract(model, r)
    fine, default, wide, at_surface = range(4)
    assert list(r["status_name"]) == ["reentered"] * 3 + ["stopped"]
    assert r["revolutions"][default] > 3.0  # mid-run, not in the first pass
    assert np.all(np.abs(r["hp_km"]) <= 1e-6)
    t = r["t_hours"]
    assert abs(t[at_surface] / t[default] - 1.0) < 1e-9, t
    assert abs(t[fine] / t[default] - 1.0) < 1e-6, t
    assert abs(t[wide] / t[default] - 1.0) < 1e-5, t
    if model == "averaged":
        ex = group("exact", "reentry")
        period_h = 2 * math.pi * math.sqrt(initial_elements(r)["a"][0] ** 3 / MU_KM3_S2) / 3600
        assert abs(ex["t_hours"][default] - t[default]) < period_h  # within a revolution


# --- laplace far outside its validity -----------------------------------------------------------


def test_laplace_says_when_it_is_outside_its_validity():
    """At small e (lambda p = e p r1 / H << 20) the asymptotic rates grow like
    1 / sqrt(lambda p), and vanish at e = 0: the answers are far off. Measured (here and in
    the "circular" group, 200 km): e0 = 0 does not decay at all (exact: a falls 9.3 km in the
    day); 1e-9 <= e0 <= 1e-5 re-enter within 0.02-2.6 h (exact: no re-entry); e0 = 1e-4
    loses 130 times the exact fall of a, e0 = 1e-3 3 times; e0 = 0.01 (lambda p = 3.4) is
    right to 1e-3. Every such run says so through ``in_validity`` (and the command line and
    the study report print a warning); the status does not."""
    la = group("laplace", "low_e_laplace")
    ex = group("exact", "low_e_laplace")
    contract("laplace", la)
    assert not la["in_validity"].any()
    assert np.all(la["lambda_p_min"] < VALID_LAMBDA_P_BY_CONTROL["none"])
    assert (ex["status_name"] == "stopped").all()  # the truth: no re-entry in 2 days
    wrong = la["status_name"] != ex["status_name"]
    assert wrong.any()  # garbage, flagged
    x0 = initial_elements(la)
    da_la, da_ex = final_elements(la)["a"] - x0["a"], final_elements(ex)["a"] - x0["a"]
    assert np.max(np.abs(da_la / da_ex)) > 100.0


# --- huge and tiny eps --------------------------------------------------------------------------


@pytest.mark.parametrize("model", ODE)
def test_tiny_eps_leaves_the_orbit_unchanged(model):
    r = group(model, "eps")
    tiny = r["in:vehicle.eps"] <= 1e-9
    contract(model, r)
    assert (r["status_name"][tiny] == "stopped").all()
    x0, x1 = initial_elements(r), final_elements(r)
    # The change is linear in eps: this orbit loses 0.58 eps of its a in the day.
    scale = r["in:vehicle.eps"][tiny]
    assert np.all(np.abs(x1["a"][tiny] / x0["a"][tiny] - 1.0) <= scale + 1e-15)


@pytest.mark.parametrize("model", ODE)
def test_huge_eps_reenters_or_says_invalid(model):
    """eps = 10 and 1e3 (the small parameter not small): the craft comes down within a few
    revolutions. Every model must end 're-entered' with the perigee on the surface, or
    'invalid'; eps = 0.1 and 1 the contract only."""
    r = group(model, "eps")
    contract(model, r)
    huge = np.flatnonzero(r["in:vehicle.eps"] >= 10.0)
    contract(model, r, huge)
    assert np.isin(r["status_name"][huge], ("reentered", "invalid")).all(), r["status_name"][huge]
    # Stricter than the contract, which allows 'invalid': every model re-enters, the exact
    # one at eps = 1e3 included.
    assert (r["status_name"][huge] == "reentered").all(), r["status_name"][huge]


def test_analytic_without_drag():
    """Without drag the closed forms never reach the stop: no 'stopped' at t = inf (the
    non-finite end is reported invalid)."""
    r = run_members("analytic", [{"vehicle.eps": 0.0}, {"vehicle.cx": 0.0}])
    contract("analytic", r)
    assert not (r["status_name"] == "stopped").any() or np.all(r["drp_km"] == 0.0)


def test_analytic_stop_at_zero_eccentricity():
    """stop.e = 0, which the closed forms cannot reach: a status, not NaN elements."""
    r = run_members("analytic", [{"stop.e": 0.0}])
    contract("analytic", r)


@pytest.mark.parametrize("model", ["analytic"])  # the only family that varies stop.e
def test_batch_member_with_stop_above_e0(model):
    """The scenario rule stop.e <= e0 holds for a batch member too: such a member is
    'invalid' (without the rule the analytic model returns a negative time with 'stopped'),
    the others run."""
    r = run_members(model, [{"orbit.e0": 0.05, "stop.e": 0.1}, {"orbit.e0": 0.05, "stop.e": 0.04}])
    contract(model, r)
    assert r["status_name"][0] == "invalid" and r["status_name"][1] != "invalid"


# --- extreme values the scenario file admits ----------------------------------------------------

EXTREMES = {  # key: values inside the schema's ranges
    "orbit.e0": [0.0, 5e-324, 1e-12, 0.99, 0.999999, 1 - 1e-15],
    "orbit.hp0_km": [1e-9, 1e4, 1e6, 1e12],
    "orbit.sigma0_deg": [-1e6, 1e6],
    "orbit.theta0_deg": [-1e6, 1e6],
    "orbit.i0_deg": [180.0, 1e-300],
    "orbit.node0_deg": [1e6],
    "atmosphere.H_km": [1e-300, 1e-6, 1e6, 1e300],
    "atmosphere.r1_km": [1.0, 6378.137, 1e5, 1e6],
    "vehicle.eps": [5e-324, 1e-300, 1e300],
    "vehicle.cx": [1e-300, 1e6, 1e300],
    "vehicle.cy": [-1e300, 1e300, 1e3],
    "vehicle.cn": [-1e300, 1e300, 1e3],
    "stop.days": [1e-300, 1e-9],
    "stop.perigee_altitude_km": [-1e300, 1e300, 0.0, 200.0],
    "solver.cutoff": [5.0, 700.0],
}
# Slow models only: long spans would keep the exact batch running for minutes.
SLOW_ONLY = {"stop.days": [1e6, 1e300]}

# Where the contract fails (strict xfails; the reason names the bug).
KNOWN: dict[tuple[str, str, float], str] = {}


def _extreme_cases():
    cases = []
    for model in ODE:
        table = {**EXTREMES, **(SLOW_ONLY if model != "exact" else {})}
        for key, values in table.items():
            for v in values:
                why = KNOWN.get((model, key, v))
                marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
                cases.append(pytest.param(model, key, v, marks=marks, id=f"{model}-{key}={v:g}"))
    return cases


@functools.cache
def _extremes(model):
    table = {**EXTREMES, **(SLOW_ONLY if model != "exact" else {})}
    members = [{k: v} for k, vs in table.items() for v in vs]
    res = run_members(model, members)
    index = {(k, v): j for j, (k, v) in enumerate((k, v) for k, vs in table.items() for v in vs)}
    return res, index


@pytest.mark.parametrize("model, key, value", _extreme_cases())
def test_extreme_values_end_with_a_result_or_a_status(model, key, value):
    res, index = _extremes(model)
    j = index[(key, value)]
    contract(model, res, j)
    if res["status_name"][j] == "stopped":
        # Some stop condition holds at the end.
        d = {**defaults("time"), key: value}
        t_stop = d["stop.days"] * 24.0
        at_time = abs(res["t_hours"][j] / t_stop - 1.0) <= 1e-9
        at_alt = res["hp_km"][j] <= d["stop.perigee_altitude_km"] + 1e-6
        assert at_time or at_alt, {f: res[f][j] for f in FIELDS}
