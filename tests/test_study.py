"""Batch studies: sweeps and Monte Carlo, chunked, resumable, sharded, several processes.

The plumbing under test is the same for every model, so these tests use "analytic" (the
closed forms compile in about a second; on this 2-core machine the averaged model's vmapped
solver takes minutes to compile), except where a model's own behaviour is the point.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import satdrag_jax as sd
from satdrag_jax import runner, studies
from satdrag_jax.cli import main
from satdrag_jax.params import split
from satdrag_jax.results import RESULT_FIELDS
from satdrag_jax.studies import study as study_module
from satdrag_jax.studies.devices import sharded

HERE = Path(__file__).parent
MODEL = "analytic"
GRID = {"atmosphere.H_km": [14.0, 17.0, 20.0, 23.0, 26.0], "orbit__e0": [0.35, 0.4]}
FLOAT_FIELDS = [f for f in RESULT_FIELDS if f not in ("status", "in_validity")]


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update({"JAX_PLATFORMS": "cpu"}, **extra)  # SATDRAG_CACHE_DIR: see conftest
    return env


def _assert_same_results(a, b, ulps=8):
    """Equal up to a few float64 ulps: XLA's CPU kernels for different batch shapes may round
    a division or a transcendental differently in the last bit (1 ulp seen). drp_km and hp_km
    are differences of the ~6500 km perigee radius, so their round-off is that of rp_km."""
    assert list(a.columns) == list(b.columns)
    assert (a["status"] == b["status"]).all()
    assert (a["in_validity"] == b["in_validity"]).all()
    eps = np.finfo(np.float64).eps
    for c in a.columns:
        if c in ("status", "in_validity"):
            continue
        x, y = a[c].to_numpy(dtype=float), b[c].to_numpy(dtype=float)
        scale = np.abs(b["rp_km"].to_numpy()) if c in ("drp_km", "hp_km") else np.abs(y)
        assert np.array_equal(np.isnan(x), np.isnan(y)), c
        diff = np.abs(x - y)[~np.isnan(y)]
        assert np.all(diff <= ulps * eps * scale[~np.isnan(y)]), (c, diff.max())


# --- parsing -----------------------------------------------------------------------------------


def test_parse_grid_and_dist():
    key, vals = studies.parse_grid("atmosphere.H_km=15:25:11")
    assert key == "atmosphere.H_km"
    np.testing.assert_array_equal(vals, np.linspace(15.0, 25.0, 11))
    assert studies.parse_grid("orbit.e0=0.3:0.3:1")[1].tolist() == [0.3]
    assert studies.parse_dist("atmosphere.H_km=normal(20, 2)") == (
        "atmosphere.H_km", studies.Dist("normal", 20.0, 2.0))
    assert studies.parse_dist("vehicle.cx=uniform(0.9,1.1)")[1] == studies.Dist("uniform", 0.9, 1.1)
    assert studies.parse_dist("vehicle.eps=lognormal(-7,0.3)")[1].kind == "lognormal"


@pytest.mark.parametrize("text, words", [
    ("atmosphere.H_km=15:25", ["KEY=START:STOP:NUM"]),
    ("atmosphere.H_km", ["KEY=START:STOP:NUM"]),
    ("atmosphere.H_km=a:25:3", ["START", "'a'"]),
    ("atmosphere.H_km=15:inf:3", ["STOP", "finite"]),
    ("atmosphere.H_km=15:25:2.5", ["NUM", "whole number"]),
    ("atmosphere.H_km=15:25:0", ["NUM 0"]),
    ("atmosphere.h=15:25:3", ["unknown key 'atmosphere.h'"]),
    ("vehicle.control=1:2:3", ["not a number"]),
])
def test_bad_grid_is_one_clear_line(text, words):
    with pytest.raises(sd.ScenarioError) as err:
        studies.parse_grid(text)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"--grid {text!r}")
    for w in words:
        assert w in msg


@pytest.mark.parametrize("text, words", [
    ("atmosphere.H_km=normal(20)", ["normal(MU,SIGMA)", "uniform(A,B)"]),
    ("atmosphere.H_km=gauss(20,2)", ["unknown distribution 'gauss'"]),
    ("atmosphere.H_km=normal(20,-2)", ["SIGMA = -2.0", ">= 0"]),
    ("atmosphere.H_km=uniform(3,2)", ["B = 2.0", "A = 3.0"]),
    ("atmosphere.H_km=normal(x,2)", ["'x' is not a number"]),
    ("H_km=normal(20,2)", ["unknown key 'H_km'"]),
])
def test_bad_dist_is_one_clear_line(text, words):
    with pytest.raises(sd.ScenarioError) as err:
        studies.parse_dist(text)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"--dist {text!r}")
    for w in words:
        assert w in msg


# --- sweeps and Monte Carlo -------------------------------------------------------------------


def test_sweep_columns_rows_order_and_batched_equals_looped():
    df = sd.sweep("paper-1", GRID, model=MODEL, chunk_size=3, progress=False)  # 4 chunks
    assert list(df.columns) == ["atmosphere.H_km", "orbit__e0", *RESULT_FIELDS]
    assert len(df) == 10
    # Full factorial, the first key slowest (C order).
    assert df["atmosphere.H_km"].tolist() == [h for h in GRID["atmosphere.H_km"] for _ in range(2)]
    assert df["orbit__e0"].tolist() == GRID["orbit__e0"] * 5
    assert (df["status"] == "stopped").all()
    for row in (0, 5, 9):  # first, middle of a chunk, the padded last chunk
        h, e0 = df.loc[row, "atmosphere.H_km"], df.loc[row, "orbit__e0"]
        one = sd.run(sd.load_scenario("paper-1", **{"atmosphere.H_km": h, "orbit.e0": e0}),
                     model=MODEL)
        assert one.status_name == df.loc[row, "status"]
        for f in FLOAT_FIELDS:
            # rtol 1e-12 as in test_batch (vmapped and single runs compile to different code);
            # drp_km is a difference of two ~6500 km radii.
            atol = 1e-12 * 6600.0 if f in ("drp_km", "hp_km") else 0.0
            np.testing.assert_allclose(df.loc[row, f], getattr(one, f), rtol=1e-12, atol=atol,
                                       err_msg=f)
    # New values, same shape: no recompilation.
    config, _ = split(runner.restructure(sd.load_scenario("paper-1"),
                                         ("atmosphere.H_km", "orbit.e0")))
    keys = ("atmosphere.H_km", "orbit.e0")
    _, fn = sharded(config, MODEL, keys, tuple(__import__("jax").local_devices()))
    before = fn._cache_size()
    sd.sweep("paper-1", {k: np.asarray(v) * 1.01 for k, v in GRID.items()}, model=MODEL,
             chunk_size=3, progress=False)
    # Other tests in the session may have compiled this function for other chunk shapes.
    assert before >= 1 and fn._cache_size() == before


def test_bad_members_are_invalid_and_spoil_nothing():
    grid = {"atmosphere.H_km": [20.0, 0.0, -3.0, 25.0, 30.0], "orbit.e0": [0.4, 0.05]}
    df = sd.sweep("paper-1", grid, model=MODEL, chunk_size=3, progress=False)
    bad = (df["atmosphere.H_km"] <= 0.0) | (df["orbit.e0"] < 0.084685)  # H <= 0; stop.e > e0
    assert (df.loc[bad, "status"] == "invalid").all() and bad.sum() == 7
    assert (df.loc[~bad, "status"] == "stopped").all()
    assert df.loc[bad, FLOAT_FIELDS].isna().all().all() and not df.loc[bad, "in_validity"].any()
    good = sd.sweep("paper-1", {"atmosphere.H_km": [20.0, 25.0, 30.0], "orbit.e0": [0.4]},
                    model=MODEL, chunk_size=3, progress=False)
    np.testing.assert_allclose(df.loc[~bad, "t_hours"], good["t_hours"], rtol=1e-15)
    # A distribution wide enough to draw negative scale heights.
    mc = sd.monte_carlo("paper-1", {"atmosphere.H_km": "normal(20,12)"}, n=200, seed=7,
                        model=MODEL, chunk_size=64, progress=False)
    neg = mc["atmosphere.H_km"] <= 0.0
    assert 0 < neg.sum() < 200
    assert (mc.loc[neg, "status"] == "invalid").all()
    assert (mc.loc[~neg, "status"] == "stopped").all()
    assert np.isfinite(mc.loc[~neg, "t_hours"]).all()


def test_monte_carlo_draws_are_seeded_and_independent_of_chunking():
    dists = {"atmosphere.H_km": "normal(20,2)", "vehicle.cx": "uniform(0.9,1.1)"}
    a = sd.monte_carlo("paper-1", dists, n=200, seed=3, model=MODEL, chunk_size=64,
                       progress=False)
    b = sd.monte_carlo("paper-1", {"vehicle.cx": studies.Dist("uniform", 0.9, 1.1)}, n=250,
                       seed=3, model=MODEL, chunk_size=100, progress=False)
    c = sd.monte_carlo("paper-1", dists, n=200, seed=4, model=MODEL, chunk_size=64,
                       progress=False)
    # Member i of vehicle.cx depends on (seed, key, i) only: not on chunks, n or other keys.
    np.testing.assert_array_equal(a["vehicle.cx"], b["vehicle.cx"][:200])
    assert not np.any(a["atmosphere.H_km"].to_numpy() == c["atmosphere.H_km"].to_numpy())
    h = a["atmosphere.H_km"].to_numpy()
    # The sample moments of 200 draws of N(20, 2): mean within 4 standard errors (4*2/sqrt(200)),
    # std within 4 of its standard errors (about 2/sqrt(400)).
    assert abs(h.mean() - 20.0) < 4 * 2.0 / np.sqrt(200)
    assert abs(h.std(ddof=1) - 2.0) < 4 * 2.0 / np.sqrt(400)
    cx = a["vehicle.cx"].to_numpy()
    assert cx.min() >= 0.9 and cx.max() < 1.1
    lg = studies.draw(studies.Dist("lognormal", 0.0, 0.5), "vehicle.eps", 0, np.arange(4000))
    assert abs(np.log(lg).std() - 0.5) < 4 * 0.5 / np.sqrt(8000)


# --- files, interruption and resume ------------------------------------------------------------


class Stop(Exception):
    pass


def _stop_after(chunks, size):
    def progress(done, total):
        if done >= chunks * size:
            raise Stop

    return progress


@pytest.mark.parametrize("ext", [".csv", ".parquet", ".nc"])
def test_interrupt_and_resume_gives_the_identical_file(tmp_path, ext):
    ref = tmp_path / f"ref{ext}"
    df_ref = sd.sweep("paper-1", GRID, model=MODEL, out=ref, chunk_size=3, progress=False)
    assert not (tmp_path / f"ref{ext}.chunks").exists()  # the sidecar goes once done
    pd.testing.assert_frame_equal(sd.read_table(ref), df_ref, check_exact=True)

    out = tmp_path / f"run{ext}"
    with pytest.raises(Stop):
        sd.sweep("paper-1", GRID, model=MODEL, out=out, chunk_size=3,
                 progress=_stop_after(2, 3))
    assert not out.exists()  # no partial final file
    side = tmp_path / f"run{ext}.chunks"
    assert sorted(p.name for p in side.iterdir()) == ["chunk-00000000.npz", "chunk-00000001.npz",
                                                      "manifest.json"]
    with pytest.raises(sd.ScenarioError, match="interrupted run.*resume"):
        sd.sweep("paper-1", GRID, model=MODEL, out=out, chunk_size=3, progress=False)
    calls = []
    df = sd.sweep("paper-1", GRID, model=MODEL, out=out, chunk_size=3, resume=True,
                  progress=lambda done, total: calls.append((done, total)))
    assert calls == [(9, 10), (10, 10)]  # only the two missing chunks ran
    pd.testing.assert_frame_equal(df, df_ref, check_exact=True)
    if ext == ".nc":  # HDF5 stamps object headers; the content is what must match
        pd.testing.assert_frame_equal(sd.read_table(out), sd.read_table(ref),
                                      check_exact=True)
    else:
        assert out.read_bytes() == ref.read_bytes()
    assert not side.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([ref.name, out.name])


def test_exact_members_run_sorted_by_predicted_lifetime_and_resume(tmp_path, monkeypatch):
    """The exact model's members run in the order of the closed forms' lifetime (chunks of
    similar cost), the table stays in member order, a chunk file names its members, and the
    results equal those of a run in member order. A short horizon keeps it cheap."""
    sc = sd.load_scenario("paper-1", **{"stop.e": 0.395})
    grid = {"atmosphere.H_km": [26.0, 14.0, 20.0, 30.0, 17.0]}
    t_pred = sd.sweep(sc, grid, model="analytic", progress=False)["t_hours"].to_numpy()
    expected = np.argsort(t_pred)
    assert not np.array_equal(expected, np.arange(5))  # the order is not the trivial one
    out = tmp_path / "exact.csv"
    with pytest.raises(Stop):
        sd.sweep(sc, grid, model="exact", out=out, chunk_size=2, progress=_stop_after(1, 2))
    with np.load(tmp_path / "exact.csv.chunks" / "chunk-00000000.npz") as z:
        assert z["member"].tolist() == expected[:2].tolist()  # the two shortest-lived first
        first = z["t_hours"].copy()
    df = sd.sweep(sc, grid, model="exact", out=out, chunk_size=2, resume=True, progress=False)
    assert df["atmosphere.H_km"].tolist() == grid["atmosphere.H_km"]
    np.testing.assert_array_equal(df["t_hours"].to_numpy()[expected[:2]], first)
    monkeypatch.setattr(study_module, "BALANCED_MODELS", ())
    plain = sd.sweep(sc, grid, model="exact", chunk_size=2, progress=False)
    _assert_same_results(df, plain)
    assert (df["status"] == "stopped").all()
    # The prediction orders the cost: revolutions grow with the predicted lifetime.
    assert np.all(np.diff(df["revolutions"].to_numpy()[expected]) >= 0)


def test_resume_with_changed_inputs_is_refused(tmp_path):
    out = tmp_path / "mc.csv"
    dists = {"atmosphere.H_km": "normal(20,2)"}
    with pytest.raises(Stop):
        sd.monte_carlo("paper-1", dists, n=200, seed=1, model=MODEL, out=out, chunk_size=64,
                       progress=_stop_after(1, 64))
    for kwargs, what in [
        ({"seed": 2}, "members"),
        ({"n": 201}, "members"),
        ({"dists": {"atmosphere.H_km": "normal(20,3)"}}, "members"),
        ({"chunk_size": 32}, "chunk_size 64"),
        ({"model": "laplace"}, "model"),
        ({"scenario": sd.load_scenario("paper-1", **{"vehicle.eps": 2e-3})}, "scenario"),
    ]:
        args = {"scenario": "paper-1", "dists": dists, "n": 200, "seed": 1, "model": MODEL,
                "out": out, "chunk_size": 64, "resume": True, "progress": False}
        args.update(kwargs)
        with pytest.raises(sd.ScenarioError) as err:
            sd.monte_carlo(**args)
        msg = str(err.value)
        assert "\n" not in msg and "inputs differ" in msg and what in msg, msg
    # The saved chunk survived the refusals; the right inputs resume.
    df = sd.monte_carlo("paper-1", dists, n=200, seed=1, model=MODEL, out=out, chunk_size=64,
                        resume=True, progress=False)
    assert len(df) == 200 and out.exists()


def test_final_write_is_atomic(tmp_path, monkeypatch):
    out = tmp_path / "sweep.csv"
    out.write_text("an earlier result\n")
    real = pd.DataFrame.to_csv

    def dies_halfway(self, path, **kw):
        Path(path).write_text("atmosphere.H_km,orbit__e0,sta")  # a partial file, then a kill
        raise KeyboardInterrupt

    monkeypatch.setattr(pd.DataFrame, "to_csv", dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        sd.sweep("paper-1", GRID, model=MODEL, out=out, chunk_size=3, progress=False)
    assert out.read_text() == "an earlier result\n"  # untouched: never a partial file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.csv", "sweep.csv.chunks"]
    monkeypatch.setattr(pd.DataFrame, "to_csv", real)
    calls = []
    df = sd.sweep("paper-1", GRID, model=MODEL, out=out, chunk_size=3, resume=True,
                  progress=lambda d, t: calls.append(d))
    assert calls == []  # every chunk was saved: nothing to recompute
    pd.testing.assert_frame_equal(pd.read_csv(out), df, check_exact=True)


# --- the command line ---------------------------------------------------------------------------


@pytest.mark.parametrize("argv, start", [
    (["sweep", "paper-1", "--grid", "atmosphere.H_km=15:25", "--out", "X.csv"], "--grid"),
    (["sweep", "paper-1", "--grid", "atmosphere.H_km=15:25:x", "--out", "X.csv"], "--grid"),
    (["sweep", "paper-1", "--grid", "nope.H=1:2:3", "--out", "X.csv"], "--grid"),
    (["sweep", "paper-1", "--grid", "atmosphere.H_km=15:25:3", "--out", "X.txt"], "out"),
    (["sweep", "paper-1", "--grid", "atmosphere.H_km=15:25:3"], "the following arguments"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km=normal(20)", "--n", "4"], "--dist"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km=normal(20,-1)", "--n", "4"], "--dist"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km:normal(20,1)", "--n", "4"], "--dist"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km=normal(20,1)", "--n", "0"], "argument"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km=normal(20,1)", "--n", "4",
      "--resume"], "resume"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km=normal(20,1)", "--n", "4",
      "--seed", "-1"], "seed"),
    (["montecarlo", "paper-1", "--dist", "atmosphere.H_km=normal(20,1)", "--n", "4",
      "--plot", "X.jpg"], "--plot"),
])
def test_cli_errors_exit_2_with_one_line(argv, start, capsys, tmp_path):
    argv = [str(tmp_path / a) if a.startswith("X.") else a for a in argv]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("satdrag: error: "), err
    assert start in err
    assert not list(tmp_path.iterdir())


def test_cli_montecarlo_json_plot_and_file(tmp_path):
    out, png = tmp_path / "mc.parquet", tmp_path / "life.png"
    cmd = [sys.executable, "-m", "satdrag_jax.cli", "montecarlo", "paper-1",
           "--dist", "atmosphere.H_km=normal(20,2)", "--dist", "vehicle.cx=uniform(0.9,1.1)",
           "--n", "200", "--seed", "5", "--model", MODEL, "--chunk", "64", "--out", str(out),
           "--plot", str(png), "--json"]
    # One host device, as in this process, so that the file is bit-for-bit the API's (the
    # command's default, one device per core, splits chunks differently: last-ulp changes).
    env = _env(XLA_FLAGS="--xla_force_host_platform_device_count=1")
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout.strip().splitlines()[-1])
    assert rep["n"] == 200 and rep["n_ok"] == 200 and rep["wall_s"] > 0
    df = sd.monte_carlo("paper-1", {"atmosphere.H_km": "normal(20,2)",
                                    "vehicle.cx": "uniform(0.9,1.1)"}, n=200, seed=5,
                        model=MODEL, chunk_size=64, progress=False)
    pd.testing.assert_frame_equal(pd.read_parquet(out), df, check_exact=True)
    want = sd.summary(df)
    for col in ("t_hours", "drp_km"):
        assert set(rep[col]) == {"mean", "std", "p5", "p50", "p95"}
        for k, v in rep[col].items():
            assert v == pytest.approx(want[col][k], rel=1e-12)
        assert rep[col]["p5"] < rep[col]["p50"] < rep[col]["p95"]
    t = df["t_hours"].to_numpy()
    assert rep["t_hours"]["mean"] == pytest.approx(t.mean(), rel=1e-12)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_sweep_killed_and_resumed_writes_the_same_file(tmp_path, sig):
    """A real signal mid-run: chunks of one member, so that the run is long enough to kill."""
    out = tmp_path / "sweep.csv"
    grid = ["--grid", "atmosphere.H_km=12:28:20", "--grid", "orbit.e0=0.3:0.4:10"]
    cmd = [sys.executable, "-m", "satdrag_jax.cli", "sweep", "paper-1", *grid, "--model", MODEL,
           "--chunk", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    side = tmp_path / "sweep.csv.chunks"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if side.is_dir() and len(list(side.glob("chunk-*.npz"))) >= 10:
            break
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "--resume" in err and not out.exists()
    saved = len(list(side.glob("chunk-*.npz")))
    assert 10 <= saved < 200
    calls = []
    keys = {"atmosphere.H_km": np.linspace(12, 28, 20), "orbit.e0": np.linspace(0.3, 0.4, 10)}
    df = sd.sweep("paper-1", keys, model=MODEL, out=out, chunk_size=1, resume=True,
                  progress=lambda d, t: calls.append(d))
    assert calls[0] == saved + 1  # resumed after the saved chunks
    # What an uninterrupted run writes: the same members, in memory, through the same writer.
    ref = sd.sweep("paper-1", keys, model=MODEL, chunk_size=1, progress=False)
    pd.testing.assert_frame_equal(df, ref, check_exact=True)
    studies.write_table(ref, tmp_path / "ref.csv")
    assert out.read_bytes() == (tmp_path / "ref.csv").read_bytes()


# --- devices and processes ---------------------------------------------------------------------

_SHARD_SCRIPT = r"""
import sys, jax
import numpy as np
jax.config.update("jax_enable_x64", True)
from jax.sharding import NamedSharding, PartitionSpec as P
import satdrag_jax as sd
from satdrag_jax import runner
from satdrag_jax.studies.devices import sharded
grid = {"atmosphere.H_km": list(np.linspace(12, 28, 7)), "orbit.e0": [0.35, 0.4]}
kw = dict(model="analytic", chunk_size=5, progress=False)
sd.sweep("paper-1", grid, **kw).to_parquet(sys.argv[1] + "/sweep-sharded.parquet")
mc = sd.monte_carlo("paper-1", {"atmosphere.H_km": "normal(20,2)"}, n=37, seed=2, **kw)
mc.to_parquet(sys.argv[1] + "/mc-sharded.parquet")
# Where the members of one chunk ran: half on each device.
keys = ("atmosphere.H_km", "orbit.e0")
prepared = runner.prepare(sd.load_scenario("paper-1"), keys, "analytic")
mesh, fn = sharded(prepared.config, "analytic", keys, tuple(jax.local_devices()))
x = {k: jax.device_put(np.full(8, v), NamedSharding(mesh, P("member")))
     for k, v in prepared.base.items()}
