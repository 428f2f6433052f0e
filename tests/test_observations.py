"""Observation files: the real Kosmos 482 TLE history, CSV, and clear errors for bad input."""

import json
import math
import warnings

import numpy as np
import pytest
from _shared_data import KOSMOS_TLE as KOSMOS
from _shared_data import needs_kosmos_tle

from satdrag_jax.constants import R_E_KM
from satdrag_jax.estimation.histories import load_observations
from satdrag_jax.estimation.observations import (
    ObservationError,
    Observations,
    ObservationWarning,
    read_csv,
    write_csv,
)
from satdrag_jax.estimation.tle import read_tle

# WGS72, the constants SGP4 uses (Hoots and Roehrich, Spacetrack Report No. 3).
WGS72_MU_KM3_S2 = 398600.8
WGS72_RE_KM = 6378.135
WGS72_J2 = 0.001082616

# One valid pair (the Kosmos 482 set of 2000-01-02), and a later one of the same satellite.
L1 = "1 06073U 72023E   00002.21547433 +.00023639 +15357-5 +24010-3 0  9990"
L2 = "2 06073 052.0987 075.0950 2837480 139.3635 245.7845 09.83846471648763"
M1 = "1 06073U 72023E   01002.11505704  .00021795  12501-5  21396-3 0  9998"
M2 = "2 06073 052.1205 048.6650 2751755 317.6011 024.1509 10.01527228685102"


def checksum(line68: str) -> str:
    """A TLE line with its checksum digit: digits summed, '-' counts 1, modulo 10."""
    return line68 + str(sum(int(c) if c.isdigit() else c == "-" for c in line68) % 10)


def kozai_to_brouwer_a_km(n_rev_day, e, i_deg):
    """The mean semi-major axis SGP4 initialisation computes (Spacetrack Report No. 3).

    Written out here independently of ``sgp4``: un-Kozai the mean motion with the J2 term,
    then Kepler's third law, in WGS72.
    """
    xke = 60.0 / math.sqrt(WGS72_RE_KM**3 / WGS72_MU_KM3_S2)  # sqrt(mu), Earth radii / min
    n = n_rev_day * 2.0 * math.pi / 1440.0  # rad / min
    cosi = math.cos(math.radians(i_deg))
    k = 0.75 * WGS72_J2 * (3.0 * cosi**2 - 1.0) / (1.0 - e**2) ** 1.5
    a1 = (xke / n) ** (2.0 / 3.0)
    d1 = k / a1**2
    a0 = a1 * (1.0 - d1 * (1.0 / 3.0 + d1 * (1.0 + 134.0 / 81.0 * d1)))
    n_brouwer = n / (1.0 + k / a0**2)
    return (xke / n_brouwer) ** (2.0 / 3.0) * WGS72_RE_KM


def write(tmp_path, name, lines):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------- the real file


@needs_kosmos_tle
def test_kosmos482_matches_the_data_readme():
    obs = load_observations(KOSMOS)
    assert isinstance(obs, Observations)
    assert obs.t_days.shape == (230,)  # 230 distinct epochs
    assert obs.epoch.dtype == np.dtype("datetime64[us]")
    assert obs.has_epochs and np.all(np.diff(obs.epoch) > np.timedelta64(0, "us"))
    assert str(obs.epoch[0]).startswith("2000-01-02")
    assert str(obs.epoch[-1]).startswith("2025-01-02")
    arc = (obs.epoch >= np.datetime64("2002-08-01")) & (obs.epoch < np.datetime64("2002-09-30"))
    assert arc.sum() == 222  # the dense 60-day arc of the README
    # README: e from 0.284 to 0.046, perigee 211-177 km, a fall of about 34 km.
    assert round(float(obs.e[0]), 3) == 0.284 and round(float(obs.e[-1]), 3) == 0.046
    assert round(float(obs.hp_km[0])) in (211, 212) and round(float(obs.hp_km[-1])) == 177
    assert abs(obs.hp_km[0] - obs.hp_km[-1] - 34.0) < 1.0
    assert obs.hp_km.min() > 170.0 and obs.hp_km.max() < 220.0  # "stayed near 211-177 km"
    assert obs.t_days[0] == 0.0 and abs(obs.t_days[-1] - 9132.04) < 0.01
    assert "6073" in obs.source
    # Definitions: altitudes from R_E_KM, apogee above perigee, eccentricity decreasing.
    np.testing.assert_allclose(obs.hp_km, obs.a_km * (1 - obs.e) - R_E_KM, rtol=0, atol=1e-9)
    np.testing.assert_allclose(obs.ha_km, obs.a_km * (1 + obs.e) - R_E_KM, rtol=0, atol=1e-9)
    assert obs.e[-1] < obs.e[0] and np.all(obs.ha_km > obs.hp_km)


