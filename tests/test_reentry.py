"""Re-entry prediction: manoeuvre detection, OMM input, the command line, no look-ahead."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
from test_space_weather import write_sw

import satdrag_jax as sd
from satdrag_jax.atmosphere.space_weather import use_space_weather
from satdrag_jax.cli import main
from satdrag_jax.reentry import detect_manoeuvres, free_decay_start
from satdrag_jax.reentry.manoeuvres import ACTIVE_DAYS, LOWER_KM, SETTLE_DAYS
from satdrag_jax.reentry.model import orbit_shape
from satdrag_jax.reentry.predict import ReentryError, days_since_unix, parse_utc, predict_reentry

DATA = Path(os.environ.get("SATDRAG_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
REENTRY = DATA / "reentry"
SW = DATA / "SW-All.csv"
needs_data = pytest.mark.skipif(not (REENTRY.is_dir() and SW.is_file()),
                                reason=f"the shared re-entry data are not at {DATA}")
needs_reentry_data = pytest.mark.skipif(not REENTRY.is_dir(),
                                        reason=f"the shared re-entry histories are not at {REENTRY}")


def decay(t, a0=6700.0, tau=60.0, rng=None, noise=0.02):
    """A smooth, accelerating fall of ``a`` (km) over days ``t``, with TLE-like scatter."""
    rng = rng or np.random.default_rng(0)
    a = a0 - 200.0 * (1.0 - np.sqrt(np.maximum(1.0 - t / (tau * 1.2), 1e-3)))
    return a + noise * rng.standard_normal(t.size)


def test_free_decay_has_no_manoeuvre():
    t = np.sort(np.random.default_rng(1).uniform(0, 60, 300))
    a = decay(t)
    assert detect_manoeuvres(t, a, a - 6378.137 - 5.0) == []


@pytest.mark.parametrize("step_km", [0.5, 3.0, 19.0])
def test_a_raise_is_found_where_it_happened(step_km):
    # a station-like decay (0.2 km a day): a raise must beat the fall over the sets before it
    t = np.sort(np.random.default_rng(2).uniform(0, 60, 300))
    a = decay(t, tau=600.0) + np.where(t > 31.0, step_km, 0.0)
    events = detect_manoeuvres(t, a, a - 6378.137)
    assert [e.kind for e in events] == ["raise"]
    assert t[t > 31.0][0] == events[0].t_days
    assert events[0].size_km == pytest.approx(step_km, abs=0.2)


def test_a_step_below_the_noise_is_not_a_manoeuvre():
    t = np.sort(np.random.default_rng(3).uniform(0, 60, 300))
    a = decay(t, noise=0.2) + np.where(t > 31.0, 0.3, 0.0)  # 1.5 sigma of the scatter
    assert detect_manoeuvres(t, a, a - 6378.137) == []


def test_a_lowering_burn_and_drag_compensation():
    t = np.arange(0.0, 40.0, 0.25)
    a = decay(t) - np.where(t >= 20.0, LOWER_KM + 30.0, 0.0)
    assert [e.kind for e in detect_manoeuvres(t, a, a - 6378.137)] == ["lower"]
    # an orbit held at 250 km by thrust for 15 days, then free
    a = np.where(t < 15.0, 6628.0 + 0.02 * np.sin(t), decay(t - 15.0, a0=6628.0))
    events = detect_manoeuvres(t, a, a - 6378.137)
    assert events[-1].kind == "compensated"
    assert 10.0 <= events[-1].t_days <= 16.0


def final_decay(t_end_heights=(128.0, 115.0, 97.0), h0=260.0, k0=1.0, dh=0.01):
    """Sets of a free final decay, every 6 h and then at the perigee heights
    ``t_end_heights``: ``dh/dt = -k0 rho(h) / rho(h0)`` under a density whose scale height
    (5.5 km at 100 km, 37.5 km at 260 km) is not the standard atmosphere's the detector uses."""
    h = np.arange(h0, 80.0, -dh)
    scale = 5.5 + 0.2 * np.clip(h - 100.0, 0.0, None)
    ln_ratio = np.concatenate([[0.0], np.cumsum(dh / scale[:-1])])  # ln rho(h) / rho(h0)
    t = np.concatenate([[0.0], np.cumsum(dh / (k0 * np.exp(ln_ratio[:-1])))])
    last = np.interp(-np.asarray(t_end_heights), -h, t)
    t_sets = np.concatenate([np.arange(0.0, last[0] - 0.15, 0.25), last])
    a = 6378.137 + np.interp(t_sets, t, h) + 0.03 * np.random.default_rng(0).standard_normal(t_sets.size)
    return t_sets, a


