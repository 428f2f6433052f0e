"""Batch studies: full-factorial sweeps and Monte Carlo runs over scenario keys.

:func:`sweep` and :func:`monte_carlo` run many variants ("members") of one scenario through
one model and return a :class:`pandas.DataFrame`, one row per member: the varied keys (columns
named exactly as given) followed by the :data:`~satdrag_jax.models.RESULT_FIELDS`, ``status``
as text ("stopped", "reentered", "step_limit", "invalid").

Execution:

- **Chunks.** Members are run ``chunk_size`` at a time, so memory is bounded by the chunk, not
  by the study (only the final table is whole). Every chunk has the same padded shape, so a
  study compiles once per (scenario configuration, model, varied keys, devices).
- **Balance.** A chunk lasts as long as its slowest member. For the "exact" model, whose cost
  is the number of revolutions, the members are run sorted by the lifetime that the closed
  forms predict (where they cover the scenario), so that each chunk holds members of similar
  cost; the table is in member order all the same.
- **Devices.** Each chunk is split over the local devices (``jax.local_devices()``, or
  ``devices=``) with :func:`jax.shard_map` on a 1-D :class:`jax.sharding.Mesh` (axis
  ``"member"``), padded to a multiple of the device count. Each device integrates its own
  members with no communication, so a device never waits for another's slowest member.
  On a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N host devices.
- **Never losing work.** With ``out`` set, each finished chunk is written atomically (a
  temporary file in the same folder, then :func:`os.replace`) to the sidecar folder
  ``OUT.chunks/`` as ``chunk-NNNNNNNN.npz`` (the indices and result fields of the members run
  at positions ``N * chunk_size`` onwards), beside a ``manifest.json`` holding a SHA-256 of the inputs (the scenario's TOML,
  the model, the grid values or the distributions, seed and ``n``, the chunk size and the
  package version) and each part's own hash, so that a refusal can name what changed. An interrupted
  run (Ctrl-C, SIGTERM, a crash) restarted with ``resume=True`` computes only the missing
  chunks and writes exactly the file an uninterrupted run writes; a resume whose inputs differ
  is refused, naming what differs. The final file is assembled at the end, again atomically,
  and the sidecar folder removed. A run without ``resume`` refuses to start over an existing
  sidecar folder rather than discard its chunks.
- **Several processes (hosts).** Call :func:`jax.distributed.initialize` in every process
  before the study (see :func:`sweep`). Chunk ``c`` then belongs to process
  ``c % jax.process_count()``; each process runs its own chunks on its local devices and
  writes them to its ``OUT.chunks/`` (a shared or a local file system alike); the results are
  gathered with :func:`jax.experimental.multihost_utils.process_allgather` and process 0
  writes ``out``. Every process returns the whole table. Processes coordinate only through
  JAX's distributed runtime (barriers and the gather), never during a chunk, so one slow host
  delays only the end of the study.
- **Bad members.** A member whose values are inadmissible (``atmosphere.H_km <= 0``, ``e0 >=
  1``, ``stop.e > e0``, a non-finite value: the scenario file's own checks) is run with the
  base scenario's values instead and reported with status "invalid" and NaN results; the
  others are unaffected.

File formats, chosen by the extension of ``out``: ``.csv`` (pandas; floats written to
round-trip exactly), ``.parquet`` (pyarrow) and ``.nc`` (netCDF-4 through xarray and
h5netcdf; dimension ``member``). Parquet and netCDF need the ``io`` extra.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import glob
import hashlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from . import models
from .scenario import EPS_FACTORS, SCHEMA, SIZE_KEYS, Scenario, ScenarioError, load_scenario

if TYPE_CHECKING:
    import pandas as pd

#: Members per chunk unless told otherwise (a few seconds of the averaged model on one core).
DEFAULT_CHUNK_SIZE = 4096
#: ... and for the models that take longer per member. An "exact" chunk runs as long as its
#: longest-lived member: smaller chunks of members sorted by predicted lifetime waste less
#: (paper-1, H ~ N(20, 2) km: the sum over chunks of the most revolutions in the chunk is 1.09
#: times the total for chunks of 1024, 1.5 for chunks of 4096; see :func:`_run_order`).
MODEL_CHUNK_SIZE = {"exact": 1024}


def default_chunk_size(model: str) -> int:
    """Members per chunk when none is given: :data:`MODEL_CHUNK_SIZE`, else
    :data:`DEFAULT_CHUNK_SIZE`."""
    return MODEL_CHUNK_SIZE.get(model, DEFAULT_CHUNK_SIZE)
#: The default model of a study: the averaged equations, ~100x faster than "exact" per member
#: and valid at any eccentricity (see :mod:`satdrag_jax.models`).
DEFAULT_MODEL = "averaged"
DISTRIBUTIONS = ("normal", "uniform", "lognormal")
FORMATS = (".csv", ".parquet", ".nc")
_MANIFEST = "manifest.json"
_MANIFEST_FORMAT = 1
_STATUS_CODE = {name: code for code, name in models.STATUS_NAMES.items()}
_INVALID = _STATUS_CODE["invalid"]
_FLOAT_FIELDS = tuple(f for f in models.RESULT_FIELDS if f not in ("status", "in_validity"))


# --- Input: keys, grids and distributions -------------------------------------------------------


def _dotted(key: str) -> str:
    """The dotted form of a key given as ``section.key`` or ``section__key``."""
    return key.replace("__", ".", 1) if "." not in key else key


def _check_key(key: str, label: str) -> str:
    """The dotted key, or a ScenarioError if it is not a numeric scenario key."""
    if not isinstance(key, str):
        raise ScenarioError(f"{label}: key {key!r} must be a string such as 'atmosphere.H_km'")
    dotted = _dotted(key.strip())
    section, _, name = dotted.partition(".")
    numeric = [f"{s}.{f}" for s in SCHEMA for f in SCHEMA[s] if SCHEMA[s][f].kind is float]
    if section not in SCHEMA or name not in SCHEMA[section]:
        raise ScenarioError(f"{label}: unknown key {key!r}; numeric keys: " + ", ".join(numeric))
    if SCHEMA[section][name].kind is not float:
        raise ScenarioError(f"{label}: {key!r} is not a number; only numeric keys can vary: "
                            + ", ".join(numeric))
    return dotted


def _number(text: str, what: str, label: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise ScenarioError(f"{label}: {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(x):
        raise ScenarioError(f"{label}: {what} {text.strip()!r} must be finite")
    return x


def parse_grid(text: str) -> tuple[str, np.ndarray]:
    """Parse ``KEY=START:STOP:NUM`` (the ``--grid`` option) into a key and its values.

    Args:
        text: e.g. ``"atmosphere.H_km=15:25:11"``: ``NUM`` evenly spaced values from ``START``
            to ``STOP``, both included (:func:`numpy.linspace`); ``NUM = 1`` gives ``START``.

    Returns:
        ``(KEY as given, values)``.

    Raises:
        ScenarioError: a one-line message naming the option and what is allowed.
    """
    label = f"--grid {text!r}"
    form = "must be KEY=START:STOP:NUM, e.g. atmosphere.H_km=15:25:11"
    key, sep, spec = text.partition("=")
    parts = spec.split(":")
    if not sep or not key.strip() or len(parts) != 3:
        raise ScenarioError(f"{label}: {form}")
    _check_key(key, label)
    start = _number(parts[0], "START", label)
    stop = _number(parts[1], "STOP", label)
    try:
        num = int(parts[2])
    except ValueError:
        raise ScenarioError(f"{label}: NUM {parts[2].strip()!r} must be a whole number >= 1") from None
    if num < 1:
        raise ScenarioError(f"{label}: NUM {num} must be a whole number >= 1")
    return key.strip(), np.linspace(start, stop, num)


class Dist(NamedTuple):
    """A distribution of one key in a Monte Carlo run.

    Attributes:
        kind: "normal" (``a`` the mean, ``b`` the standard deviation), "uniform" (on
            ``[a, b)``), or "lognormal" (``exp(X)`` with ``X ~ normal(a, b)``: ``a`` and ``b``
            are the mean and standard deviation of the logarithm, NumPy's convention).
        a, b: the two parameters, in the key's units (for "lognormal", of its logarithm).
    """

    kind: str
    a: float
    b: float

    def __str__(self) -> str:
        return f"{self.kind}({self.a!r},{self.b!r})"


_DIST_RE = re.compile(r"^\s*([a-z]+)\s*\(([^(),]*),([^(),]*)\)\s*$")
_DIST_FORM = "KEY=normal(MU,SIGMA), KEY=uniform(A,B) or KEY=lognormal(MU,SIGMA)"


def parse_dist_spec(spec: str | Dist | tuple, label: str = "dist", *,
                    where: str | None = None) -> Dist:
    """A :class:`Dist` from ``"normal(MU,SIGMA)"``, ``"uniform(A,B)"``, ``"lognormal(MU,SIGMA)"``
    (or a ``Dist`` / ``(kind, a, b)`` tuple), checked: SIGMA >= 0, A <= B, finite numbers.

    Raises:
        ScenarioError: a one-line message starting with ``where`` (default ``label = spec``)
            and saying what is allowed.
    """
    where = where or f"{label} = {spec!r}"
    if isinstance(spec, tuple) and not isinstance(spec, Dist) and len(spec) == 3:
        spec = Dist(*spec)
    if isinstance(spec, Dist):
        kind, a, b = spec.kind, spec.a, spec.b
        try:
            a, b = float(a), float(b)
        except (TypeError, ValueError):
            raise ScenarioError(f"{where}: parameters must be numbers") from None
    elif isinstance(spec, str):
        m = _DIST_RE.match(spec)
        if not m:
            raise ScenarioError(f"{where}: must be {_DIST_FORM.replace('KEY=', '')}")
        kind = m.group(1)
        a = _number(m.group(2), "the first parameter", where)
        b = _number(m.group(3), "the second parameter", where)
    else:
        raise ScenarioError(f"{where}: must be a string such as 'normal(20,2)'")
    if kind not in DISTRIBUTIONS:
        raise ScenarioError(f"{where}: unknown distribution {kind!r}; allowed: "
                            + ", ".join(DISTRIBUTIONS))
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ScenarioError(f"{where}: parameters must be finite")
    if kind in ("normal", "lognormal") and b < 0.0:
        raise ScenarioError(f"{where}: SIGMA = {b!r} must be >= 0")
    if kind == "uniform" and b < a:
        raise ScenarioError(f"{where}: B = {b!r} must be >= A = {a!r}")
    return Dist(kind, a, b)


def parse_dist(text: str) -> tuple[str, Dist]:
    """Parse ``KEY=normal(MU,SIGMA)`` (the ``--dist`` option; also ``uniform``, ``lognormal``).

    Returns:
        ``(KEY as given, Dist)``.

    Raises:
        ScenarioError: a one-line message naming the option and what is allowed.
    """
    label = f"--dist {text!r}"
    key, sep, spec = text.partition("=")
    if not sep or not key.strip():
        raise ScenarioError(f"{label}: must be {_DIST_FORM}")
    _check_key(key, label)
    if not _DIST_RE.match(spec):
        raise ScenarioError(f"{label}: must be {_DIST_FORM}")
    return key.strip(), parse_dist_spec(spec, where=label)


def _draw_fn():
    import jax

    @functools.partial(jax.jit, static_argnums=0)
    def draw(kind, key, a, b, members):
        def one(i):
            k = jax.random.fold_in(key, i)
            if kind == "uniform":
                return a + (b - a) * jax.random.uniform(k, dtype=np.float64)
            z = a + b * jax.random.normal(k, dtype=np.float64)
            return jax.numpy.exp(z) if kind == "lognormal" else z

        return jax.vmap(one)(members)

    return draw


@functools.lru_cache(maxsize=1)
def _drawer():
    return _draw_fn()


def draw(dist: Dist, key: str, seed: int, members: np.ndarray) -> np.ndarray:
    """The values of ``key`` for the given member indices of a Monte Carlo run.

    Counter-based (``jax.random``, threefry2x32): member ``i`` of key ``KEY`` draws from
    ``fold_in(fold_in(key(seed), crc32(KEY)), i)``, so its value depends only on the seed, the
    key (in dotted form) and ``i``: never on the chunk size, the devices, the number of
    processes, the order of the keys or which other keys vary.

    Args:
        dist: the distribution.
        key: the scenario key (``"atmosphere.H_km"``).
        seed: a non-negative integer.
        members: member indices (integers in ``[0, 2**32)``).

    Returns:
        The drawn values, float64, one per member, in the unit of ``key``.
    """
    import jax

    root = jax.random.key(int(seed), impl="threefry2x32")
    root = jax.random.fold_in(root, zlib.crc32(_dotted(key).encode()))
    idx = np.asarray(members, dtype=np.uint32).reshape(-1)
    # Padded to a power of two: a handful of compiled shapes for any chunk lengths.
    size = max(256, 1 << max(idx.size - 1, 0).bit_length())
    padded = np.pad(idx, (0, size - idx.size), mode="edge") if idx.size else np.zeros(size, np.uint32)
    return np.asarray(_drawer()(dist.kind, root, dist.a, dist.b, padded))[: idx.size]


# --- Members: what each study varies ------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Members:
    """The members of a study: how many, and the varied values of any range of them."""

    kind: str  # "sweep" or "monte_carlo"
    names: tuple[str, ...]  # the keys as given (column names)
    keys: tuple[str, ...]  # the same keys, dotted
    n: int
    values: Callable[[np.ndarray], dict[str, np.ndarray]]  # member indices -> {name: values}
    digest: str  # SHA-256 of what defines the members


def _grid_members(grid: Mapping[str, Any]) -> _Members:
    if not isinstance(grid, Mapping) or not grid:
        raise ScenarioError("grid: must be a non-empty dict {key: 1-D array of values}")
    names, keys, axes = [], [], []
    for name, vals in grid.items():
        label = f"grid[{name!r}]"
        keys.append(_check_key(name, label))
        names.append(name.strip())
        a = np.asarray(vals, dtype=np.float64) if not isinstance(vals, str) else None
        if a is None or a.ndim != 1 or a.size == 0:
            raise ScenarioError(f"{label}: must be a non-empty 1-D array of numbers")
        axes.append(a)
    _no_duplicates(names, keys, "grid")
    shape = tuple(a.size for a in axes)
    n = math.prod(shape)

    def values(members):
        # Full factorial in C order: the first key varies slowest (itertools.product).
        idx = np.unravel_index(members, shape)
        return {nm: ax[i] for nm, ax, i in zip(names, axes, idx)}

    h = hashlib.sha256(b"sweep")
    for k, a in zip(keys, axes):
        h.update(k.encode() + b"\0" + a.astype("<f8").tobytes())
    return _Members("sweep", tuple(names), tuple(keys), n, values, h.hexdigest())


def _mc_members(dists: Mapping[str, Any], n: int, seed: int) -> _Members:
    if not isinstance(dists, Mapping) or not dists:
        raise ScenarioError("dists: must be a non-empty dict {key: 'normal(MU,SIGMA)' | ...}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n < 2**32:
        raise ScenarioError(f"n = {n!r}: must be a whole number in [1, 2**32)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise ScenarioError(f"seed = {seed!r}: must be a whole number in [0, 2**63)")
    names, keys, specs = [], [], []
    for name, spec in dists.items():
        label = f"dists[{name!r}]"
        keys.append(_check_key(name, label))
        names.append(name.strip())
        specs.append(parse_dist_spec(spec, label))
    _no_duplicates(names, keys, "dists")

    def values(members):
        return {nm: draw(d, k, seed, members) for nm, k, d in zip(names, keys, specs)}

    text = json.dumps([int(n), int(seed), [[k, str(d)] for k, d in zip(keys, specs)]])
    digest = hashlib.sha256(b"monte_carlo" + text.encode()).hexdigest()
    return _Members("monte_carlo", tuple(names), tuple(keys), int(n), values, digest)


def _no_duplicates(names, keys, label):
    seen = {}
    for nm, k in zip(names, keys):
        if k in seen:
            raise ScenarioError(f"{label}: {seen[k]!r} and {nm!r} name the same key {k}")
        seen[k] = nm


def _admissible(values: Mapping[str, np.ndarray], keys: Sequence[str], names: Sequence[str],
                base: Mapping[str, Any]) -> np.ndarray:
    """Per member: whether its values pass the scenario file's own checks (finite, in range,
    ``stop.e <= e0``); the perigee above the surface is checked inside the model."""
    n = len(next(iter(values.values())))
    ok = np.ones(n, dtype=bool)
    for k, nm in zip(keys, names):
        v = values[nm]
        section, _, field = k.partition(".")
        check = SCHEMA[section][field].check
        good = np.isfinite(v)
        if check is not None:
            uniq, inv = np.unique(v, return_inverse=True)
            passed = np.array([bool(np.isfinite(x)) and check(float(x)) is None for x in uniq])
            good &= passed[inv.reshape(-1)]
        ok &= good
    by_key = dict(zip(keys, names))
    if "stop.e" in base:
        e0 = values[by_key["orbit.e0"]] if "orbit.e0" in by_key else base["orbit.e0"]
        es = values[by_key["stop.e"]] if "stop.e" in by_key else base["stop.e"]
        ok &= ~(np.asarray(es) > np.asarray(e0))
    return ok


# --- The batch on the devices -------------------------------------------------------------------


def _prepare(scenario: Scenario, keys: tuple[str, ...], model: str):
    """Static configuration, fixed values and base values for varying ``keys`` (sorted).

    The same preparation as :func:`satdrag_jax.models.run_batch`, without its conversion to
    NumPy, so that a chunk can be placed on the mesh before the call.
    """
    models._check_model(model, scenario)
    for k in keys:
        if k not in scenario.values and k not in SIZE_KEYS and k not in EPS_FACTORS:
            raise ScenarioError(f"{k}: not set in scenario {scenario.name!r}; set it there (or as "
                                "an override) to vary it")
    sc = models._restructure(scenario, keys)
    config, values = models.split(sc)
    if "vehicle.cn" in keys:
        config = config._replace(lateral=True)
    fixed = {k: x for k, x in values.items() if k not in keys}
    base = {k: values[k] for k in keys}
    return sc, config, fixed, base


@functools.lru_cache(maxsize=32)
def _sharded(config, model: str, keys: tuple[str, ...], devices: tuple):
    """``(mesh, f)``: ``f(fixed, varying)`` runs the vmapped single-orbit function of
    :mod:`satdrag_jax.models` on each device's share of the members (``shard_map``)."""
    import jax
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices, dtype=object), ("member",))
    batch = models._jitted_batch(config, model, keys)
    f = jax.shard_map(batch, mesh=mesh, in_specs=(P(), P("member")), out_specs=P("member"),
                      check_vma=False)
    return mesh, jax.jit(f)