@needs_kosmos_tle
def test_semi_major_axis_is_sgp4s_brouwer_mean():
    """a_km is the Brouwer mean semi-major axis SGP4 derives, not Kepler's law on the Kozai
    mean motion: the two differ by the J2 term, ~1e-4 relative here, well resolved."""
    obs = read_tle(KOSMOS)
    lines = KOSMOS.read_text().splitlines()
    l2 = [s for s in lines if s.startswith("2 ")]
    first, last = l2[0], l2[-1]  # the file is in time order
    for line, a_km in ((first, obs.a_km[0]), (last, obs.a_km[-1])):
        n, e, i = float(line[52:63]), float("0." + line[26:33]), float(line[8:16])
        expected = kozai_to_brouwer_a_km(n, e, i)
        assert abs(a_km - expected) < 1e-9 * expected
        kozai = (WGS72_MU_KM3_S2 / (n * 2 * math.pi / 86400.0) ** 2) ** (1 / 3)
        assert abs(a_km - kozai) > 1e-5 * kozai  # the J2 term is there


def test_the_orientation_is_read_from_tle_and_optional_in_csv(tmp_path):
    """The inclination and argument of perigee of each set (NRLMSIS's geodetic heights need
    them); a CSV without them has none, and an inclination outside 0-180 deg is refused."""
    obs = read_tle(write(tmp_path, "k.tle", [L1, L2, M1, M2]))
    np.testing.assert_allclose(obs.i_deg, [52.0987, 52.1205], atol=1e-9)
    np.testing.assert_allclose(obs.argp_deg, [139.3635, 317.6011], atol=1e-9)
    plain = read_csv(write(tmp_path, "p.csv", ["t_days,e,hp_km", "0,0.001,300", "1,0.001,299"]))
    assert plain.i_deg is None and plain.argp_deg is None
    with pytest.raises(ObservationError, match=r"i_deg = 190.0 is outside 0 to 180"):
        read_csv(write(tmp_path, "b.csv", ["t_days,e,hp_km,i_deg", "0,0.001,300,190"]))


