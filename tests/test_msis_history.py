"""NRLMSIS driven by its daily inputs (``atmosphere.activity = "history"``, the re-entry model).

The inputs ([`activity_series`]) are read from the space-weather file (the shared SW-All.csv,
``tests/_shared_data.py``) as NRLMSIS takes them and as known on a date: the F10.7 of the day
before, the mean of the 81 days before (trailing, never the file's centred column), the day's Ap,
then a stated forecast. The law ([`MsisActivity`]) reads them through tables in the daily
offset, the season and Ap. Here: the series against the raw file, no look-ahead, the forecast's
skill, the futures, the law against pymsis itself, its corrections and its smoothness in time,
a run's invariants, and the scenario keys.

Cost: the tables of four lattice fluxes take about 10 s of pymsis; the Kosmos 482 scenario's
nine-flux ones about 20 s more (the module's fixtures, once per session).
"""

import csv
import datetime

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared_data import SPACE_WEATHER, needs_space_weather

import satdrag_jax as sd
from satdrag_jax import params
from satdrag_jax.atmosphere import msis as M
from satdrag_jax.atmosphere import space_weather as SW
from satdrag_jax.atmosphere.activity import (
    FORECAST_LEADS,
    activity_futures,
    activity_series,
    forecast_daily,
    forecast_weights,
)
from satdrag_jax.atmosphere.laws import Geodetic
from satdrag_jax.atmosphere.msis_activity import (
    MsisActivity,
    day_of_year_phase,
    msis_activity_tables,
)
from satdrag_jax.constants import R_E_KM, hours_to_tau
from satdrag_jax.dynamics import laplace
from satdrag_jax.dynamics.exact import TAU
from satdrag_jax.propagators import averaged
from satdrag_jax.schema import ScenarioError

pytest.importorskip("pymsis")
pytestmark = needs_space_weather
R1 = 6520.0
FLUXES = M.msis_flux_nodes(100.0, 141.0)  # four lattice fluxes: 84.1, 100, 118.9, 141.4 sfu