out = fn(prepared.fixed, x)
shards = sorted((s.device.id, s.data.shape[0]) for s in out.t_hours.addressable_shards)
print(len(jax.local_devices()), mc.attrs["n_devices"], shards)
"""


@pytest.mark.parametrize("n_devices", [2, 4])
def test_sharded_over_devices_equals_one_device(tmp_path, n_devices):
    env = _env(XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}")
    proc = subprocess.run([sys.executable, "-c", _SHARD_SCRIPT, str(tmp_path)], env=env,
                          check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    shards = [(i, 8 // n_devices) for i in range(n_devices)]
    assert proc.stdout.strip().splitlines()[-1] == f"{n_devices} {n_devices} {shards}"
    grid = {"atmosphere.H_km": list(np.linspace(12, 28, 7)), "orbit.e0": [0.35, 0.4]}
    one = sd.sweep("paper-1", grid, model=MODEL, chunk_size=5, progress=False)
    assert one.attrs["n_devices"] == 1
    _assert_same_results(pd.read_parquet(tmp_path / "sweep-sharded.parquet"), one)
    mc = sd.monte_carlo("paper-1", {"atmosphere.H_km": "normal(20,2)"}, n=37, seed=2,
                        model=MODEL, chunk_size=5, progress=False)
    _assert_same_results(pd.read_parquet(tmp_path / "mc-sharded.parquet"), mc)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_distributed_run_equals_one_process(tmp_path):
    spec = {"scenario": "paper-1", "model": MODEL, "chunk_size": 3, "seed": 11, "n": 23,
            "grid": {"atmosphere.H_km": [14.0, 17.0, 20.0, 23.0, 26.0, 29.0, 32.0],
                     "orbit.e0": [0.35, 0.4]},
            "dists": {"atmosphere.H_km": "normal(20,2)", "vehicle.cx": "uniform(0.8,1.2)"}}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, str(HERE / "_dist_worker.py"), str(port), "2",
                               str(pid), str(tmp_path / "spec.json"), str(tmp_path)],
                              env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
             for pid in (0, 1)]
    deadline = time.monotonic() + 240
    while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
        if any(p.poll() not in (None, 0) for p in procs):
            break  # one failed: the other would wait for it at a barrier
        time.sleep(0.1)
    for p in procs:
        if p.poll() is None:
            p.kill()
    errs = [p.communicate()[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(e[-3000:] for e in errs)

    ref = tmp_path / "ref.csv"
    sweep = sd.sweep("paper-1", spec["grid"], model=MODEL, out=ref, chunk_size=3,
                     progress=False)
    mc = sd.monte_carlo("paper-1", spec["dists"], n=23, seed=11, model=MODEL, chunk_size=3,
                        progress=False)
    # Process 0 wrote the file: byte for byte the single-process one. Each process computed
    # its share of the chunks on its own device (same chunk shape: bitwise equal).
    assert (tmp_path / "sweep.csv").read_bytes() == ref.read_bytes()
    assert not (tmp_path / "sweep.csv.chunks").exists()
    infos = [json.loads((tmp_path / f"info-{pid}.json").read_text()) for pid in (0, 1)]
    for pid, info in enumerate(infos):
        assert info["process_index"] == pid and info["process_count"] == 2
        assert info["global_devices"] == 2 and info["local_devices"] == 1
        assert info["n_processes_attr"] == 2
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / f"sweep-{pid}.parquet"), sweep,
                                      check_exact=True)
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / f"mc-{pid}.parquet"), mc,
                                      check_exact=True)
    # 14 sweep members in chunks of 3: chunks 0, 2, 4 (3 + 3 + 2) on process 0; 1, 3 on 1.
    assert [i["ran"]["sweep"] for i in infos] == [8, 6]
    assert [i["ran"]["monte_carlo"] for i in infos] == [12, 11]