def test_plus_signs_and_space_padded_catalogue_read_like_the_plain_form(tmp_path):
    plain1 = checksum(L1[:68].replace("+", " "))
    padded1 = checksum(L1[:68].replace("1 06073U", "1  6073U"))
    padded2 = checksum(L2[:68].replace("2 06073", "2  6073"))
    a = read_tle(write(tmp_path, "a.tle", [plain1, L2]))
    b = read_tle(write(tmp_path, "b.tle", [padded1, padded2]))
    for field in ("epoch", "e", "a_km", "hp_km"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.epoch[0] == np.datetime64("2000-01-02T05:10:16.982112")  # 0.21547433 day exactly


def test_three_line_sets_carry_the_name(tmp_path):
    obs = read_tle(write(tmp_path, "k.tle", ["KOSMOS 482 DESCENT CRAFT", L1, L2, "", M1, M2]))
    assert obs.t_days.shape == (2,) and "KOSMOS 482 DESCENT CRAFT" in obs.source


def test_sorted_and_repeated_epochs_keep_the_last_set(tmp_path):
    repeat2 = checksum(L2[:26] + "2800000" + L2[33:68])  # same epoch, other elements
    path = write(tmp_path, "k.tle", [M1, M2, L1, L2, L1, repeat2])
    with pytest.warns(ObservationWarning) as caught:
        obs = read_tle(path)
    assert obs.t_days.shape == (2,) and obs.t_days[0] == 0.0 and obs.t_days[1] > 365.0
    assert obs.e[0] == 0.28  # the later line in the file wins
    assert obs.e[1] == 0.2751755
    # Said, naming both sets by their line 1 and the one kept.
    assert len(caught) == 1
    msg = str(caught[0].message)
    assert msg.startswith(f"{path}:3: set 2 and {path}:5: set 3: the same epoch, other "
                          "elements (e 0.2837480 and 0.2800000, a ")
    assert msg.endswith(f"km): the later in the file, {path}:5: set 3, is kept")
    # A set published twice, identical, is nothing to say.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_tle(write(tmp_path, "k2.tle", [M1, M2, L1, L2, L1, L2])).t_days.shape == (2,)


def test_a_cli_names_the_repeated_epoch_in_one_line(tmp_path, capsys):
    from satdrag_jax.cli import main

    repeat2 = checksum(L2[:26] + "2800000" + L2[33:68])
    path = write(tmp_path, "k.tle", [M1, M2, L1, L2, L1, repeat2])
    rc = main(["reentry", str(path), "--as-of", "2100-01-01"])  # refused after reading
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and err[0].startswith(f"satdrag: warning: {path}:3: set 2 and {path}:5: set 3")
    assert len(err) == 2 and err[1].startswith("satdrag: error: as-of")


def test_json_nested_thousands_deep_is_one_line(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ObservationError, match="deep.json: not OMM JSON: nested deeper") as err:
        load_observations(path)
    assert "\n" not in str(err.value)


# --------------------------------------------------------------------------- malformed TLE


def _replace(line, col, text):  # put text at 1-based column col and fix the checksum
    line = line[: col - 1] + text + line[col - 1 + len(text) : 68]
    return checksum(line)


@pytest.mark.parametrize(
    "lines, line_no, words",
    [
        ([L1[:68] + "1", L2], 1, ["checksum", "1", "0"]),
        ([L1, L2[:68] + "0"], 2, ["checksum"]),
        ([L1, L2[:50]], 2, ["truncated", "50 characters"]),
        ([L1 + "99", L2], 1, ["too long"]),
        ([L1, "3" + L2[1:]], 2, ["expected line 2", "'2 '"]),
        ([L2, L1], 1, ["line 2", "without line 1"]),
        ([L1], 1, ["line 2 is missing"]),
        ([L1, _replace(L2, 27, "28X7480")], 2, ["eccentricity", "columns 27-33", "28X7480"]),
        ([L1, _replace(L2, 53, "09.8x846471")], 2, ["mean motion", "'09.8x846471'"]),
        ([_replace(L1, 21, "00a"), L2], 1, ["epoch day"]),
        ([_replace(L1, 21, "400"), L2], 1, ["epoch day", "outside 1 to 366"]),
        ([L1, _replace(L2, 3, "06074")], 2, ["catalogue number", "'06074'", "'06073'"]),
        ([L1, _replace(L2, 9, "190.0000")], 2, ["inclination", "outside 0 to 180"]),
        ([L1, _replace(L2, 17, "X")], 2, ["column 17", "blank"]),
        ([L1, L2, _replace(M1, 3, "06074"), _replace(M2, 3, "06074")], 3, ["one satellite"]),
        (["KOSMOS 482", L2], 2, ["expected line 1", "'KOSMOS 482'"]),
        (["1X" + L1[2:], L2], 1, ["must start with '1 ' or '2 '", "'1X'"]),
    ],
)
def test_malformed_tle_names_the_line(tmp_path, lines, line_no, words):
    path = write(tmp_path, "bad.tle", lines)
    with pytest.raises(ObservationError) as info:
        read_tle(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}:{line_no}:"), msg
    for w in words:
        assert w in msg, msg


def test_bad_checksum_can_be_kept_with_a_warning(tmp_path):
    path = write(tmp_path, "bad.tle", [L1[:68] + "1", L2])
    with pytest.warns(UserWarning, match=f"{path}:1: line 1: checksum is 1"):
        obs = read_tle(path, checksum="warn")
    assert obs.e[0] == 0.283748


def test_an_empty_tle_file_is_an_error(tmp_path):
    with pytest.raises(ObservationError, match="no element sets"):
        read_tle(write(tmp_path, "empty.tle", ["", ""]))


# --------------------------------------------------------------------------- CSV


@needs_kosmos_tle
def test_csv_round_trip_is_exact(tmp_path):
    obs = read_tle(KOSMOS)
    path = tmp_path / "kosmos.csv"
    write_csv(obs, path)
    back = load_observations(path)
    for field in ("epoch", "t_days", "e", "a_km", "hp_km", "ha_km", "i_deg", "argp_deg"):
        np.testing.assert_array_equal(getattr(back, field), getattr(obs, field))
    # and the dict form, through JSON
    again = Observations.from_dict(json.loads(json.dumps(obs.to_dict())))
    for field in ("epoch", "t_days", "e", "a_km", "hp_km", "ha_km", "i_deg", "argp_deg"):
        np.testing.assert_array_equal(getattr(again, field), getattr(obs, field))
    assert again.source == obs.source


def test_minimal_csv_derives_a_and_apogee(tmp_path):
    path = write(
        tmp_path,
        "obs.csv",
        ["# hand-made", "t_days, e, hp_km", "10.0, 0.2, 200.0", "", "12.5, 0.1, 190.0"],
    )
    obs = read_csv(path)
    assert not obs.has_epochs and np.all(np.isnat(obs.epoch))
    np.testing.assert_array_equal(obs.t_days, [0.0, 2.5])  # shifted to the first observation
    a = (R_E_KM + np.array([200.0, 190.0])) / (1 - np.array([0.2, 0.1]))
    np.testing.assert_allclose(obs.a_km, a, rtol=1e-15)
    np.testing.assert_allclose(obs.ha_km, a * (1 + np.array([0.2, 0.1])) - R_E_KM, rtol=1e-15)
    # relative times survive both round trips
    write_csv(obs, tmp_path / "back.csv")
    for back in (read_csv(tmp_path / "back.csv"), Observations.from_dict(obs.to_dict())):
        assert not back.has_epochs
        for field in ("t_days", "e", "a_km", "hp_km", "ha_km"):
            np.testing.assert_array_equal(getattr(back, field), getattr(obs, field))


def test_csv_dates_forms_and_offsets(tmp_path):
    path = write(
        tmp_path,
        "obs.csv",
        [
            "Date,e,hp_km,comment",
            "2002-08-01T03:00:00+03:00,0.26,212.0,offset",
            "2002-08-01,0.26,212.0,midnight",  # the same instant: a repeated epoch
            "2002-08-02 12:00:00.5Z,0.25,211.0,space and Z",
        ],
    )
    obs = read_csv(path)
    assert obs.epoch.tolist() == [
        np.datetime64("2002-08-01T00:00:00", "us").item(),
        np.datetime64("2002-08-02T12:00:00.500000", "us").item(),
    ]
    np.testing.assert_allclose(obs.t_days, [0.0, 1.5 + 0.5 / 86400], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "lines, line_no, words",
    [
        (["epoch,hp_km", "2002-08-01,200.0"], 1, ["missing e", "epoch, hp_km"]),
        (["e,hp_km", "0.2,200.0"], 1, ["time column"]),
        (["epoch,date,e,hp_km"], 1, ["two time columns"]),
        (["epoch,e,e,hp_km"], 1, ["'e' appears 2 times"]),
        (["epoch,e,hp_km", "2002-08-01,0.2,200", "2002-13-01,0.2,200"], 3, ["epoch", "valid"]),
        (["epoch,e,hp_km", "yesterday,0.2,200"], 2, ["'yesterday'", "ISO 8601"]),
        (["epoch,e,hp_km", "2002-08-01,0.2,high"], 2, ["hp_km = 'high'", "not a number"]),
        (["epoch,e,hp_km", "2002-08-01,nan,200"], 2, ["e = 'nan'", "not finite"]),
        (["epoch,e,hp_km", "2002-08-01,0.2"], 2, ["2 fields", "header has 3"]),
        (["epoch,e,hp_km", "2002-08-01,1.2,200"], 2, ["e = 1.2", "[0, 1)"]),
        (
            ["", "#c", "t_days,e,hp_km", "0,0.2,200", "1,0.2,-7000"],
            5,
            ["-7000.0", "below the centre"],
        ),
        (["t_days,e,hp_km,a_km", "0,0.2,200,8322.67"], 2, ["a_km", "disagrees"]),
        (["t_days,e,hp_km,ha_km", "0,0.2,200,2050.0"], 2, ["ha_km", "disagrees"]),
        (["epoch,e,hp_km", '"2002-08-01,0.2,200'], 2, ["not a CSV line"]),
    ],
)
def test_malformed_csv_names_the_line(tmp_path, lines, line_no, words):
    path = write(tmp_path, "bad.csv", lines)
    with pytest.raises(ObservationError) as info:
        read_csv(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}:{line_no}:"), msg
    for w in words:
        assert w in msg, msg


def test_consistent_a_and_apogee_are_accepted(tmp_path):
    a = (R_E_KM + 200.0) / 0.8
    ha = a * 1.2 - R_E_KM
    obs = read_csv(write(tmp_path, "ok.csv", ["t_days,e,hp_km,a_km,ha_km", f"0,0.2,200,{a},{ha}"]))
    assert obs.a_km[0] == a and obs.ha_km[0] == ha


def test_empty_csv_files(tmp_path):
    with pytest.raises(ObservationError, match="no header"):
        read_csv(write(tmp_path, "a.csv", ["# nothing"]))
    with pytest.raises(ObservationError, match="no observations after the header"):
        read_csv(write(tmp_path, "b.csv", ["epoch,e,hp_km"]))


# --------------------------------------------------------------------------- load_observations


def test_load_dispatches_on_extension_and_refuses_others(tmp_path):
    tle = write(tmp_path, "k.txt", [L1, L2])
    assert load_observations(tle).e[0] == 0.283748
    with pytest.raises(ObservationError, match="no such file"):
        load_observations(tmp_path / "missing.tle")
    with pytest.raises(ObservationError, match="no such file"):
        load_observations(tmp_path / "missing.dat")
    other = write(tmp_path, "k.dat", [L1, L2])
    with pytest.raises(ObservationError, match=r"unknown extension '\.dat'"):
        load_observations(other)
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ObservationError, match="not a text file"):
        load_observations(binary)


def test_from_dict_validates(tmp_path):
    with pytest.raises(ObservationError, match="missing hp_km"):
        Observations.from_dict({"e": [0.1], "t_days": [0.0]})
    with pytest.raises(ObservationError, match="row 1: e = 1.5"):
        Observations.from_dict({"e": [0.1, 1.5], "hp_km": [200, 200], "t_days": [0, 1]})
    with pytest.raises(ObservationError, match="epoch has 1 rows"):
        Observations.from_dict({"e": [0.1, 0.1], "hp_km": [200, 200], "epoch": ["2000-01-01"]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # datetime64 input takes no deprecated path
        obs = Observations.from_dict(
            {"e": [0.1], "hp_km": [200.0], "epoch": np.array(["2000-01-01"], "datetime64[s]")}
        )
    assert obs.epoch[0] == np.datetime64("2000-01-01T00:00:00", "us")
