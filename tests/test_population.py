"""The thermosphere from many decays: the joint fit of one density correction to a population.

A synthetic population is made with the population's own model and a known correction (a
storm-like bump, mean zero in time as the fit's level is), with noise on the semi-major axes;
the joint fit must recover the correction within its standard errors, and the joint cost's
Jacobian must be the derivative of the model (central differences). The readers, the
manoeuvre screening and the correction file's rules (carried after its end, refused before
its start, refused with other NRLMSIS inputs) are checked on small inputs.
"""

import datetime

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared_data import SPACE_WEATHER, needs_space_weather

from satdrag_jax.atmosphere.correction import (
    CARRY_MEAN_DAYS,
    CARRY_RELAX_DAYS,
    CorrectionError,
    DensityCorrection,
    load_correction,
)
from satdrag_jax.atmosphere.laws import daily_series
from satdrag_jax.estimation import density_estimate as E
from satdrag_jax.estimation import population as P
from satdrag_jax.estimation.histories import Histories, History
from satdrag_jax.estimation.observations import Observations

jax.config.update("jax_enable_x64", True)

DAY0 = datetime.date(2026, 1, 15)
N_DAYS = 24
HEIGHTS = (350.0, 500.0)
PERIGEES_KM = (320.0, 360.0, 400.0, 440.0, 480.0, 520.0)
B_TRUE = (0.012, 0.02, 0.03, 0.015, 0.025, 0.04)
NOISE_KM = 0.01


def _storm(n_days, n_h):
    """A bump of 0.35 in ln rho three days wide (its curvature, 0.08 per day^2, well inside
    the prior's), larger higher up as storms are, less its mean over the span."""
    k = np.arange(n_days)
    bump = 0.35 * np.exp(-0.5 * ((k - 9.0) / 3.0) ** 2)
    d = bump[:, None] * np.linspace(0.8, 1.2, n_h)[None, :]
    return d - d.mean(axis=0)


@pytest.fixture(scope="module")
def synthetic():
    shared = E.population_inputs(DAY0, N_DAYS, HEIGHTS, SPACE_WEATHER)
    rng = np.random.default_rng(5)
    rows = []
    for j, hp in enumerate(PERIGEES_KM):
        t = np.sort(rng.uniform(0.2, N_DAYS - 0.5, 48))
        a = np.full(t.size, P.R_E_KM + hp + 5.0)
        rows.append(P._object(t, a, np.full(t.size, 0.0007), (0.0, 0.0), N_DAYS))
    objects = jax.tree_util.tree_map(lambda *x: np.stack(x), *rows)
    d_true = _storm(N_DAYS, len(HEIGHTS))
    model, _ = P._functions()
    ln_b = np.log(np.array(B_TRUE))
    a_true = P._call(model, shared, objects, ln_b, np.zeros(len(rows)), d_true)
    a_obs = a_true + NOISE_KM * rng.standard_normal(a_true.shape)
    objects = objects._replace(a=np.where(objects.w > 0, a_obs, a_true))
    pop = P.Population(DAY0, N_DAYS, objects, tuple(str(j) for j in range(len(rows))),
                       tuple(f"synthetic {j}" for j in range(len(rows))),
                       np.full(len(rows), 48), [])
    return shared, pop, d_true, ln_b


