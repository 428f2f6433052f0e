"""NRLMSIS 2.1 (through pymsis) tabulated once, as a log-spline density law.

The global-mean profile of NRLMSIS 2.1 (an area-weighted mean over latitudes and local solar
times, optionally over the year) is tabulated at node altitudes for given solar and
geomagnetic activity ([`msis_table`][satdrag_jax.atmosphere.msis.msis_table]); the law of a run whose activity changes
day by day is [`satdrag_jax.atmosphere.msis_activity`][satdrag_jax.atmosphere.msis_activity], on the lattice of 81-day mean fluxes of
[`msis_flux_nodes`][satdrag_jax.atmosphere.msis.msis_flux_nodes]. pymsis is called only while tabulating, outside any jit.

Tabulating costs seconds per profile, so the profiles and the Ap response grid are also kept on
disk ([`msis_cache_dir`][satdrag_jax.atmosphere.msis.msis_cache_dir]), keyed by the pymsis version and the exact inputs: a
later process reads them instead of calling pymsis again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

from ..cache import cache_root
from .laws import (
    LogDensityTable,
    log_spline_table,
)


def msis_cache_dir() -> Path | None:
    """Folder of the NRLMSIS tables on disk: ``msis/`` of the user cache
    ([`cache_root`][satdrag_jax.cache.cache_root]: ``$SATDRAG_CACHE_DIR``, by default
    ``platformdirs.user_cache_path("satdrag")``); ``None`` when the variable is ``off``."""
    root = cache_root()
    return None if root is None else root / "msis"


def pymsis_module():
    """The ``pymsis`` package (an ImportError naming it where it is missing)."""
    try:
        import pymsis
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the msis atmosphere needs the package pymsis: pip install pymsis"
        ) from exc
    return pymsis


def disk_cached(kind: str, inputs: dict, compute):
    """``compute()`` (a float64 array), read from the disk cache when it holds these inputs.

    The key is the pymsis version with ``inputs`` (every number that enters the computation,
    arrays as their exact bytes), so a new pymsis or a changed grid is a new file. The file is
    written to a temporary name and moved into place, so a reader never sees half of one; a
    file that cannot be read, or that holds other inputs, is computed again and rewritten. An
    unwritable cache only costs the computation.
    """
    import numpy as np

    key = json.dumps({"kind": kind, "pymsis": _pymsis_version(), **inputs}, sort_keys=True)
    folder = msis_cache_dir()
    if folder is None:
        return np.asarray(compute(), dtype=np.float64)
    path = folder / f"{kind}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.npz"
    try:
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["key"]) == key:
                return np.asarray(stored["value"], dtype=np.float64)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        pass  # absent or unreadable: computed and rewritten below
    value = np.asarray(compute(), dtype=np.float64)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{kind}-", suffix=".npz.part")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, key=np.array(key), value=value)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        pass
    return value


@functools.lru_cache(maxsize=1)
def _pymsis_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pymsis")
    except PackageNotFoundError:  # pragma: no cover - depends on the environment
        return str(getattr(pymsis_module(), "__version__", "unknown"))


def array_key(x) -> str:
    """The exact float64 bytes of ``x``, as a hash (a cache key part)."""
    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(x, dtype=np.float64).tobytes()).hexdigest()

MSIS_DEFAULT_ACTIVITY = {"f107": 150.0, "f107a": 150.0, "ap": 15.0}
"""Activity used by ``atmosphere.model = "msis"`` when neither the scenario nor a date gives
it: moderate (mid-cycle) activity, F10.7 = F10.7a = 150 sfu and Ap = 15.
"""


MSIS_LATITUDES = 64
"""Latitudes of the global average: Gauss-Legendre nodes in ``sin(latitude)`` (area weights).
16 would give the mean to 2e-5 (against 48 x 48 points); 64 average down pymsis's
single-precision noise, which is independent between latitudes (see msis_node_altitudes).
"""


MSIS_LONGITUDES = 8
"""Longitudes (local times) of the global average at 00 UT: every 3 h of local time (the
diurnal, semidiurnal and terdiurnal tides; measured within 5e-6 of 48 local times).
"""


MSIS_ANNUAL_DAYS = (1, 92, 183, 274)
"""Days of the year averaged when no date is given: a quarter-year apart (1 Jan, 2 Apr,
2 Jul, 1 Oct), exact for the annual and semiannual terms alone (measured: within 0.6 % of
the mean over all 365 days at 100-1500 km, against +20 % for a single equinox day).
"""


def msis_node_altitudes():
    """Table nodes, km above ``R_E``: 80-130 by 0.25, -200 by 0.625, -300 by 2.5, -2000 by 10.

    The spacing follows a convergence study: the clamped spline on a uniform spacing ``dz``
    against [`msis_global_mean`][satdrag_jax.atmosphere.msis.msis_global_mean] itself (the same average, annual mean, moderate activity)
    at 3000 random altitudes (float32-exact, as pymsis reads them), max relative error of rho
    by altitude band:

    ========  ========  ========  ========  ========  ========  ========  ========
    dz (km)   80-100    100-130   130-150   150-200   200-300   300-600   600-2000
    ========  ========  ========  ========  ========  ========  ========  ========
    10        5.9e-3    8.4e-3    1.9e-4    2.7e-5    3.0e-6    2.4e-7    2.6e-7
    5         2.2e-3    5.0e-4    2.4e-5    2.6e-6    2.1e-7    2.4e-7    2.7e-7
    2.5       7.4e-5    8.9e-5    2.4e-6    2.7e-7    2.1e-7    2.8e-7    2.5e-7
    1.25      1.8e-5    1.0e-5    6.2e-7    1.7e-7    1.8e-7    2.3e-7    3.0e-7
    0.625     1.1e-6    9.0e-7    2.1e-7    1.6e-7    1.9e-7    2.3e-7    3.0e-7
    0.3125    6.2e-7    6.8e-7    1.9e-7    1.7e-7    1.7e-7    1.9e-7    2.8e-7
    chosen    7.4e-7    5.4e-7    2.2e-7    1.6e-7    2.3e-7    2.9e-7    2.6e-7
    ========  ========  ========  ========  ========  ========  ========  ========

    Where the profile is smooth the error falls as ``dz^4`` down to a floor of 2e-7 to 7e-7:
    pymsis computes in single precision, and its output carries white noise in altitude
    (about 1e-6 rms at one point, correlated across longitude but not across latitude: the
    64-latitude average brings it to 1e-7 to 3e-7 rms), which no table spacing removes.
    Below 130 km the short structure of the lower thermosphere (NRLMSIS 2's B-spline
    temperature profile, smeared over latitude by the geopotential) needs 0.25 km, and the
    error falls only about as ``dz^3``. The test ``tests/test_msis.py`` checks 1e-6.
    """
    import numpy as np

    bands = ((80.0, 130.0, 0.25), (130.0, 200.0, 0.625), (200.0, 300.0, 2.5), (300.0, 2000.0, 10.0))
    parts = [np.arange(lo, hi, step) for lo, hi, step in bands]
    # Every node is a multiple of 0.25 km, exact in the float32 that pymsis computes in.
    return np.concatenate(parts + [np.array([bands[-1][1]])])


def msis_global_mean(alt_km, f107, f107a, ap, day_of_year=None):
    """NRLMSIS 2.1 total mass density averaged over the globe, kg/m^3, at altitudes ``alt_km``.

    Why a global mean: the paper's atmosphere is a function of height alone, so the
    latitude, local time and season of each perigee pass are averaged out. A mean over the
    orbit's latitude band would depend on the inclination and on the line of apsides, which
    drift during a run, and would make the inclination a compile-time constant (one table per
    value, no gradient in ``orbit.i0_deg``); the diurnal bulge and the seasons move the density
    by +-20 % to 30 % about this mean, an uncertainty of the same order as NRLMSIS's own.

    The average is over area ([`MSIS_LATITUDES`][satdrag_jax.atmosphere.msis.MSIS_LATITUDES] Gauss-Legendre latitudes in ``sin``
    latitude) and local time ([`MSIS_LONGITUDES`][satdrag_jax.atmosphere.msis.MSIS_LONGITUDES] longitudes at 00 UT), on one day of the
    year, or over [`MSIS_ANNUAL_DAYS`][satdrag_jax.atmosphere.msis.MSIS_ANNUAL_DAYS] when ``day_of_year`` is ``None``. Altitudes are
    geodetic, as in NRLMSIS: the models read the profile at the height above the ellipsoid of
    each point of an orbit ([`Geodetic`][satdrag_jax.atmosphere.laws.Geodetic]).

    Args:
        alt_km: altitudes, km (1-D).
        f107: daily F10.7 of the previous day, sfu (1e-22 W m^-2 Hz^-1).
        f107a: 81-day mean F10.7 centred on the day, sfu.
        ap: daily geomagnetic Ap index (units of 2 nT).
        day_of_year: 1-366, or ``None`` for the annual mean.

    Returns:
        The mean density at each altitude, kg/m^3, shape ``(len(alt_km),)`` (NumPy float64).

    Raises:
        ImportError: if the package ``pymsis`` is not installed.
    """
    import numpy as np

    pymsis = pymsis_module()
    alt = np.atleast_1d(np.asarray(alt_km, dtype=np.float64))
    x, w = np.polynomial.legendre.leggauss(MSIS_LATITUDES)
    lat = np.degrees(np.arcsin(x))
    lon = np.arange(MSIS_LONGITUDES) * (360.0 / MSIS_LONGITUDES)
    days = MSIS_ANNUAL_DAYS if day_of_year is None else (int(day_of_year),)
    total = np.zeros(alt.size)
    for day in days:
        date = np.datetime64("2001-01-01T00:00") + np.timedelta64(day - 1, "D")  # not a leap year
        out = pymsis.calculate(date, lon, lat, alt, f107, f107a, [[ap] * 7], version=2.1)
        rho = out[0, :, :, :, pymsis.Variable.MASS_DENSITY].astype(np.float64)  # (lon, lat, alt)
        total += np.einsum("ijk,j->k", rho, 0.5 * w) / lon.size
    return total / len(days)


@functools.lru_cache(maxsize=32)
def msis_table(f107: float, f107a: float, ap: float, day_of_year: int | None = None) -> LogDensityTable:
    """The global-mean NRLMSIS 2.1 profile of [`msis_global_mean`][satdrag_jax.atmosphere.msis.msis_global_mean] at [`msis_node_altitudes`][satdrag_jax.atmosphere.msis.msis_node_altitudes].

    Computed once per activity: about 0.25 s of pymsis per day averaged, then kept in memory and
    on disk ([`msis_cache_dir`][satdrag_jax.atmosphere.msis.msis_cache_dir]).

    Args:
        f107, f107a, ap, day_of_year: as for [`msis_global_mean`][satdrag_jax.atmosphere.msis.msis_global_mean] (sfu, sfu, Ap, 1-366 or
            ``None``).

    Returns:
        A [`LogDensityTable`][satdrag_jax.atmosphere.laws.LogDensityTable]: altitudes in km, ``ln rho`` with ``rho`` in kg/m^3.

    Raises:
        ImportError: if the package ``pymsis`` is not installed.
        ValueError: if the tabulated profile is not strictly decreasing
            ([`log_spline_table`][satdrag_jax.atmosphere.laws.log_spline_table]).
    """
    import numpy as np

    alt = msis_node_altitudes()
    doy = None if day_of_year is None else int(day_of_year)
    inputs = {"alt_km": array_key(alt), "f107": float(f107), "f107a": float(f107a),
              "ap": float(ap), "day_of_year": doy, "latitudes": MSIS_LATITUDES,
              "longitudes": MSIS_LONGITUDES, "annual_days": list(MSIS_ANNUAL_DAYS)}
    rho = disk_cached("profile", inputs,
                       lambda: msis_global_mean(alt, f107, f107a, ap, day_of_year))
    return log_spline_table(alt, np.log(rho))


MSIS_FLUX_NODES_PER_DOUBLING = 4
"""Nodes of the activity grid per doubling of the 81-day mean flux F10.7a: the grid is
uniform in ``ln F10.7a``, on the lattice ``MSIS_FLUX_REFERENCE * 2**(k / 4)`` (so tables are
shared between runs). Convergence study (clamped cubic spline in ``ln F`` at every altitude
node, against the same global mean at F = 62.5-247.5 sfu by 5 sfu, 16 latitudes, max relative
error of rho): 4 per doubling 1.1e-4 below 400 km, 7.9e-4 at 400-2000 km; 6 per doubling
4.3e-5 and 3.5e-4; 8 per doubling 1.5e-5 and 1.0e-4 (uniform in F10.7a itself, 11 sfu apart,
1.4e-4 overall, mostly at low flux: ln rho is far more curved in F there than in ln F). 4 is
far inside the +-20-30 % by which the global mean misses any one perigee pass, and each
node costs a pymsis table (about 2.7 s).
"""


MSIS_FLUX_REFERENCE = 100.0


def msis_flux_nodes(f_min: float, f_max: float) -> tuple[float, ...]:
    """The lattice fluxes (sfu) whose span covers ``[f_min, f_max]``, at least 4 of them."""
    import math

    du = math.log(2.0) / MSIS_FLUX_NODES_PER_DOUBLING
    lo = math.floor(math.log(f_min / MSIS_FLUX_REFERENCE) / du + 1e-9)
    hi = math.ceil(math.log(f_max / MSIS_FLUX_REFERENCE) / du - 1e-9)
    while hi - lo < 3:  # the clamped spline's end slopes need four nodes
        lo, hi = lo - 1, hi + (hi - lo < 2)
    return tuple(float(MSIS_FLUX_REFERENCE * 2.0 ** (k / MSIS_FLUX_NODES_PER_DOUBLING))
                 for k in range(lo, hi + 1))