def _dispatch(fn, mesh, fixed, varying: Mapping[str, np.ndarray], padded: int):
    """Start one chunk, padded to ``padded`` members, on the mesh (returns at once: JAX
    dispatches asynchronously, so the previous chunk is saved while this one runs)."""
    import jax
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    n = len(next(iter(varying.values())))
    member = NamedSharding(mesh, P("member"))
    arrays = {k: jax.device_put(np.pad(v, (0, padded - n), mode="edge"), member)
              for k, v in varying.items()}
    return fn(jax.device_put(fixed, NamedSharding(mesh, P())), arrays)


#: Models whose cost per member grows with the member's lifetime (revolution by revolution),
#: run in the order of a predicted lifetime (:func:`_run_order`).
_BALANCED_MODELS = ("exact",)
#: Members per call of the lifetime prediction.
_PREDICT_CHUNK = 1 << 16


def _run_order(sc: Scenario, keys: tuple[str, ...], members: _Members, model: str,
               devices: tuple) -> np.ndarray:
    """The order in which the members are run: position ``j`` of the study runs member
    ``order[j]``.

    A chunk is one vmapped computation, so it lasts as long as its slowest member. For the
    models of :data:`_BALANCED_MODELS` that is the member with the most revolutions: in a
    Monte Carlo of paper-1 over H ~ N(20, 2) km the longest-lived of 1024 random members makes
    1.5 times the mean number of revolutions. So these members run sorted by the lifetime the
    closed forms (model "analytic", microseconds per member) predict for them, and each chunk
    holds members of similar cost (3072 members in chunks of 1024: 1.3 times less CPU time).
    Where the closed forms do not cover the scenario (:func:`models.analytic_coverage`), or for
    the other models, the members run in their own order. Members the closed forms cannot
    predict (inadmissible values, outside their coverage) come last. The results do not depend
    on the order; several processes use process 0's.
    """
    order = np.arange(members.n)
    if model not in _BALANCED_MODELS or models.analytic_coverage(sc) is not None:
        return order
    import jax

    sc_r, config, fixed, base = _prepare(sc, keys, "analytic")
    mesh, fn = _sharded(config, "analytic", keys, devices)
    size = min(_PREDICT_CHUNK, members.n)
    padded = -(-size // len(devices)) * len(devices)
    t = []
    for start in range(0, members.n, size):
        given = members.values(order[start:start + size])
        ok = _admissible(given, members.keys, members.names, sc_r.values)
        varying = {k: np.where(ok, given[nm], base[k]) for k, nm in zip(members.keys, members.names)}
        out = _dispatch(fn, mesh, fixed, varying, padded)
        t.append(np.where(ok, np.asarray(out.t_hours)[: len(ok)], np.nan))
    t = np.concatenate(t)
    order = np.argsort(np.where(np.isfinite(t), t, np.inf), kind="stable")
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        order = np.asarray(multihost_utils.broadcast_one_to_all(order))
    return order


def _collect(out, n: int) -> dict[str, np.ndarray]:
    """The first ``n`` members of a dispatched chunk, as NumPy arrays."""
    return {f: np.asarray(getattr(out, f))[:n] for f in models.RESULT_FIELDS}


# --- Files --------------------------------------------------------------------------------------


def check_out_path(out) -> Path:
    """``out`` as a Path, or a ScenarioError: an unknown extension, a missing folder, or the
    writer's package not installed."""
    path = Path(out)
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise ScenarioError(f"out {str(out)!r}: must end in .csv, .parquet or .nc")
    folder = path.resolve().parent
    if not folder.is_dir():
        raise ScenarioError(f"out {str(out)!r}: no such directory {str(folder)!r}")
    need = {".parquet": ("pyarrow",), ".nc": ("xarray", "h5netcdf")}.get(ext, ())
    for mod in need:
        try:
            __import__(mod)
        except ImportError:
            raise ScenarioError(f"out {str(out)!r}: {ext} files need {mod} (pip install "
                                "'satdrag_jax[io]')") from None
    return path


def _atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, fsync, then rename it over ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def write_table(df, out) -> None:
    """Write a study's table to ``out`` (``.csv``, ``.parquet`` or ``.nc``), atomically.

    Raises:
        ScenarioError: as :func:`check_out_path` (extension, folder, missing writer package).
    """
    path = check_out_path(out)
    ext = path.suffix.lower()

    def write(tmp):
        if ext == ".csv":
            df.to_csv(tmp, index=False)
        elif ext == ".parquet":
            df.to_parquet(tmp, index=False, engine="pyarrow")
        else:
            import xarray as xr

            data = {c: ("member", df[c].to_numpy().astype(str) if c == "status"
                        else df[c].to_numpy()) for c in df.columns}
            # What the results depend on, not where they ran: a resumed run's file is the same.
            attrs = {k: df.attrs[k] for k in ("kind", "scenario", "model") if k in df.attrs}
            ds = xr.Dataset(data, coords={"member": np.arange(len(df))}, attrs=attrs)
            ds.to_netcdf(tmp, engine="h5netcdf")

    _atomic_write(path, write)


def read_table(path):
    """Read back a table written by :func:`write_table` as a DataFrame.

    Raises:
        ScenarioError: for an extension other than ``.csv``, ``.parquet``, ``.nc``.
    """
    import pandas as pd

    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".csv":
        return pd.read_csv(path)
    if ext == ".parquet":
        return pd.read_parquet(path)
    if ext == ".nc":
        import xarray as xr

        with xr.open_dataset(path, engine="h5netcdf") as ds:
            df = ds.to_dataframe().reset_index(drop=True)
        return df
    raise ScenarioError(f"{str(path)!r}: must end in " + ", ".join(FORMATS))


class _Sidecar:
    """The chunk folder ``OUT.chunks/`` of a run: its manifest and one ``.npz`` per chunk."""

    def __init__(self, out: Path):
        self.dir = out.with_name(out.name + ".chunks")

    def chunk(self, c: int) -> Path:
        return self.dir / f"chunk-{c:08d}.npz"

    def existing(self) -> bool:
        return self.dir.is_dir()

    def check(self, manifest: dict, resume: bool) -> str | None:
        """Why this run may not use the folder, or None."""
        if not self.existing():
            return None
        path = self.dir / _MANIFEST
        if not resume:
            if not path.exists() and not any(self.dir.glob("chunk-*.npz")):
                return None
            return (f"{self.dir} holds the chunks of an interrupted run: pass resume=True "
                    "(--resume) to continue it, or delete the folder to start afresh")
        if not path.exists():
            if any(self.dir.glob("chunk-*.npz")):
                return f"{self.dir}: chunks without {_MANIFEST}; delete the folder to start afresh"
            return None
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            return f"{path}: unreadable ({exc}); delete the folder to start afresh"
        if old.get("inputs_sha256") == manifest["inputs_sha256"]:
            return None
        differ = [k for k, v in manifest["parts"].items() if old.get("parts", {}).get(k) != v]
        hint = ""
        if "chunk_size" in differ:
            hint = f" (the interrupted run used chunk_size {old.get('chunk_size')})"
        return (f"resume: the inputs differ from those of the interrupted run in {self.dir}: "
                + ", ".join(differ or ["format"]) + hint + "; rerun them as they were, or "
                "delete the folder (or choose another output file) to start afresh")

    def started(self) -> bool:
        return (self.dir / _MANIFEST).exists()

    def start(self, manifest: dict) -> None:
        self.dir.mkdir(exist_ok=True)
        for stale in self.dir.glob(".*.tmp-*"):  # left by a kill during a write
            with contextlib.suppress(OSError):
                stale.unlink()
        # ... and beside the output: a kill while the final file was being written.
        out_name = self.dir.name[: -len(".chunks")]
        for stale in self.dir.parent.glob(f".{glob.escape(out_name)}.tmp-*"):
            with contextlib.suppress(OSError):
                stale.unlink()
        text = json.dumps(manifest, indent=1, sort_keys=True)
        path = self.dir / _MANIFEST

        def write(tmp):
            Path(tmp).write_text(text)

        _atomic_write(path, write)

    def load(self, c: int, member: np.ndarray) -> dict | None:
        """The results of chunk ``c`` if it is on disk, whole and of the members ``member``
        (indices, in the order run)."""
        path = self.chunk(c)
        if not path.exists():
            return None
        try:
            with np.load(path) as z:
                res = {f: z[f] for f in models.RESULT_FIELDS}
                saved = z["member"]
        except (OSError, ValueError, KeyError, EOFError):
            return None
        if saved.shape != member.shape or not np.array_equal(saved, member):
            return None
        if any(v.shape != member.shape for v in res.values()):
            return None
        return res

    def save(self, c: int, res: dict, member: np.ndarray) -> None:
        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, member=member, **res)

        _atomic_write(self.chunk(c), write)

    def remove(self) -> None:
        """Delete the folder, its manifest last: a kill part-way leaves a folder that resumes
        (recomputing the chunks already deleted) rather than chunks without a manifest."""
        for chunk in self.dir.glob("chunk-*.npz"):
            with contextlib.suppress(OSError):
                chunk.unlink()
        with contextlib.suppress(OSError):
            (self.dir / _MANIFEST).unlink()
        shutil.rmtree(self.dir, ignore_errors=True)