@needs_space_weather
def test_the_jacobian_is_the_derivative_of_the_model(synthetic):
    """The structured forward sensitivities against central differences of the model, in
    ln B, the start's a and a direction of d: to 1e-6 of the derivative (the differences'
    truncation error at these steps is about 1e-9 of it)."""
    shared, pop, d_true, ln_b = synthetic
    model, jac = P._functions()
    obj = pop.objects
    da = np.zeros(ln_b.size)
    _, j_own, j_d = P._call(jac, shared, obj, ln_b, da, d_true)
    rng = np.random.default_rng(1)
    direction = rng.standard_normal(d_true.shape)
    cases = [(1e-4 * np.ones_like(ln_b), 0.0, 0.0, j_own[..., 0]),
             (0.0, 1e-3 * np.ones_like(ln_b), 0.0, j_own[..., 1]),
             (0.0, 0.0, 1e-4, np.einsum("nmkl,kl->nm", j_d, direction))]
    for h_b, h_a, h_d, exact in cases:
        step = np.max([np.max(h_b), np.max(h_a), h_d])
        up = P._call(model, shared, obj, ln_b + h_b, da + h_a, d_true + h_d * direction)
        down = P._call(model, shared, obj, ln_b - h_b, da - h_a, d_true - h_d * direction)
        fd = (up - down) / (2.0 * step)
        w = pop.objects.w > 0
        scale = np.max(np.abs(exact[w]))
        assert scale > 0
        assert np.max(np.abs(fd - exact)[w]) <= 1e-6 * scale


@needs_space_weather
def test_a_storm_like_correction_is_recovered_within_its_standard_errors(synthetic):
    shared, pop, d_true, ln_b = synthetic
    fit = P.fit_population(pop, shared)
    assert fit.converged
    z = (fit.d - d_true) / fit.d_stderr
    # The posterior's errors hold the truth: 99.7 % of normal deviates lie inside 3 sigma,
    # and the prior's smoothing bias at the bump is a fraction of a sigma.
    assert np.max(np.abs(z)) < 3.0, np.abs(z).max()
    peak = int(np.argmax(d_true[:, 0]))
    assert np.all(fit.d_stderr[peak] < 0.1)  # the data determine the storm, not the prior
    assert np.max(np.abs(fit.ln_b - ln_b) / fit.ln_b_stderr) < 3.0
    # the misfit is the noise put in
    assert np.all(np.abs(fit.rms_km / NOISE_KM - 1.0) < 0.3)


@needs_space_weather
def test_without_the_correction_the_storm_is_left_in_the_misfit(synthetic):
    shared, pop, _, _ = synthetic
    fit = P.fit_population(pop, shared, correction=False, passes=1)
    assert np.median(fit.rms_km) > 3.0 * NOISE_KM


def _decay(t, hp0_km, rate_km_day, catalogue):
    """A history of near-circular sets decaying at a constant rate (a in km)."""
    a = P.R_E_KM + hp0_km + 5.0 - rate_km_day * t
    return History(f"{catalogue}.tle", catalogue, f"object {catalogue}", _observations(t, a))


def _observations(t, a):
    epoch = np.datetime64("2026-01-15T00:00:00", "us") + (t * 86_400e6).astype("timedelta64[us]")
    e = np.full(t.size, 0.0007)
    return Observations(epoch, t - t[0], e, a, a * (1 - e) - P.R_E_KM, a * (1 + e) - P.R_E_KM,
                        "synthetic")


def test_a_manoeuvring_object_is_left_out_with_its_reason():
    t = np.arange(0.0, 40.0, 0.5)
    free = _decay(t, 420.0, 0.08, "1")
    raised = _decay(t, 420.0, 0.08, "2")
    jump = np.where(t > 20.0, 3.0, 0.0)  # a 3-km raise on day 20
    raised = raised._replace(observations=_observations(t, raised.observations.a_km + jump))
    few = _decay(t[:10], 420.0, 0.08, "3")
    pop = P.population(Histories([free, raised, few], []), "2026-01-15", "2026-02-24")
    assert pop.catalogue == ("1",)
    reasons = {x["catalogue"]: x["reason"] for x in pop.left_out}
    assert "manoeuvre" in reasons["2"] and "2026-02-0" in reasons["2"]
    assert "10 sets in the span" in reasons["3"]