@pytest.fixture(scope="module")
def rows():
    """The shared SW-All.csv read with the csv module alone: ``{date: row}``."""
    with open(SPACE_WEATHER, newline="") as fh:
        return {r["DATE"]: r for r in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def tables():
    return msis_activity_tables(FLUXES, -40.0, 40.0)


def _day(d: str, k: int = 0) -> str:
    return (datetime.date.fromisoformat(d) + datetime.timedelta(days=k)).isoformat()


def test_the_series_is_what_nrlmsis_takes_from_the_file(rows):
    """Day by day: the F10.7 of the day before, the mean F10.7 of the 81 days before, the
    day's Ap; after the file's last observed day, its own daily predictions (PRD rows)."""
    first = "2026-01-10"
    s = activity_series(SPACE_WEATHER, first, 140)
    last_obs = max(d for d, r in rows.items() if r["F10.7_DATA_TYPE"] in ("OBS", "INT"))
    for k in (0, 10, 50, 100, 120, 139):
        d = _day(first, k)
        assert s.f107[k] == float(rows[_day(d, -1)]["F10.7_OBS"]), d
        window = [float(rows[_day(d, -j)]["F10.7_OBS"]) for j in range(1, 82)]
        assert s.f107a[k] == pytest.approx(np.mean(window), abs=1e-9), d
        assert s.ap[k] == float(rows[d]["AP_AVG"]), d
        assert bool(s.known[k]) == (d <= last_obs), d
    assert not s.f107.flags.writeable


def test_nothing_after_the_as_of_date_is_seen(tmp_path, rows):
    """The series as of 2026-02-10 from the shared file equals the one from a copy whose every
    row from that day on is replaced (observed and predicted values alike)."""
    as_of = "2026-02-10"
    with open(SPACE_WEATHER, newline="") as fh:
        reader = csv.DictReader(fh)
        out = [dict(r) for r in reader]
        header = reader.fieldnames
    for r in out:
        if r["DATE"] >= as_of:
            r["F10.7_OBS"], r["AP_AVG"] = "300.0", "250"
    path = tmp_path / "SW-All.csv"
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, header)
        w.writeheader()
        w.writerows(out)
    a = activity_series(SPACE_WEATHER, "2026-01-01", 120, as_of=as_of)
    b = activity_series(path, "2026-01-01", 120, as_of=as_of)
    for field in ("f107", "f107a", "ap", "known"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.known.sum() == 40  # 2026-01-01 .. 02-09
    futures_a = activity_futures(SPACE_WEATHER, a, 8, np.random.default_rng(3))
    futures_b = activity_futures(path, b, 8, np.random.default_rng(3))
    for x, y in zip(futures_a, futures_b):
        np.testing.assert_array_equal(x, y)


def test_the_forecast_beats_holding_the_mean_out_of_sample():
    """Weights fitted on the first half of the file's observed days (1998-2012), scored on the
    second (2012-2026): the daily F10.7 a day ahead to 11.3 sfu rms against 20.0 for the held
    81-day mean, and at every lead up to 40 days no worse than holding it (measured: 20.2 vs
    21.2 at 14 days, 22.6 vs 22.9 at 40)."""
    sw = SW.load_space_weather(SPACE_WEATHER)
    ok = np.isin(sw.kind, SW.OBSERVED_TYPES)
    f = SW.fill_forward(sw.f107[ok])
    half = f.size // 2
    weights = forecast_weights(tuple(f[:half]))
    assert weights.shape == (FORECAST_LEADS, 2)
    t = np.arange(half + 120, f.size - 81)
    fc = forecast_daily(f, weights, 40, t)
    mean = np.array([f[i - 81:i].mean() for i in t])
    for lead, bound in ((1, 12.0), (14, 21.0), (40, 23.0)):
        actual = f[t + lead - 1]
        err = np.sqrt(np.mean((actual - fc[:, lead - 1]) ** 2))
        hold = np.sqrt(np.mean((actual - mean) ** 2))
        assert err < min(bound, hold), (lead, err, hold)


def test_futures_keep_the_known_days_and_spread_with_the_lead():
    s = activity_series(SPACE_WEATHER, "2026-01-10", 120, as_of="2026-02-10")
    f, fa, ap = activity_futures(SPACE_WEATHER, s, 400, np.random.default_rng(0))
    k = int(s.known.sum())  # the as-of day's index
    np.testing.assert_allclose(f[:, :k + 1], np.broadcast_to(s.f107[:k + 1], (400, k + 1)))
    np.testing.assert_allclose(fa[:, :k + 1], np.broadcast_to(s.f107a[:k + 1], (400, k + 1)))
    np.testing.assert_allclose(ap[:, :k], np.broadcast_to(s.ap[:k], (400, k)))
    assert np.all(f > 0.0) and np.all(ap >= 0.0)
    spread = [np.subtract(*np.percentile(fa[:, k + lead], [95, 5])) for lead in (2, 20, 60)]
    assert spread[0] < spread[1] < spread[2], spread
    # The members' median follows the central forecast to within its spread.
    assert abs(np.median(f[:, k + 5]) - s.f107[k + 5]) < 0.3 * np.std(f[:, k + 5])


def test_the_flux_nodes_are_the_lattice_and_cover_the_range():
    nodes = M.msis_flux_nodes(65.8, 231.9)
    assert nodes[0] <= 65.8 < nodes[1] and nodes[-2] < 231.9 <= nodes[-1]
    np.testing.assert_allclose(np.diff(np.log(nodes)), np.log(2.0) / 4, rtol=1e-12)
    assert 100.0 in nodes and len(nodes) == 9
    assert len(M.msis_flux_nodes(150.0, 150.0)) == 4  # the spline in ln F needs four


def _law(tables, f107, f107a, ap, day="2001-03-01", r1=R1):
    """The law with constant inputs over three days from ``day`` (and ln rho1)."""
    phase = day_of_year_phase(datetime.date.fromisoformat(day).toordinal())
    return MsisActivity.from_tables(tables, np.full(3, f107), np.full(3, f107a), np.full(3, ap),
                                    phase, r1)


@pytest.mark.parametrize("f107, f107a, ap, day", [
    (100.0, 100.0, 15.0, "2001-01-01"),   # the table's reference activity, in winter
    (130.0, 110.0, 15.0, "2001-04-05"),   # a daily offset, near the April maximum
    (90.0, 118.0, 48.0, "2001-07-20"),    # below the mean, July minimum, a storm-like Ap
    (120.0, 95.0, 7.0, "2001-10-30"),     # quiet, the October maximum
])
def test_the_law_is_nrlmsis_with_these_inputs(tables, f107, f107a, ap, day):
    """Against pymsis's own global mean (64 latitudes, the day itself) at 150-700 km: within
    2 %, the measured error of reading the season, the daily offset and Ap as separate terms
    (1.5 %, the module docstring), far inside what the global mean misses of any one pass."""
    law, ln_rho1 = _law(tables, f107, f107a, ap, day)
    alt = np.array([150.0, 200.0, 300.0, 400.0, 500.0, 700.0])
    doy = datetime.date.fromisoformat(day).timetuple().tm_yday
    # At the middle of the first day: the law's phase of the year is the day's centre.
    tau = hours_to_tau(12.0, R1)
    got = np.exp(np.asarray(law.at(tau).ln_density((R_E_KM + alt) / R1)) + float(ln_rho1))
    ref = M.msis_global_mean(alt, f107, f107a, ap, doy)
    np.testing.assert_allclose(got, ref, rtol=0.02)


def test_the_geomagnetic_response_grows_with_height(tables):
    """A storm's Ap 144 against Ap 15 at F10.7 = F10.7a = 100 sfu: the density ratio at 400 km
    exceeds that at 200 km (pymsis: about 1.6 against 1.25), as one factor for all heights
    could not say."""
    quiet, q1 = _law(tables, 100.0, 100.0, 15.0)
    storm, s1 = _law(tables, 100.0, 100.0, 144.0)
    r = (R_E_KM + np.array([200.0, 400.0])) / R1
    ratio = np.exp(np.asarray(storm.at(0.0).ln_density(r)) + float(s1)
                   - np.asarray(quiet.at(0.0).ln_density(r)) - float(q1))
    ref = (M.msis_global_mean(np.array([200.0, 400.0]), 100.0, 100.0, 144.0, 60)
           / M.msis_global_mean(np.array([200.0, 400.0]), 100.0, 100.0, 15.0, 60))
    np.testing.assert_allclose(ratio, ref, rtol=0.02)
    assert ratio[1] > ratio[0] * 1.15


def test_a_run_started_later_with_the_reference_kept_has_the_same_density(tables):
    """``reference_days``: a law started 1.6 days into its inputs with the first run's
    reference (0.25 d) is that run's law shifted in time, with the corrections and rho1 the
    same; without it the density is renormalised at the later start (the re-entry prediction
    from the last observation keeps the reference)."""
    f = np.array([90.0, 110.0, 130.0, 125.0])
    fa = np.array([100.0, 101.0, 103.0, 104.0])
    ap = np.array([5.0, 30.0, 12.0, 8.0])
    phase = day_of_year_phase(datetime.date(2001, 5, 1).toordinal())
    kw = {"flux_exponent": 0.3, "flux_curvature": -0.8}
    first, ln1 = MsisActivity.from_tables(tables, f, fa, ap, phase, R1, 0.25, **kw)
    later, ln1_later = MsisActivity.from_tables(tables, f, fa, ap, phase, R1, 1.6,
                                                reference_days=0.25, **kw)
    moved, _ = MsisActivity.from_tables(tables, f, fa, ap, phase, R1, 1.6, **kw)
    day = float(hours_to_tau(24.0, R1))
    shift = (1.6 - 0.25) * day
    r = jnp.linspace(0.99, 1.2, 5)
    assert float(ln1_later) == pytest.approx(float(ln1), abs=1e-13)
    for tau in (0.0, 0.4 * day, 1.3 * day, 2.2 * day):
        np.testing.assert_allclose(np.asarray(later.at(tau).density(r)),
                                   np.asarray(first.at(tau + shift).density(r)), rtol=1e-12)
    assert float(moved.at(0.0).density(1.0)) == pytest.approx(1.0, abs=1e-13)
    assert abs(float(first.at(shift).density(1.0)) - 1.0) > 0.01


@pytest.fixture(scope="module")
def kosmos_prm():
    """The Kosmos 482 scenario with its daily inputs: Params and config."""
    sc = sd.load_scenario("kosmos482-msis")
    config, values = params.split(sc)
    return sc, config, values, params.build(values, config)


def test_the_scenario_reads_its_inputs_from_its_date(kosmos_prm):
    _, config, values, prm = kosmos_prm
    assert config.msis_history == ("2000-01-02", 10.0, SW.load_space_weather()) and config.msis is None
    assert isinstance(prm.atmosphere, Geodetic)  # NRLMSIS's heights are above the ellipsoid
    law = prm.atmosphere.law
    day = hours_to_tau(24.0, values["atmosphere.r1_km"])
    start = values["atmosphere.date_offset_days"]
    s = activity_series(SPACE_WEATHER, "2000-01-02", 6000)
    # At the centre of day j (j + 0.5 days after 00:00 UT of the date) the inputs are day j's.
    for j in (0, 1, 400, 5000):
        f, fa, ap = (float(v) for v in law.inputs((j + 0.5 - start) * day))
        assert (f, fa, ap) == pytest.approx((s.f107[j], s.f107a[j], s.ap[j]), abs=1e-9)
    assert abs(float(law.at(0.0).density(1.0)) - 1.0) < 1e-13  # rho1: at r1 at the start
    # A later start reads further on: the traced offset, no new table.
    prm2 = params.build({**values, "atmosphere.date_offset_days": start + 400.0}, config)
    assert abs(float(prm2.atmosphere.law.flux(0.5 * day - start * day)) - s.f107a[400]) < 1e-9


def test_density_follows_the_activity_and_is_differentiable_in_time(kosmos_prm):
    _, _, values, prm = kosmos_prm
    law = prm.atmosphere.law
    day = hours_to_tau(24.0, values["atmosphere.r1_km"])
    r = (R_E_KM + 400.0) / values["atmosphere.r1_km"]

    def rho(tau):
        return law.at(tau).density(r)

    # 2001-12 (solar maximum, F10.7a ~ 220) against 2008-12 (minimum, ~ 69): at 400 km
    # NRLMSIS's density differs by more than 5.
    t_max = (datetime.date(2001, 12, 20) - datetime.date(2000, 1, 2)).days * day
    t_min = (datetime.date(2008, 12, 20) - datetime.date(2000, 1, 2)).days * day
    assert float(rho(t_max)) > 5.0 * float(rho(t_min))
    # d rho / d tau by autodiff against a fourth-order central difference over 0.004 and 0.008
    # day inside one day's interval (day centres fall 0.285 day after each whole day from
    # tau = 0: the run starts at 05:10 UT), where the inputs are cubics and the table cells
    # stay the same (over 0.04 day a cell of the tables changed): off by O(h^4).
    t = t_max + 0.6 * day
    h = 0.004 * day
    d1 = (float(rho(t + h)) - float(rho(t - h))) / (2.0 * h)
    d2 = (float(rho(t + 2 * h)) - float(rho(t - 2 * h))) / (4.0 * h)
    fd = (4.0 * d1 - d2) / 3.0
    auto = float(jax.grad(rho)(t))
    assert abs(auto / fd - 1.0) < 1e-6, (auto, fd)


def test_the_flux_exponent_scales_the_density_by_a_power_of_the_flux(kosmos_prm):
    _, config, values, _ = kosmos_prm
    beta, gamma = 0.7, -0.8
    flat = {**values, "atmosphere.flux_curvature": 0.0}
    plain = params.build({**flat, "atmosphere.flux_exponent": 0.0}, config).atmosphere.law
    bent = params.build({**values, "atmosphere.flux_exponent": beta,
                         "atmosphere.flux_curvature": gamma}, config).atmosphere.law
    r = jnp.linspace(0.99, 1.2, 5)
    day = hours_to_tau(24.0, values["atmosphere.r1_km"])
    f0 = float(plain.flux(0.0))
    for tau in (0.0, 700.0 * day, 3000.0 * day):
        u = np.log(float(plain.flux(tau)) / f0)
        ratio = np.asarray(bent.at(tau).density(r) / plain.at(tau).density(r))
        np.testing.assert_allclose(ratio, np.exp(beta * u + gamma * u * u), rtol=1e-12)
    assert abs(float(bent.at(0.0).density(1.0)) - 1.0) < 1e-13


def _laplace_final(prm, config, taus=None):
    def rates(y):
        return laplace.rates(y, prm, config.control, config.lateral)

    return averaged.propagate(prm, config, rates, sample_tau=taus)


def test_invariants_no_drag_and_the_energy_only_falls(kosmos_prm):
    # The laplace model (cheap to compile) on the daily inputs: 3 years of Kosmos 482.
    _, config, values, prm = kosmos_prm
    run = jax.jit(_laplace_final, static_argnums=1)
    tau_stop = hours_to_tau(24.0 * 3 * 365.25, values["atmosphere.r1_km"])
    free = run(prm._replace(eps=jnp.asarray(0.0), tau_stop=tau_stop), config)
    assert int(free.status) == 0 and abs(float(free.y[TAU]) - float(tau_stop)) < 1e-9
    np.testing.assert_allclose(np.asarray(free.y[:3]), np.asarray([prm.p0, prm.e0 * np.cos(prm.sigma0),
                                                                    prm.e0 * np.sin(prm.sigma0)]),
                               rtol=0, atol=1e-12)
    # With drag: a (hence the energy) falls at every sample, through a solar maximum.
    taus = jnp.linspace(0.0, tau_stop, 40)
    out = run(prm._replace(tau_stop=tau_stop), config, taus)
    rows = np.asarray(out.samples)  # tau, p, e, ...
    a = rows[:, 1] / (1.0 - rows[:, 2] ** 2)
    assert np.all(np.isfinite(a)) and np.all(np.diff(a) < 0.0)
    # The decay follows the density at perigee, which the activity and the season move
    # (2000-2003: F10.7a between about 130 and 235 sfu, the season by +-25 %).
    rate = -np.diff(a) / np.diff(rows[:, 0])
    mid = 0.5 * (rows[1:, 0] + rows[:-1, 0])
    rp = 0.5 * (rows[1:, 7] + rows[:-1, 7])
    rho = np.asarray(jax.vmap(lambda t, r: prm.atmosphere.at(t).density(r))(
        jnp.asarray(mid), jnp.asarray(rp)))
    assert np.corrcoef(np.log(rate), np.log(rho))[0, 1] > 0.9, np.corrcoef(rate, rho)[0, 1]


def test_scenario_keys_validate():
    base = {"atmosphere.model": "msis", "atmosphere.activity": "history",
            "atmosphere.date": "2000-01-02"}
    sc = sd.load_scenario("paper-1", **base)
    config, values = params.split(sc)
    sw = SW.load_space_weather()
    assert config.msis_history == ("2000-01-02", 15.0, sw) and "atmosphere.date_offset_days" not in values
    no_date = {k: v for k, v in base.items() if k != "atmosphere.date"}
    cases = (
        ({"atmosphere.activity": "history"}, "needs atmosphere.model = 'msis'"),
        (no_date, "give atmosphere.date"),
        ({**base, "atmosphere.f107a": 150.0}, "atmosphere.f107a = 150.0: with atmosphere.activity"),
        ({**base, "atmosphere.date": "1998-07-01"}, "needs the F10.7 of the day before"),
        ({"atmosphere.model": "msis", "atmosphere.date_offset_days": 1.0}, "needs atmosphere.date"),
        ({**base, "atmosphere.activity": "daily"}, "must be one of 'constant', 'history'"),
        ({**base, "atmosphere.date_offset_days": -1.0}, "must be in"),
        ({"atmosphere.model": "msis", "atmosphere.geomagnetic": "history"}, "only with"),
        ({"atmosphere.model": "msis", "atmosphere.flux_curvature": -0.5}, "only with"),
        ({**base, "atmosphere.flux_curvature": 11.0}, "must be in"),
        ({**base, "atmosphere.geomagnetic": "daily"}, "must be one of 'constant', 'history'"),
    )
    for overrides, words in cases:
        with pytest.raises(ScenarioError, match=words):
            sd.load_scenario("paper-1", **overrides)
    assert not config.msis_ap_history
    config, _ = params.split(sd.load_scenario("paper-1", **base, **{"atmosphere.geomagnetic": "history"}))
    assert config.msis_ap_history and config.msis_history == ("2000-01-02", 15.0, sw)
    # A constant activity stays the static table (and the key may be given).
    config, _ = params.split(sd.load_scenario("paper-1-msis", **{"atmosphere.activity": "constant"}))
    assert config.msis == (150.0, 150.0, 15.0, None) and config.msis_history is None