# --- Progress -----------------------------------------------------------------------------------


class _Progress:
    """A tqdm bar on a terminal (members/s, ETA), a user callback, or nothing."""

    def __init__(self, progress, total: int, done: int, label: str, main_process: bool):
        self.callback = progress if callable(progress) else None
        self.total = total
        self.done = done
        show = sys.stderr.isatty() if progress is None else progress is True
        self.bar = None
        if show and main_process and total:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done, unit="member", unit_scale=True,
                            desc=label, dynamic_ncols=True, file=sys.stderr, smoothing=0.1)

    def update(self, k: int) -> None:
        self.done += k
        if self.bar is not None:
            self.bar.update(k)
        if self.callback is not None:
            self.callback(self.done, self.total)

    def close(self):
        if self.bar is not None:
            self.bar.close()


# --- Running a study ----------------------------------------------------------------------------


def _barrier(name: str) -> None:
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _agree(why: str | None) -> None:
    """Raise on every process if any process has a reason to refuse (no process left waiting)."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        flags = multihost_utils.process_allgather(np.array([why is not None], dtype=np.int32))
        bad = np.flatnonzero(np.asarray(flags).reshape(-1))
        if bad.size and why is None:
            why = f"process {int(bad[0])} refused to start (see its error)"
    if why is not None:
        raise ScenarioError(why)


def _gather(results: dict[int, dict], chunks: list[tuple[int, int]], nproc: int, pid: int):
    """Every process's chunk results on every process (``process_allgather``)."""
    from jax.experimental import multihost_utils

    width = max(stop - start for start, stop in chunks)
    slots = -(-len(chunks) // nproc)
    mine = np.full((slots, width, len(models.RESULT_FIELDS)), np.nan)
    for c, res in results.items():
        n = len(res["status"])
        mine[c // nproc, :n] = np.stack([res[f].astype(np.float64) for f in models.RESULT_FIELDS], 1)
    every = np.asarray(multihost_utils.process_allgather(mine))  # (nproc, slots, width, fields)
    out = {}
    for c, (start, stop) in enumerate(chunks):
        block = every[c % nproc, c // nproc, : stop - start]
        res = {f: block[:, j] for j, f in enumerate(models.RESULT_FIELDS)}
        res["status"] = res["status"].astype(np.int64)
        res["in_validity"] = res["in_validity"].astype(bool)
        out[c] = res
    return out


def _study(scenario, members: _Members, model: str, out, chunk_size: int | None, resume: bool,
           progress, devices) -> pd.DataFrame:
    import jax
    import pandas as pd

    t_start = time.perf_counter()
    sc = load_scenario(scenario)
    if chunk_size is None:
        chunk_size = default_chunk_size(model)
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ScenarioError(f"chunk_size = {chunk_size!r}: must be a whole number >= 1")
    chunk_size = int(chunk_size)
    path = check_out_path(out) if out is not None else None
    if resume and path is None:
        raise ScenarioError("resume: needs an output file (out / --out) whose chunks to resume")
    order = tuple(sorted(members.keys))
    sc_r, config, fixed, base = _prepare(sc, order, model)
    devices = tuple(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ScenarioError("devices: must name at least one device")
    nproc, pid = jax.process_count(), jax.process_index()

    n = members.n
    chunks = [(s, min(s + chunk_size, n)) for s in range(0, n, chunk_size)]
    ndev = len(devices)
    padded = -(-min(chunk_size, n) // ndev) * ndev
    mine = [c for c in range(len(chunks)) if c % nproc == pid]

    sidecar = None
    if path is not None:
        from . import __version__

        parts = {
            "scenario": hashlib.sha256(sc.to_toml().encode()).hexdigest(),
            "model": model,
            "members": members.digest,
            "chunk_size": chunk_size,
            "version": __version__,
        }
        manifest = {
            "format": _MANIFEST_FORMAT, "kind": members.kind, "scenario": sc.name,
            "model": model, "keys": list(members.names), "n": n, "chunk_size": chunk_size,
            "n_chunks": len(chunks), "parts": parts,
            "inputs_sha256": hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest(),
        }
        sidecar = _Sidecar(path)
        _agree(sidecar.check(manifest, resume))
        # Process 0 prepares the folder first; on a file system shared by the processes the
        # others then find it ready, on separate file systems each prepares its own.
        if pid == 0:
            sidecar.start(manifest)
        _barrier("satdrag-study-started")
        if pid != 0 and not sidecar.started():
            sidecar.start(manifest)

    run_order = _run_order(sc, order, members, model, devices)
    results: dict[int, dict] = {}
    if sidecar is not None:
        for c in mine:
            res = sidecar.load(c, run_order[chunks[c][0]:chunks[c][1]])
            if res is not None:
                results[c] = res
    todo = [c for c in mine if c not in results]
    total = sum(chunks[c][1] - chunks[c][0] for c in mine)
    done = total - sum(chunks[c][1] - chunks[c][0] for c in todo)
    bar = _Progress(progress, total, done, f"{members.kind} {model}", pid == 0)
    def finish(c, ok, out):
        start, stop = chunks[c]
        res = _collect(out, stop - start)
        if not ok.all():
            for f in _FLOAT_FIELDS:
                res[f] = np.where(ok, res[f], np.nan)
            res["status"] = np.where(ok, res["status"], _INVALID)
            res["in_validity"] = res["in_validity"] & ok
        if sidecar is not None:
            sidecar.save(c, res, run_order[start:stop])
        results[c] = res
        bar.update(stop - start)

    try:
        if todo:
            mesh, fn = _sharded(config, model, order, devices)
        pending = None
        for c in todo:
            start, stop = chunks[c]
            given = members.values(run_order[start:stop])
            ok = _admissible(given, members.keys, members.names, sc_r.values)
            varying = {k: np.where(ok, given[nm], base[k])
                       for k, nm in zip(members.keys, members.names)}
            running = (c, ok, _dispatch(fn, mesh, fixed, varying, padded))
            if pending is not None:
                finish(*pending)
            pending = running
        if pending is not None:
            finish(*pending)
    finally:
        bar.close()

    if nproc > 1:
        results = _gather(results, chunks, nproc, pid)
    table = dict(members.values(np.arange(n)))
    for f in models.RESULT_FIELDS:
        column = np.concatenate([results[c][f] for c in range(len(chunks))])
        table[f] = np.empty_like(column)
        table[f][run_order] = column
    status = table["status"].astype(np.int64)
    names = [models.STATUS_NAMES.get(i, "unknown") for i in range(max(models.STATUS_NAMES) + 1)]
    table["status"] = np.array(names, dtype=object)[status]
    df = pd.DataFrame(table)
    df.attrs.update({"kind": members.kind, "scenario": sc.name, "model": model,
                     "n_devices": ndev, "n_processes": nproc})
    if path is not None:
        if pid == 0:
            write_table(df, path)
        _barrier("satdrag-study-written")
        sidecar.remove()
    df.attrs["wall_s"] = time.perf_counter() - t_start
    return df


def sweep(scenario: Scenario | str, grid: Mapping[str, Any], model: str = DEFAULT_MODEL,
          out: str | os.PathLike | None = None, chunk_size: int | None = None,
          resume: bool = False, progress: bool | Callable[[int, int], None] | None = None,
          devices: Sequence | None = None) -> pd.DataFrame:
    """The full factorial grid over scenario keys, one row per member.

    Args:
        scenario: the base scenario (a :class:`Scenario`, a built-in name or a path).
        grid: keys mapped to 1-D arrays of values, e.g. ``{"atmosphere.H_km":
            np.linspace(15, 25, 11), "orbit.e0": [0.2, 0.3, 0.4]}``. Keys are dotted
            (``section.key``) or ``section__key``; the columns are named exactly as given.
            Members run over every combination, the first key varying slowest.
        model: one of :data:`satdrag_jax.models.MODELS` (default "averaged").
        out: optional ``.csv``, ``.parquet`` or ``.nc`` file to write (atomically), with its
            chunks saved as they finish in the folder ``OUT.chunks/`` (see the module
            docstring).
        chunk_size: members per chunk (bounds the memory; the chunk is the unit of saved work);
            ``None``: :func:`default_chunk_size` (4096; 1024 for "exact").
        resume: continue an interrupted run with the same inputs from ``OUT.chunks/``.
        progress: None for a progress bar when stderr is a terminal; True always; False never;
            or a callable ``progress(done, total)`` called after each saved chunk.
        devices: the devices to shard each chunk over (default ``jax.local_devices()``).

    Returns:
        A :class:`pandas.DataFrame`: the grid keys (in their own units), then the
        ``RESULT_FIELDS`` (``status`` as text; hours, km and deg as their names say, see
        :class:`~satdrag_jax.models.Result`). ``df.attrs`` records the kind, scenario, model,
        devices, processes and ``wall_s``.

    Several processes (hosts): in each of them, before the study,
    ``jax.distributed.initialize(coordinator_address="HOST0:PORT", num_processes=N,
    process_id=I)`` (on SLURM or Open MPI plain ``jax.distributed.initialize()``), then the
    same ``sweep(...)`` call. Each process runs chunks ``c`` with ``c % N == I`` on its local
    devices; process 0 writes ``out``; every process returns the whole table.

    Raises:
        ScenarioError: bad input (one-line message), or a resume whose inputs differ.
        RuntimeError: if float64 is not enabled (``jax_enable_x64``), as for
            :func:`satdrag_jax.models.run`.
    """
    return _study(scenario, _grid_members(grid), model, out, chunk_size, resume, progress,
                  devices)


def monte_carlo(scenario: Scenario | str, dists: Mapping[str, Any], n: int, seed: int = 0,
                model: str = DEFAULT_MODEL, out: str | os.PathLike | None = None,
                chunk_size: int | None = None, resume: bool = False,
                progress: bool | Callable[[int, int], None] | None = None,
                devices: Sequence | None = None) -> pd.DataFrame:
    """``n`` members with keys drawn independently from distributions, one row per member.

    Args:
        scenario: the base scenario.
        dists: keys mapped to ``"normal(MU,SIGMA)"``, ``"uniform(A,B)"``,
            ``"lognormal(MU,SIGMA)"`` (the mean and standard deviation of the logarithm) or
            :class:`Dist`, e.g. ``{"atmosphere.H_km": "normal(20,2)"}``. A draw outside a key's
            admissible range (a negative ``H_km``) makes that member "invalid", not the run.
        n: the number of members, in ``[1, 2**32)``.
        seed: a non-negative integer. Draws use ``jax.random`` (threefry2x32), counter-based
            per member (see :func:`draw`): the same seed gives the same members whatever the
            chunk size, devices or processes, and member ``i`` of a run of ``n`` is member
            ``i`` of any longer run.
        model, out, chunk_size, resume, progress, devices: as for :func:`sweep` (several
            processes likewise).

    Returns:
        A :class:`pandas.DataFrame`: the drawn keys (named as given), then the
        ``RESULT_FIELDS`` (``status`` as text).

    Raises:
        ScenarioError: bad input (an unknown or non-numeric key, a malformed distribution,
            ``n`` or ``seed`` out of range; one-line message), or a resume whose inputs differ.
        RuntimeError: if float64 is not enabled.
    """
    return _study(scenario, _mc_members(dists, n, seed), model, out, chunk_size, resume,
                  progress, devices)


# --- Summaries ----------------------------------------------------------------------------------


def summary(df) -> dict:
    """``n``, ``n_ok`` (status stopped or reentered) and, for ``t_hours`` (hours) and ``drp_km``
    (km), the mean, std, p5, p50 and p95 over the ok members (``None`` where there are none),
    and ``status_counts``."""
    ok = df["status"].isin(["stopped", "reentered"]).to_numpy()
    out: dict[str, Any] = {"n": len(df), "n_ok": int(ok.sum())}
    if "in_validity" in df.columns:
        # Ok members the model ran outside its domain of validity (laplace, analytic at
        # small lambda p): counted in the statistics, but worth a warning.
        out["n_outside_validity"] = int((ok & ~df["in_validity"].to_numpy(dtype=bool)).sum())
    for col in ("t_hours", "drp_km"):
        v = df[col].to_numpy(dtype=np.float64)[ok]
        v = v[np.isfinite(v)]
        if v.size == 0:
            out[col] = {k: None for k in ("mean", "std", "p5", "p50", "p95")}
            continue
        p5, p50, p95 = np.percentile(v, [5.0, 50.0, 95.0])
        out[col] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
                    "p5": float(p5), "p50": float(p50), "p95": float(p95)}
    out["status_counts"] = {k: int(v) for k, v in df["status"].value_counts().items()}
    return out


def plot_lifetimes(df, path, title: str | None = None) -> None:
    """Draw the distribution of ``t_hours``, in days, of the ok members to a PNG (matplotlib).

    Raises:
        ImportError: if matplotlib is not installed (the ``plot`` extra).
    """
    from matplotlib.figure import Figure  # not pyplot: leaves the caller's backend alone

    ok = df["status"].isin(["stopped", "reentered"]).to_numpy()
    days = df["t_hours"].to_numpy(dtype=np.float64)[ok] / 24.0
    days = days[np.isfinite(days)]
    fig = Figure(figsize=(7.0, 4.2), dpi=120)
    ax = fig.subplots()
    if days.size:
        ax.hist(days, bins=min(80, max(10, int(np.sqrt(days.size)))), color="#3b6ea8")
        for q, style in zip(np.percentile(days, [5, 50, 95]), (":", "-", ":")):
            ax.axvline(q, color="k", linestyle=style, linewidth=1.0)
    ax.set_xlabel("time to the stop condition, days (lines: p5, p50, p95)")
    ax.set_ylabel("members")
    ax.set_title(title or f"{len(days)} of {len(df)} members ok")
    fig.tight_layout()
    fig.savefig(path)