def test_an_accelerating_final_decay_is_not_a_lowering_burn():
    t, a = final_decay()
    hp = a - 6378.137
    assert np.round(hp[-3:]).tolist() == [128.0, 115.0, 97.0]
    assert detect_manoeuvres(t, a, hp) == []
    # The same history with a burn of 40 km a day before the end: drag does not do that.
    burn = np.where(t >= t[-12], 40.0, 0.0)
    events = detect_manoeuvres(t, a - burn, hp - burn)
    assert [(e.kind, e.t_days) for e in events] == [("lower", t[-12])]


@needs_reentry_data
def test_a_real_final_decay_in_a_sparse_history_is_not_a_lowering_burn():
    """SQX-1 R/B's last ten days as a sparser catalogue has them (every other set): the
    perigee falls 182.8, 175.1, 154.4, 131.5, 122.8 km over its last sets, drag's own speed-up."""
    obs = sd.load_observations(REENTRY / "64963_sqx1_rb.tle")
    t = days_since_unix(obs.epoch)
    k = np.flatnonzero(t > t[-1] - 10.0)[::-1][::2][::-1]
    assert np.round(obs.hp_km[k][-5:], 1).tolist() == [182.8, 175.1, 154.4, 131.5, 122.8]
    assert detect_manoeuvres(t[k], obs.a_km[k], obs.hp_km[k]) == []
    # Tiangong 2's de-orbit burn (187 km perigee held, then 101 km lower) is still one.
    obs = sd.load_observations(REENTRY / "41765_tiangong2.tle")
    t = days_since_unix(obs.epoch)
    k = t > t[-1] - 10.0
    events = detect_manoeuvres(t[k], obs.a_km[k], obs.hp_km[k])
    assert [e.kind for e in events] == ["lower"] and events[0].size_km < -80.0


def test_free_decay_start_rule():
    t = np.sort(np.random.default_rng(2).uniform(0, 60, 300))
    a = decay(t, tau=600.0) + np.where(t > 31.0, 3.0, 0.0)
    events = detect_manoeuvres(t, a, a - 6378.137)
    # still in the band it was raised in, recently: operated
    assert free_decay_start(events, 60.0, float(a[-1])) is None
    # long after the last raise: free from a day after it
    assert free_decay_start(events, 31.0 + ACTIVE_DAYS + 1.0, float(a[-1])) == pytest.approx(
        events[-1].t_days + SETTLE_DAYS)
    # fallen below the band the operator kept: free
    assert free_decay_start(events, 60.0, events[-1].a_before_km - 10.0) is not None
    assert free_decay_start([], 60.0, 6600.0) == -np.inf


def test_utc_parsing():
    assert parse_utc("2025-01-02T12:00:00Z") == np.datetime64("2025-01-02T12:00:00", "us")
    assert parse_utc("2025-01-02") == np.datetime64("2025-01-02T00:00", "us")
    with pytest.raises(ReentryError, match="UTC"):
        parse_utc("2025-01-02T12:00:00+02:00")
    with pytest.raises(ReentryError, match="ISO 8601"):
        parse_utc("yesterday")