def _correction(n_days=20, n_h=2):
    values = 0.1 * np.sin(np.arange(n_days) / 3.0)[:, None] * np.ones((1, n_h))
    return DensityCorrection(DAY0, np.array([300.0, 500.0][:n_h]), values,
                             np.full_like(values, 0.05), "daily",
                             ({"catalogue": "1", "name": "x", "ballistic_coefficient_m2_kg": 0.01,
                               "rms_m": 30.0, "sets": 40},), (), {"note": "test"})


def test_a_correction_file_round_trips(tmp_path):
    corr = _correction()
    path = corr.save(tmp_path / "corr.nc")
    back = load_correction(path)
    assert back.day0 == corr.day0 and back.inputs == "daily"
    np.testing.assert_array_equal(back.values, corr.values)
    np.testing.assert_array_equal(back.stderr, corr.stderr)
    assert back.objects == corr.objects and back.info == corr.info
    assert load_correction(path) is back  # one object per file: compiled runs keyed by it
    with pytest.raises(CorrectionError, match="cannot read"):
        load_correction(tmp_path / "absent.nc")
    (tmp_path / "bad.nc").write_text("not netCDF")
    with pytest.raises(CorrectionError, match="bad.nc"):
        load_correction(tmp_path / "bad.nc")


def test_outside_its_span_a_correction_is_carried_forward_or_refused():
    corr = _correction()
    inside = corr.on_days(DAY0 + datetime.timedelta(days=3), 5)
    np.testing.assert_array_equal(inside, corr.values[3:8])
    after = corr.on_days(corr.last_day, 1 + 54)
    held = corr.values[-CARRY_MEAN_DAYS:].mean(axis=0)
    np.testing.assert_allclose(after[0], corr.values[-1])
    np.testing.assert_allclose(after[27], held * np.exp(-27.0 / CARRY_RELAX_DAYS))
    np.testing.assert_allclose(after[54], held * np.exp(-2.0), rtol=1e-12)
    with pytest.raises(CorrectionError, match="starts 2026-01-15"):
        corr.on_days(DAY0 - datetime.timedelta(days=1), 3)


@needs_space_weather
def test_a_scenario_applies_a_correction_and_refuses_one_that_does_not_apply(tmp_path):
    from satdrag_jax import params
    from satdrag_jax.atmosphere import space_weather as swx
    from satdrag_jax.constants import R_E_KM, hours_to_tau
    from satdrag_jax.scenario import build_scenario
    from satdrag_jax.schema import ScenarioError

    corr = _correction()
    path = str(corr.save(tmp_path / "corr.nc"))
    base = {"orbit": {"hp0_km": 400.0, "e0": 0.001},
            "atmosphere": {"model": "msis", "activity": "history", "geomagnetic": "history",
                           "date": "2026-01-20", "r1_km": R_E_KM + 400.0},
            "vehicle": {"area_m2": 1.0, "mass_kg": 100.0, "cd": 2.2}, "stop": {"days": 5.0}}
    with swx.use_space_weather(SPACE_WEATHER):
        plain = build_scenario("plain", base, {})
        with_corr = build_scenario("corr", {**base, "atmosphere": {
            **base["atmosphere"], "correction": path}}, {})
        laws = []
        for sc in (plain, with_corr):
            config, values = params.split(sc)
            laws.append(params.build(values, config).atmosphere.law)
        tau = hours_to_tau(24.0 * 2.0, R_E_KM + 400.0)  # 2026-01-22, day 7 of the correction
        ratio = float(laws[1].at(tau).density(1.05) / laws[0].at(tau).density(1.05)
                      * np.exp(laws[1].ln_rho1 - laws[0].ln_rho1))
        # at 1.05 r1 (739 km), above the top node (500 km): the top node's value, read as
        # the law reads its days (day 0 is 2026-01-20, its centre at x = 0)
        x = daily_series(jnp.asarray(corr.on_days(datetime.date(2026, 1, 20), 30)[:, 1]), 1.5)
        assert ratio == pytest.approx(float(np.exp(x)), rel=1e-9)
        early = {**base["atmosphere"], "correction": path, "date": "2026-01-10"}
        with pytest.raises(ScenarioError, match="starts 2026-01-15"):
            build_scenario("early", {**base, "atmosphere": early}, {})
        constant_ap = {**base["atmosphere"], "correction": path, "geomagnetic": "constant"}
        with pytest.raises(ScenarioError, match="geomagnetic"):
            build_scenario("ap", {**base, "atmosphere": constant_ap}, {})


