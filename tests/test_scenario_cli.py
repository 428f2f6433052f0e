"""Scenario files and the command line: the contract, and clear errors for bad input."""

import json
import subprocess
import sys

import pytest

import satdrag_jax as sd
from satdrag_jax.cli import main


def test_builtins_round_trip_through_toml(tmp_path):
    for name in sd.builtin_names():
        sc = sd.load_scenario(name)
        path = tmp_path / f"{name}.toml"
        path.write_text(sc.to_toml())
        assert sd.load_scenario(path).values == sc.values


def test_overrides_and_exclusive_groups():
    sc = sd.load_scenario("paper-1", **{"orbit.rp0_km": 6600.0}, atmosphere__H_km=25.0)
    assert "orbit.p0_km" not in sc.values and sc["orbit.rp0_km"] == 6600.0
    assert sc["atmosphere.H_km"] == 25.0
    with pytest.raises(TypeError):
        sc.values["orbit.e0"] = 0.1  # immutable


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"orbit.e0": 1.0}, ["orbit.e0", "1.0", "[0.0, 1.0)"]),
        ({"orbit.e0": -0.1}, ["orbit.e0", "-0.1"]),
        ({"atmosphere.H_km": 0.0}, ["atmosphere.H_km", "0.0", "(0.0, inf)"]),
        ({"vehicle.eps": -1e-3}, ["vehicle.eps", "-0.001"]),
        ({"orbit.p0_km": 8000.0}, ["orbit.p0_km", "below the Earth's surface"]),
        ({"orbit.hp0_km": -5.0}, ["orbit.hp0_km", "-5.0"]),
        ({"vehicle.control": "up"}, ["vehicle.control", "'up'", "'perigee-raise'"]),
        ({"atmosphere.H_km": "twenty"}, ["atmosphere.H_km", "'twenty'", "number"]),
        ({"atmosphere.H_km": float("nan")}, ["atmosphere.H_km", "nan", "finite"]),
        ({"atmosphere.H_km": True}, ["atmosphere.H_km", "True", "number"]),
        ({"solver.steps_per_rev": 63}, ["solver.steps_per_rev", "63", "even"]),
        ({"orbit.size": 1.0}, ["orbit.size", "unknown key"]),
        ({"engine.thrust": 1.0}, ["engine.thrust", "unknown key"]),
    ],
)
def test_bad_values_name_the_field_value_and_what_is_allowed(overrides, words):
    with pytest.raises(sd.ScenarioError) as info:
        sd.load_scenario("paper-1", **overrides)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize(
    "text, words",
    [
        ('name = "x"\n[orbit\n', ["malformed TOML"]),
        ('name = "x"\n[orbit]\ne0 = 0.3\np0_km = 8000.0\n[vehicle]\neps = 1e-3\n', ["no stop condition"]),
        ('name = "x"\n[orbit]\ne0 = 0.3\n[vehicle]\neps = 1e-3\n[stop]\ne = 0.1\n', ["exactly one of"]),
        ('name = "x"\n[engine]\nx = 1\n', ["[engine]", "unknown section"]),
        ('name = "x"\n[orbit]\ne0 = "high"\n', ["orbit.e0", "'high'"]),
    ],
)
def test_bad_files(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(sd.ScenarioError) as info:
        sd.load_scenario(path)
    for w in words:
        assert w in str(info.value)


def test_missing_file():
    with pytest.raises(sd.ScenarioError, match="no such file"):
        sd.load_scenario("/no/such/file.toml")


def test_unknown_model():
    with pytest.raises(sd.ScenarioError, match="model = 'magic'"):
        sd.run("paper-1", model="magic")


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "paper-1", "--set", "orbit.e0=2"],
        ["run", "paper-1", "--set", "nonsense"],
        ["run", "paper-1", "--set", "atmosphere.H_km=abc"],
        ["run", "nowhere.toml"],
        ["run", "paper-1", "--model", "magic"],
        ["frobnicate"],
    ],
)
def test_cli_bad_input_exits_2_with_one_line(capsys, argv):
    with pytest.raises(SystemExit) as info:
        raise SystemExit(main(argv))
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("satdrag: error:") and "\n" not in err and "Traceback" not in err


def test_cli_scenarios_and_show(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in sd.builtin_names():
        assert name in out
    assert main(["show", "paper-1"]) == 0
    assert "e0 = 0.4" in capsys.readouterr().out


def test_cli_run_json_is_one_object_on_the_last_line():
    """The installed command, in a fresh process, as a user runs it."""
    proc = subprocess.run(
        [sys.executable, "-m", "satdrag_jax.cli", "run", "paper-1", "--json",
         "--set", "stop.e=0.3"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == "stopped" and out["model"] == "exact" and out["scenario"] == "paper-1"
    assert out["e"] == pytest.approx(0.3, abs=1e-12)
    for key in ("revolutions", "t_hours", "p_km", "rp_km", "drp_km", "hp_km", "sigma_deg",
                "i_deg", "node_deg", "omega_deg", "wall_s"):
        assert key in out