@needs_data
@pytest.mark.parametrize("form", ["csv", "xml", "json"])
def test_omm_files_read_as_their_tles(form, tmp_path):
    from sgp4.api import Satrec
    from sgp4.exporter import export_omm

    lines = (REENTRY / "48275_cz5b_2021.tle").read_text().splitlines()
    records = [export_omm(Satrec.twoline2rv(lines[i], lines[i + 1]), "CZ-5B R/B")
               for i in range(0, 12, 2)]
    for r in records:  # as catalogues write it: a Z, whole seconds where they are whole
        r["EPOCH"] = r["EPOCH"] + "Z"
    path = tmp_path / f"omm.{form}"
    if form == "json":
        path.write_text(json.dumps(records))
    elif form == "csv":
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(records[0]))
            w.writeheader()
            w.writerows(records)
    else:
        ns = "urn:ccsds:recommendation:navigation:schema:ndmxml"
        seg = "".join(
            "<segment><metadata>" + "".join(f"<{k}>{v}</{k}>" for k, v in r.items()
                                            if k in ("OBJECT_NAME", "OBJECT_ID", "NORAD_CAT_ID"))
            + "</metadata><data><meanElements>"
            + "".join(f"<{k}>{v}</{k}>" for k, v in r.items()
                      if k not in ("OBJECT_NAME", "OBJECT_ID", "NORAD_CAT_ID"))
            + "</meanElements></data></segment>" for r in records)
        path.write_text(f'<ndm xmlns="{ns}"><omm><body>{seg}</body></omm></ndm>')
    got = sd.load_observations(path)
    tle = path.with_suffix(".tle")
    tle.write_text("\n".join(lines[:12]) + "\n")
    want = sd.load_observations(tle)
    # OMM epochs carry microseconds, a TLE's day fraction 1e-8 days: equal to a microsecond
    assert np.max(np.abs(got.epoch - want.epoch)) <= np.timedelta64(1, "us")
    np.testing.assert_allclose(got.a_km, want.a_km, rtol=1e-12)
    np.testing.assert_allclose(got.e, want.e, rtol=1e-12)


def test_omm_errors_name_the_record(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps([{"EPOCH": "2021-04-29T09:08:16", "NORAD_CAT_ID": 1}]))
    with pytest.raises(sd.ObservationError, match="record 1: no MEAN_MOTION, ECCENTRICITY"):
        sd.load_observations(path)
    path.write_text("{not json")
    with pytest.raises(sd.ObservationError, match="not JSON"):
        sd.load_observations(path)