POPULATION = SPACE_WEATHER.parent / "population"
needs_population = pytest.mark.skipif(not (POPULATION / "26958.tle").is_file(),
                                      reason=f"needs {POPULATION}, the shared data")


@needs_space_weather
@needs_population
def test_the_density_command_refuses_bad_input_in_one_line(tmp_path, capsys):
    from satdrag_jax.cli import main

    one = str(POPULATION / "26958.tle")
    sw = ["--space-weather", str(SPACE_WEATHER)]
    cases = [(["--from", "2026-04-01", "--to", "2026-05-10"], "last observed day 2026-04-26"),
             (["--from", "2026-01-15", "--to", "2026-01-20"], "sets in the span, 20 needed"),
             (["--from", "2026-01-15", "--to", "2026-03-01", "--heights", "300,x"], "--heights"),
             (["--from", "2026-01-15", "--to", "2026-03-01", "--out", str(tmp_path / "c.txt")],
              "must be a netCDF file")]
    for extra, words in cases:
        assert main(["density", one, *extra, *sw]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err


@needs_space_weather
@needs_population
@pytest.mark.nightly
def test_the_density_command_and_its_correction_in_a_decay_forecast(tmp_path, capsys):
    """``satdrag density`` on four real objects over 26 days writes a correction that
    ``satdrag reentry --decay-at --density-correction`` then uses, carried forward past its
    end; a prediction whose sets start before it, and a span past the observed space weather,
    are one line each."""
    import json

    from satdrag_jax.cli import main

    files = [str(POPULATION / f"{n}.tle") for n in ("26958", "33412", "35686", "38764")]
    out = tmp_path / "corr.nc"
    sw = ["--space-weather", str(SPACE_WEATHER)]
    code = main(["density", *files, "--from", "2026-01-25", "--to", "2026-02-20",
                 "--out", str(out), "--json", *sw])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    rep = json.loads(captured.out)
    assert rep["first_day"] == "2026-01-25" and rep["last_day"] == "2026-02-19"
    assert len(rep["objects"]) + len(rep["left_out"]) == 4 and rep["converged"]
    corr = load_correction(out)
    assert corr.values.shape == (26, 3) and np.all(np.isfinite(corr.stderr))
    argv = ["reentry", files[0], "--as-of", "2026-03-10", "--horizon-days", "20", "--n", "40",
            "--decay-at", "2026-03-20", "--json", *sw]
    main([*argv, "--density-correction", str(out)])
    rep = json.loads(capsys.readouterr().out)
    assert rep["status"] == "no_reentry_within_horizon"
    q = rep["decay_at"]["2026-03-20T00:00:00Z"]
    assert q["a_km"]["p5"] < q["a_km"]["p50"] < q["a_km"]["p95"]
    assert q["hp_km"]["p50"] < q["a_km"]["p50"] - 6378.137  # e > 0: perigee below mean height
    assert "density correction of 2026-01-25 to 2026-02-19" in rep["fit"]["density"]
    early = [*argv[:2], "--as-of", "2026-02-20", "--n", "40", "--density-correction", str(out), *sw]
    assert main(early) == 2
    assert "starts 2026-01-25" in capsys.readouterr().err
    assert main(["density", *files, "--from", "2026-04-01", "--to", "2026-05-10", *sw]) == 2
    assert "last observed day 2026-04-26" in capsys.readouterr().err