def run_cli(capsys, *argv):
    code = main(["reentry", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


@needs_data
def test_tiangong2_is_manoeuvring(capsys):
    code, out, _ = run_cli(capsys, REENTRY / "41765_tiangong2.tle", "--json")
    rep = json.loads(out.splitlines()[-1])
    assert code == 1
    assert rep["status"] == "manoeuvring"
    assert rep["reentry_utc"] == {"p5": None, "p50": None, "p95": None}
    assert rep["manoeuvres_utc"]  # it says what it found


@needs_data
@pytest.mark.parametrize("argv, words", [
    (["missing.tle"], "no such file"),
    ([REENTRY / "48275_cz5b_2021.tle", "--as-of", "May 5"], "as-of = 'May 5': not an ISO 8601"),
    ([REENTRY / "48275_cz5b_2021.tle", "--n", "5"], "at least 20"),
    ([REENTRY / "48275_cz5b_2021.tle", "--space-weather", "nowhere.csv"], "no such file"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, words):
    try:
        code = main(["reentry", *map(str, argv)])
    except SystemExit as exc:  # argparse's own checks
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


@needs_data
def test_too_few_sets_before_the_as_of_date(capsys):
    code, out, _ = run_cli(capsys, REENTRY / "48275_cz5b_2021.tle", "--as-of",
                           "2021-04-29T12:00:00Z", "--json")
    rep = json.loads(out.splitlines()[-1])
    assert (code, rep["status"]) == (1, "insufficient_data")
    # and before the first set: the message says when the history starts
    code, out, _ = run_cli(capsys, REENTRY / "48275_cz5b_2021.tle", "--as-of", "2021-04-01")
    assert code == 1
    assert ("0 sets up to the as-of date; at least 3 are needed: the history starts "
            "2021-04-29T09:08:16Z, and its set 3 is of ") in out


@needs_data
@pytest.mark.slow
def test_no_look_ahead(capsys, tmp_path):
    """Every set and space-weather row after the as-of date replaced: the same prediction."""
    path = REENTRY / "48275_cz5b_2021.tle"
    as_of = "2021-05-06T02:24:00Z"
    code, out, _ = run_cli(capsys, path, "--as-of", as_of, "--n", 50, "--json",
                           "--space-weather", SW, "--before", "2021-05-09")
    a = json.loads(out.splitlines()[-1])
    assert code == 0 and a["status"] == "predicted"
    t_as_of = float(days_since_unix(parse_utc(as_of)))
    obs = sd.load_observations(path)
    later = days_since_unix(obs.epoch) > t_as_of
    assert later.sum() >= 5
    changed = sd.Observations.from_dict({
        "epoch": obs.epoch, "e": np.where(later, obs.e * 0.5, obs.e),
        "hp_km": np.where(later, obs.hp_km + 40.0, obs.hp_km),
        "i_deg": np.where(later, obs.i_deg + 3.0, obs.i_deg), "argp_deg": obs.argp_deg})
    sw = tmp_path / "SW-All.csv"
    with open(SW, newline="") as src, open(sw, "w", newline="") as dst:
        rows = csv.DictReader(src)
        w = csv.DictWriter(dst, fieldnames=rows.fieldnames)
        w.writeheader()
        for row in rows:
            if row["DATE"] >= as_of[:10]:
                for k in ("F10.7_OBS", "F10.7_OBS_CENTER81", "F10.7_OBS_LAST81", "AP_AVG"):
                    if row[k].strip():
                        row[k] = f"{float(row[k]) * 1.7 + 3:.1f}"
                row["F10.7_DATA_TYPE"] = "OBS"
            w.writerow(row)
    b = predict_reentry(changed, as_of=as_of, n=50, space_weather=sw, before=["2021-05-09"]).to_dict()
    for rep in (a, b):
        rep.pop("wall_s")
        rep["fit"].pop("space_weather")
    assert a == b
    truth = np.datetime64("2021-05-09T02:24")
    lo, hi = (np.datetime64(a["reentry_utc"][k].rstrip("Z")) for k in ("p5", "p95"))
    assert lo <= truth <= hi


def thinned(obs, as_of, every=12.0, last=15.0):
    """``obs`` with one set every ``every`` days, the last ``last`` days before ``as_of``."""
    t = days_since_unix(obs.epoch)
    keep, mark = [], float(days_since_unix(parse_utc(as_of))) - last
    for k in range(t.size - 1, -1, -1):
        if t[k] <= mark:
            keep.append(k)
            mark = t[k] - every
    keep = np.array(sorted(keep))
    return sd.Observations(*(np.asarray(c)[keep] if isinstance(c, np.ndarray) else c
                             for c in obs))


@needs_data
@pytest.mark.slow
def test_stale_sets_give_a_flagged_prediction_whose_window_carries_the_gap(capsys):
    """Tiangong 1 with a set every 12 days, 30 days before re-entry, the last 15 days old
    (a 30-day prediction is made from one within 10): it is predicted from that set, flagged,
    and the window holds the re-entry."""
    obs = sd.load_observations(REENTRY / "37820_tiangong1.tle")
    truth = np.datetime64("2018-04-02T00:16")
    as_of = "2018-03-03T00:16:00Z"
    thin = thinned(obs, as_of)
    r = predict_reentry(thin, as_of=as_of, n=100, space_weather=SW)
    assert r.status == "predicted", r.message
    assert r.stale_days == pytest.approx(15.0, abs=0.5)
    assert r.message.startswith("stale:") and "days before the as-of date" in r.message
    assert r.to_dict()["stale_days"] == pytest.approx(r.stale_days, abs=0.01)
    assert r.reentry[0] <= truth <= r.reentry[2]


@needs_data
@pytest.mark.nightly
def test_stale_sets_after_the_fitted_re_entry_are_refused():
    """As of two months after the last (stale) set, after the fitted decay comes down: the
    object may already have re-entered, and there is no date (about 100 s: nightly)."""
    obs = sd.load_observations(REENTRY / "37820_tiangong1.tle")
    thin = thinned(obs, "2018-03-03T00:16:00Z")
    late = predict_reentry(thin, as_of="2018-06-01T00:00:00Z", n=20, space_weather=SW)
    assert late.status == "insufficient_data" and "may already have re-entered" in late.message


# --- as-of dates the data cannot answer --------------------------------------------------------

def write_history(path, start="2001-01-01", days=20.0):
    """A CSV history of a near-circular decay from 300 km, two sets a day from ``start``."""
    t = np.arange(0.0, days, 0.5)
    epochs = np.datetime64(start) + (t * 86400).astype("timedelta64[s]")
    lines = ["epoch,e,hp_km"] + [f"{ep}Z,0.001,{300.0 - 2.0 * x:.3f}" for ep, x in zip(epochs, t)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5, float("nan")])
def test_a_window_fraction_outside_0_to_1_is_refused_at_once(tmp_path, fraction):
    obs = write_history(tmp_path / "obs.csv")
    with pytest.raises(ReentryError, match=r"window_fraction = .*: must be in \(0, 1\]"):
        sd.predict_reentry(obs, window_fraction=fraction, space_weather=tmp_path / "none.csv")


@pytest.mark.parametrize("as_of", ["2100-01-01", "9999-12-31"])
def test_a_far_future_as_of_date_is_refused_at_once(tmp_path, capsys, as_of):
    obs = write_history(tmp_path / "obs.csv")
    rc = main(["reentry", str(obs), "--as-of", as_of, "--space-weather", str(tmp_path / "obs.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    # Refused before the space weather is read (the file given is not one) or anything fitted.
    assert f"as-of = {as_of}T00:00:00Z" in err and "after the last set (2001-01-20T12:00:00Z)" in err
    assert "more than the horizon (3650 days)" in err


def test_an_as_of_date_after_the_space_weather_observations_is_refused(tmp_path, capsys,
                                                                       monkeypatch):
    """The file observes to 2000-10-26; the history is of January 2001."""
    obs, sw = write_history(tmp_path / "obs.csv"), write_sw(tmp_path / "sw.csv")
    rc = main(["reentry", str(obs), "--space-weather", str(sw)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    for words in ("as-of 2001-01-20", "observed only to 2000-10-26 (86 days before",
                  "satdrag space-weather --download", "--allow-stale-space-weather"):
        assert words in err, err

    class Past(Exception):
        pass

    def past(*args):
        raise Past

    monkeypatch.setattr("satdrag_jax.reentry.predict.detect_manoeuvres", past)
    with pytest.raises(Past):  # allowed: the prediction goes on to the data
        predict_reentry(obs, space_weather=sw, allow_stale=True)
    with pytest.raises(Past), use_space_weather(sw, allow_stale=True):
        predict_reentry(obs)
    with pytest.raises(Past):
        main(["reentry", str(obs), "--space-weather", str(sw), "--allow-stale-space-weather"])


@needs_data
def test_a_space_weather_file_cut_years_before_the_as_of_date_is_refused(tmp_path, capsys):
    """Delfi-PQ as of 2023-12-27 with the file cut at 2010-06-30: refused, not a wrong date."""
    cut = tmp_path / "SW-cut.csv"
    with open(SW) as src:
        rows = [line for line in src if line[:10] <= "2010-06-30" or not line[0].isdigit()]
    cut.write_text("".join(rows))
    code, out, err = run_cli(capsys, REENTRY / "51074_delfi_pq.tle", "--as-of", "2023-12-27",
                             "--space-weather", cut, "--json")
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert "observed only to 2010-06-30" in err and "satdrag space-weather --download" in err


# --- the ensemble in chunks ----------------------------------------------------------------------

def _series(n_days=256):
    from satdrag_jax.atmosphere.activity import activity_series

    return activity_series(SW, "2023-12-01", n_days, as_of="2023-12-27")


@needs_data
def test_the_ensemble_runs_in_chunks_of_bounded_memory(monkeypatch):
    """1000 members in chunks whose input paths fit ENSEMBLE_CHUNK_BYTES, each chunk the same
    shape (one compilation), the members' results (and their futures, drawn chunk by chunk
    from one generator) where one batch puts them."""
    from satdrag_jax.reentry import predict as P

    shapes = []

    def batch_function(shared, rtol):
        def f(ln_b, a0, e0, inputs, start, t, stop_days):  # a member's own numbers
            f107 = np.asarray(inputs[0])
            shapes.append(f107.shape)
            end = np.exp(-np.asarray(ln_b)) * (f107.mean(axis=1) + np.asarray(inputs[2]).mean(axis=1)) / 1e3
            return None, None, end, end < stop_days
        return f

    monkeypatch.setattr(P, "batch_function", batch_function)
    series = _series()
    ln_b = -4.0 + 0.3 * np.random.default_rng(5).standard_normal(1000)

    def run():
        return P._run_ensemble(SW, series, np.random.default_rng(6), ln_b, 6600.0,
                               0.001, 3.0, 30.0, lambda msg: None)

    one = run()
    assert shapes == [(1000, 256)]
    monkeypatch.setattr(P, "ENSEMBLE_CHUNK_BYTES", 96 * (P.MEMBER_RUN_BYTES + 3 * 8 * 256))
    shapes.clear()
    chunked = run()
    assert P._chunk_members(1000, 256) == 96
    assert shapes == [(96, 256)] * 11  # 10 full chunks and the last padded to the same shape
    for x, y in zip(one, chunked):
        np.testing.assert_array_equal(x, y)


def test_an_ensemble_beyond_the_machines_memory_is_refused_at_once(capsys):
    from satdrag_jax.reentry.predict import MEMBER_BYTES, check_members

    memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    check_members(memory // 2 // MEMBER_BYTES)  # the most it allows
    with pytest.raises(ReentryError, match=r"bytes a member .* more than half of this machine's"):
        check_members(memory // 2 // MEMBER_BYTES + 1)
    code, _, err = run_cli(capsys, "nowhere.tle", "--n", str(10**15))  # before the file is read
    assert code == 2 and err.count("\n") == 1 and f"n = {10**15}: the ensemble keeps" in err, err


@pytest.mark.slow
@needs_data
def test_a_chunked_ensemble_is_the_one_batch_ensemble(monkeypatch):
    """The real decay model: 50 members in chunks of 16 (the last padded) give the bits of
    one batch of 50."""
    from satdrag_jax.reentry import predict as P

    series = _series()
    ln_b = np.log(0.01) + 0.12 * np.random.default_rng(7).standard_normal(50)

    def run():
        return P._run_ensemble(SW, series, np.random.default_rng(8), ln_b,
                               6378.137 + 200.0, orbit_shape(0.002, 51.6), 30.0, 200.0,
                               lambda msg: None)

    one = run()
    monkeypatch.setattr(P, "ENSEMBLE_CHUNK_BYTES", 16 * (P.MEMBER_RUN_BYTES + 3 * 8 * 256))
    assert P._chunk_members(50, 256) == 16
    chunked = run()
    assert one[1].all() and np.ptp(one[0]) > 1.0  # re-entries, days apart
    np.testing.assert_array_equal(one[0], chunked[0])
    np.testing.assert_array_equal(one[1], chunked[1])


def _report(count, inside, sets, window=30.0):
    """The JSON form of a prediction, as predict_reentry makes it, with the fit's sets given."""
    return {
        "status": "predicted", "as_of_utc": "2025-01-02T12:00:00Z",
        "reentry_utc": {"p5": "2025-04-30T01:00:00Z", "p50": "2025-05-06T10:00:00Z",
                        "p95": "2025-05-12T03:00:00Z"},
        "remaining_days": {"p5": 117.5, "p50": 123.9, "p95": 129.6},
        "probability_before": {"2025-05-10T00:00:00Z": 0.8}, "n": 1000,
        "used": {"first_utc": "2023-01-02T00:00:00Z", "last_utc": "2025-01-02T00:00:00Z",
                 "count": count},
        "manoeuvres_utc": [], "message": "", "wall_s": 30.0,
        "fit": {"ballistic_coefficient_m2_kg": 0.0123, "rms_m": 64.2, "window_days": window,
                "sets_in_window": inside, "sets": sets, "space_weather": "SW-All.csv: ..."}}


def test_reentry_text_says_which_sets_were_fitted_and_why():
    from satdrag_jax.cli.reentry import reentry_summary

    text = reentry_summary(_report(3, 1, 3))
    line = next(x for x in text.splitlines() if "sets fitted" in x)
    assert line.split(None, 2)[2] == (
        "3, 2023-01-02T00:00:00Z to 2025-01-02T00:00:00Z: the last 3 sets, as the 30.0-day "
        "window up to the last set holds 1 and a fit needs 3")
    text = reentry_summary(_report(120, 120, 64, window=7.5))
    assert ("120, 2023-01-02T00:00:00Z to 2025-01-02T00:00:00Z: every set of the 7.5-day "
            "window up to the last set (thinned evenly to 64)") in text
    line = next(x for x in text.splitlines() if "ballistic coefficient" in x)
    assert line.split(None, 2)[2] == ("0.0123 m^2/kg (Cd A / m), fitting the sets' mean "
                                      "semi-major axis to 64 m rms")
    assert "misfit of a" not in text


def test_fan_chart_counts_a_member_that_came_down_at_the_reentry_height():
    """Members falling from 300 km to the re-entry height at times spread over 10-20 days
    (NaN after, as the ensemble leaves them): the median reaches the height when half are
    down, the median re-entry, and stays there; the 5 % edge when the first 5 % are."""
    from satdrag_jax.plotting.reentry import fan_quantiles
    from satdrag_jax.reentry.model import REENTRY_PERIGEE_KM as H_DOWN

    rng = np.random.default_rng(4)
    down = np.sort(rng.uniform(10.0, 20.0, 201))  # each member's re-entry, days
    t = np.linspace(0.0, 22.0, 2201)  # 0.01-day samples
    frac = t[None, :] / down[:, None]
    hp = np.where(frac <= 1.0, 300.0 - (300.0 - H_DOWN) * np.sqrt(np.minimum(frac, 1.0)), np.nan)
    q5, q25, q50, q75, q95 = fan_quantiles(hp)
    first = t[np.flatnonzero(q50 <= H_DOWN)[0]]
    assert abs(first - np.median(down)) <= 0.01 + 1e-12  # the median date, to a sample
    assert np.all(q50[t >= first] == H_DOWN) and np.all(np.diff(q50) <= 0.0)
    assert abs(t[np.flatnonzero(q5 <= H_DOWN)[0]] - np.quantile(down, 0.05)) <= 0.06
    assert np.all(q95 >= q75) and np.all(q75 >= q50) and np.all(q50 >= q25) and np.all(q25 >= q5)
    # dropping the members that came down instead: at the median date the median is that of
    # the members still up, in mid-air
    at = np.searchsorted(t, np.median(down))
    assert np.nanpercentile(hp[:, at], 50) > H_DOWN + 10.0


ROOT = Path(__file__).resolve().parents[1]
SIMULATED_REENTRY = np.datetime64("2024-05-02T00:30:50")  # examples/README.md


def readme_reentry_commands() -> list[list[str]]:
    """The commands of the README's re-entry example, as written (continuation lines joined)."""
    import re
    import shlex

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("\n## Re-entry of a real object\n", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.DOTALL).group(1)
    return [shlex.split(line) for line in block.replace("\\\n", " ").splitlines() if line.strip()]


@pytest.mark.slow
def test_the_readme_reentry_example_runs_from_a_fresh_clone(tmp_path, monkeypatch, capsys):
    """The README's re-entry commands, run as written from a folder holding only the clone's
    examples/, with no space-weather file to find otherwise and no network: the prediction is
    made, the plot drawn, and the simulated re-entry lies in the window (as the README says).
    About 25 s on two cores: the fit's and the ensemble's compilation."""
    import socket
    import urllib.request

    commands = readme_reentry_commands()
    assert commands and all(argv[:2] == ["satdrag", "reentry"] for argv in commands)
    for argv in commands:  # every file it reads is in the repository's examples/
        for arg in argv:
            assert not arg.startswith(("/", "..", "~")), f"{arg}: outside a fresh clone"
            if arg.startswith("examples/"):
                assert (ROOT / arg).is_file(), arg
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SATDRAG_SPACE_WEATHER", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "empty-cache"))  # no user cache

    def offline(*args, **kwargs):
        raise AssertionError("the README's example reached for the network")

    monkeypatch.setattr(urllib.request, "urlopen", offline)
    monkeypatch.setattr(socket, "create_connection", offline)
    for argv in commands:
        assert main(argv[1:]) == 0, capsys.readouterr()
    out = capsys.readouterr().out
    assert "status                   predicted" in out and (tmp_path / "fan.png").stat().st_size > 0
    window = next(x for x in out.splitlines() if "5-95 % window" in x).split()
    lo, hi = (np.datetime64(window[i].rstrip("Z")) for i in (3, 5))
    assert lo <= SIMULATED_REENTRY <= hi
