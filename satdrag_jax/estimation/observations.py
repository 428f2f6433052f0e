"""Observed orbital decay as eccentricity and perigee height against time: the type, and CSV.

The fit ([`satdrag_jax.estimation.decay`][satdrag_jax.estimation.decay]) compares a model's eccentricity ``e`` and perigee altitude
``hp_km`` with observations of them against time, held as [`Observations`][satdrag_jax.estimation.observations.Observations], one row per
epoch. This module reads the library's CSV form ([`read_csv`][satdrag_jax.estimation.observations.read_csv]: a header and one row per
observation, with a time column, ``e`` and ``hp_km``); TLE histories are read by
[`satdrag_jax.estimation.tle`][satdrag_jax.estimation.tle], OMM by [`satdrag_jax.estimation.omm`][satdrag_jax.estimation.omm], and
[`satdrag_jax.estimation.histories`][satdrag_jax.estimation.histories] reads any of them, one object's file or many objects'.

Altitudes are measured from the equatorial radius ``R_E_KM`` = 6378.137 km, as everywhere
in the library: ``hp_km = a_km (1 - e) - R_E_KM``, ``ha_km = a_km (1 + e) - R_E_KM``.

Every problem with a file raises [`ObservationError`][satdrag_jax.estimation.observations.ObservationError], a ``ValueError`` whose one-line
message starts ``PATH:LINE:`` and says what is wrong. This is host-side input handling: it
uses NumPy, never JAX, and is never imported by the numerics.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import re
import warnings
from collections.abc import Callable, Mapping
from decimal import Decimal
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..constants import R_E_KM

__all__ = [
    "ObservationError",
    "ObservationWarning",
    "Observations",
    "read_csv",
    "write_csv",
]

CSV_SUFFIXES = (".csv",)
"""File name endings read as CSV files (or as OMM, by their header) by
[`load_observations`][satdrag_jax.estimation.histories.load_observations]."""
CSV_TIME_COLUMNS = ("epoch", "date", "time")
"""Names accepted for the absolute time column of a CSV file (ISO 8601, UTC)."""
CSV_CONSISTENCY_KM = 1.0
"""Largest disagreement (km) allowed between a CSV's ``a_km``/``ha_km`` and the values derived
from its ``e`` and ``hp_km``. Printed mean elements are rounded to far better than this;
what it catches is a column in the wrong unit (m) or the wrong origin (radius, not altitude:
6378 km off).
"""

US_PER_DAY = 86_400_000_000
"""Microseconds in a day (the epochs' unit)."""


class ObservationError(ValueError):
    """Invalid observation file; the message names the file, the line and what is wrong."""


class ObservationWarning(UserWarning):
    """Something in an observation file that the readers resolve by a stated rule (a repeated
    epoch with other elements), said so that it does not pass unseen."""


ANGLE_COLUMNS = ("i_deg", "argp_deg")
"""The optional orientation columns of [`Observations`][satdrag_jax.estimation.observations.Observations] (deg)."""


class Observations(NamedTuple):
    """Observed mean elements against time, sorted by epoch, one row per distinct epoch.

    The readers sort the rows by epoch (a stable sort) and, where several rows share an
    epoch (to the microsecond), keep the last of them in file order: a TLE history that
    repeats an epoch carries a republished or corrected set, and the later one supersedes.
    Where the rows of one epoch differ in their elements (``e`` or ``a_km``), an
    [`ObservationWarning`][satdrag_jax.estimation.observations.ObservationWarning] names them
    and the one kept.

    Attributes:
        epoch: UTC epochs, ``numpy.datetime64[us]``; all ``NaT`` when the source gave only
            relative times (a CSV with a ``t_days`` column and no absolute time).
        t_days: days since the first epoch (float64; ``t_days[0] == 0``).
        e: mean eccentricity, in [0, 1).
        a_km: mean semi-major axis, km.
        hp_km: perigee altitude above ``R_E_KM``, km: ``a_km (1 - e) - R_E_KM``.
        ha_km: apogee altitude above ``R_E_KM``, km: ``a_km (1 + e) - R_E_KM``.
        source: where the rows came from (file kind, name, satellite), for reports.
        catalogue: the satellite's catalogue (NORAD) number where the file gives it, else "".
        name: its name where the file gives one (a TLE's name line, OMM's ``OBJECT_NAME``).
        i_deg, argp_deg: mean inclination and argument of perigee, deg, where the source
            gives them (TLE, OMM; optional CSV columns), else ``None``: NRLMSIS's heights are
            geodetic, so the latitudes an orbit passes through move its density.
    """

    epoch: np.ndarray
    t_days: np.ndarray
    e: np.ndarray
    a_km: np.ndarray
    hp_km: np.ndarray
    ha_km: np.ndarray
    source: str
    catalogue: str = ""
    name: str = ""
    i_deg: np.ndarray | None = None
    argp_deg: np.ndarray | None = None

    @property
    def has_epochs(self) -> bool:
        """Whether the rows carry absolute UTC epochs (not only relative ``t_days``)."""
        return not bool(np.isnat(self.epoch).any())

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable form: lists of floats, epochs as ISO 8601 UTC strings.

        Epochs are written ``YYYY-MM-DDTHH:MM:SS.ffffffZ`` (``None`` where there is none).
        ``from_dict`` reads this back exactly.
        """
        return {
            "epoch": [_iso(t) for t in self.epoch],
            "t_days": self.t_days.tolist(),
            "e": self.e.tolist(),
            "a_km": self.a_km.tolist(),
            "hp_km": self.hp_km.tolist(),
            "ha_km": self.ha_km.tolist(),
            **{k: getattr(self, k).tolist() for k in ANGLE_COLUMNS if getattr(self, k) is not None},
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Observations:
        """Build from a mapping of columns, validated as [`read_csv`][satdrag_jax.estimation.observations.read_csv] validates a file.

        Needs ``e``, ``hp_km`` and either ``epoch`` (ISO 8601 strings or ``datetime64``) or
        ``t_days``; ``a_km`` and ``ha_km`` are derived where missing, and ``t_days`` is
        recomputed from ``epoch`` where both are given. Sorts and removes duplicate epochs
        as the readers do. Units as in [`Observations`][satdrag_jax.estimation.observations.Observations] (``t_days`` days, ``*_km`` km).

        Raises:
            ObservationError: a missing column, columns of different lengths, an unreadable
                epoch or a value out of range.
        """
        source = str(data.get("source", "dict"))
        missing = [k for k in ("e", "hp_km") if k not in data]
        if "epoch" not in data and "t_days" not in data:
            missing.append("epoch or t_days")
        if missing:
            raise ObservationError(f"{source}: missing {', '.join(missing)}")
        e = _float_column(data["e"], source, "e")
        n = e.shape[0]

        def col(key: str) -> np.ndarray | None:
            if data.get(key) is None:
                return None
            values = _float_column(data[key], source, key)
            if values.shape[0] != n:
                raise ObservationError(f"{source}: {key} has {values.shape[0]} rows, e has {n}")
            return values

        epoch = None
        if data.get("epoch") is not None:
            raw = list(data["epoch"])
            if len(raw) != n:
                raise ObservationError(f"{source}: epoch has {len(raw)} rows, e has {n}")
            if all(v is None for v in raw):
                epoch = None
            else:
                epoch = np.empty(n, dtype="datetime64[us]")
                for i, v in enumerate(raw):
                    where = f"{source}: row {i}"
                    epoch[i] = parse_iso(v, where) if isinstance(v, str) else _to_us(v, where)
        t_days = col("t_days")
        if epoch is None and t_days is None:
            raise ObservationError(f"{source}: missing epoch or t_days")
        return assemble(epoch, t_days, e, col("hp_km"), col("a_km"), col("ha_km"), source,
                         lambda i: f"{source}: row {i}", i_deg=col("i_deg"),
                         argp_deg=col("argp_deg"))


# --------------------------------------------------------------------------- CSV files


def read_csv(path: str | Path) -> Observations:
    """Read observations from a CSV file with a header line.

    Columns (names case-insensitive, in any order; others are ignored):

    - time: ``epoch``, ``date`` or ``time`` (one of them), ISO 8601 in UTC, for example
      ``2002-08-01T02:52:32.771Z``, ``2002-08-01 02:52:32`` or ``2002-08-01``; an explicit
      offset (``+03:00``) is converted to UTC, no offset means UTC. Or, instead, ``t_days``:
      days from any origin, shifted so the first observation is at 0 (``epoch`` is then
      ``NaT``). Where both are given, ``t_days`` is recomputed from the absolute time;
    - ``e``: mean eccentricity, in [0, 1);
    - ``hp_km``: perigee altitude above ``R_E_KM``, km;
    - optional ``a_km`` and ``ha_km``: derived where missing (``a_km = (R_E_KM + hp_km) /
      (1 - e)``); where given, they must agree with ``e`` and ``hp_km`` to within
      [`CSV_CONSISTENCY_KM`][satdrag_jax.estimation.observations.CSV_CONSISTENCY_KM], and are kept as given;
    - optional ``i_deg`` and ``argp_deg``: mean inclination and argument of perigee, deg
      (without them an NRLMSIS model reads the orbit as equatorial).

    Blank lines and lines starting with ``#`` are skipped.

    Args:
        path: the CSV file.

    Returns:
        The rows as [`Observations`][satdrag_jax.estimation.observations.Observations] (sorted, duplicate epochs removed: see there).

    Raises:
        ObservationError: the file is missing or malformed; the message names the line.
    """
    path = Path(path)
    rows = [
        (n, s)
        for n, s in enumerate(read_text(path).splitlines(), 1)
        if s.strip() and not s.lstrip().startswith("#")
    ]
    if not rows:
        raise ObservationError(f"{path}: empty: no header line")
    n_head, head = rows[0]
    names = [c.strip().lower() for c in _split_csv(head, path, n_head)]
    where_head = f"{path}:{n_head}: header"
    for c in set(names):
        if names.count(c) > 1:
            raise ObservationError(f"{where_head}: column {c!r} appears {names.count(c)} times")
    times = [c for c in CSV_TIME_COLUMNS if c in names]
    if len(times) > 1:
        raise ObservationError(f"{where_head}: two time columns {times}: give one")
    missing = [c for c in ("e", "hp_km") if c not in names]
    if not times and "t_days" not in names:
        missing.insert(0, "a time column (" + "/".join(CSV_TIME_COLUMNS) + " or t_days)")
    if missing:
        raise ObservationError(
            f"{where_head}: missing {', '.join(missing)} (columns found: {', '.join(names)})"
        )
    time_col = times[0] if times else None
    float_cols = ["e", "hp_km"] + [c for c in ("a_km", "ha_km", "t_days", *ANGLE_COLUMNS)
                                   if c in names]
    if time_col:
        float_cols = [c for c in float_cols if c != "t_days"]
    index = {c: names.index(c) for c in names}
    values: dict[str, list[float]] = {c: [] for c in float_cols}
    epochs: list[np.datetime64] = []
    line_of: list[int] = []
    for n, s in rows[1:]:
        fields = _split_csv(s, path, n)
        if len(fields) != len(names):
            raise ObservationError(
                f"{path}:{n}: {len(fields)} fields, the header has {len(names)} ({head.strip()})"
            )
        for c in float_cols:
            text = fields[index[c]].strip()
            try:
                v = float(text)
            except ValueError:
                raise ObservationError(f"{path}:{n}: {c} = {text!r} is not a number") from None
            if not math.isfinite(v):
                raise ObservationError(f"{path}:{n}: {c} = {text!r} is not finite")
            values[c].append(v)
        if time_col:
            epochs.append(parse_iso(fields[index[time_col]].strip(), f"{path}:{n}: {time_col}"))
        line_of.append(n)
    if not line_of:
        raise ObservationError(f"{path}: no observations after the header (line {n_head})")

    def col(c: str) -> np.ndarray | None:
        return np.array(values[c]) if c in values else None

    return assemble(np.array(epochs, dtype="datetime64[us]") if time_col else None,
                     col("t_days"), col("e"), col("hp_km"), col("a_km"), col("ha_km"),
                     f"CSV {path.name}", lambda i: f"{path}:{line_of[i]}",
                     i_deg=col("i_deg"), argp_deg=col("argp_deg"))


def write_csv(obs: Observations, path: str | Path) -> None:
    """Write observations as a CSV that [`read_csv`][satdrag_jax.estimation.observations.read_csv] reads back to the same values.

    Columns ``epoch`` (ISO 8601 UTC; omitted when there are no absolute epochs), ``t_days``
    (days), ``e``, ``a_km``, ``hp_km``, ``ha_km`` (km), ``i_deg``, ``argp_deg`` (deg) where
    known; floats at full precision (``repr``).

    Args:
        obs: the observations.
        path: the CSV file to write (overwritten).
    """
    cols = ["t_days", "e", "a_km", "hp_km", "ha_km"] + [
        c for c in ANGLE_COLUMNS if getattr(obs, c) is not None]
    with_epoch = obs.has_epochs
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow((["epoch"] if with_epoch else []) + cols)
        for i in range(obs.t_days.shape[0]):
            row = [repr(float(getattr(obs, c)[i])) for c in cols]
            w.writerow(([_iso(obs.epoch[i])] if with_epoch else []) + row)


def _split_csv(line: str, path: Path, n: int) -> list[str]:
    try:
        return next(csv.reader([line], strict=True))
    except csv.Error as exc:
        raise ObservationError(f"{path}:{n}: not a CSV line: {exc}") from None


_ISO = re.compile(
    r"(\d{4})-(\d{2})-(\d{2})"
    r"(?:[T ](\d{2}):(\d{2})(?::(\d{2})(\.\d+)?)?)?"
    r"\s*(Z|[+-]\d{2}:?\d{2})?",
    re.IGNORECASE,
)


def parse_iso(text: str, where: str) -> np.datetime64:
    """ISO 8601 date or date-time (UTC unless an offset is given) to datetime64[us]."""
    m = _ISO.fullmatch(text.strip())
    if not m:
        raise ObservationError(
            f"{where} = {text!r} is not an ISO 8601 date (YYYY-MM-DD[THH:MM[:SS[.f]]][Z])"
        )
    y, mo, d, hh, mm, ss, frac, tz = m.groups()
    try:
        t = _dt.datetime(int(y), int(mo), int(d), int(hh or 0), int(mm or 0), int(ss or 0))
    except ValueError as exc:
        raise ObservationError(f"{where} = {text!r} is not a valid date: {exc}") from None
    us = round(Decimal(frac) * 1_000_000) if frac else 0
    if tz and tz.upper() != "Z":
        sign = 1 if tz[0] == "+" else -1
        digits = tz[1:].replace(":", "")
        us -= sign * (int(digits[:2]) * 60 + int(digits[2:])) * 60_000_000
    return np.datetime64(t.isoformat(), "us") + np.timedelta64(us, "us")


def _to_us(value: Any, where: str) -> np.datetime64:
    try:
        t = np.datetime64(value, "us")
    except (ValueError, TypeError):
        raise ObservationError(f"{where}: epoch {value!r} is not a date") from None
    if np.isnat(t):
        raise ObservationError(f"{where}: epoch is NaT")
    return t


# --------------------------------------------------------------------------- common


def read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ObservationError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ObservationError(f"{path}: is a directory, not a file") from None
    except UnicodeDecodeError as exc:
        raise ObservationError(f"{path}: not a text file (UTF-8): {exc.reason}") from None


def assemble(
    epoch: np.ndarray | None,
    t_days: np.ndarray | None,
    e: np.ndarray,
    hp_km: np.ndarray | None,
    a_km: np.ndarray | None,
    ha_km: np.ndarray | None,
    source: str,
    locate: Callable[[int], str],
    catalogue: str = "",
    name: str = "",
    i_deg: np.ndarray | None = None,
    argp_deg: np.ndarray | None = None,
) -> Observations:
    """Validate, complete (a, hp, ha from each other), sort by time and drop repeated epochs.

    Either ``hp_km`` or ``a_km`` must be given; ``locate(i)`` names row ``i`` in messages.
    """
    for i in np.flatnonzero(~((i_deg >= 0.0) & (i_deg <= 180.0))) if i_deg is not None else ():
        raise ObservationError(f"{locate(i)}: i_deg = {float(i_deg[i])!r} is outside 0 to 180")
    for i in np.flatnonzero(~((e >= 0.0) & (e < 1.0))):
        raise ObservationError(f"{locate(i)}: e = {float(e[i])!r} is outside [0, 1)")
    if hp_km is not None:
        for i in np.flatnonzero(~(hp_km > -R_E_KM)):
            raise ObservationError(
                f"{locate(i)}: hp_km = {float(hp_km[i])!r} is below the centre of the Earth"
            )
        with np.errstate(over="ignore"):  # an overflow is refused below
            derived_a = (R_E_KM + hp_km) / (1.0 - e)
        if a_km is None:
            a_km = derived_a
        else:
            _check_consistent("a_km", a_km, derived_a, locate)
    else:
        hp_km = a_km * (1.0 - e) - R_E_KM
    with np.errstate(over="ignore", invalid="ignore"):
        derived_ha = a_km * (1.0 + e) - R_E_KM
    if ha_km is None:
        ha_km = derived_ha
    else:
        _check_consistent("ha_km", ha_km, derived_ha, locate)
    for field, values in (("a_km", a_km), ("hp_km", hp_km), ("ha_km", ha_km)):
        for i in np.flatnonzero(~np.isfinite(values)):  # overflow of (R_E + hp) / (1 - e)
            raise ObservationError(
                f"{locate(i)}: {field} = {float(values[i])!r} (from e = {float(e[i])!r} and the "
                "given sizes) is not finite"
            )
    if epoch is not None:
        key = epoch.astype("datetime64[us]").astype(np.int64)
    else:
        key = t_days
    order = np.argsort(key, kind="stable")
    k = key[order]
    last = np.append(k[1:] != k[:-1], True)
    keep = order[last]  # the last row of each run of equal keys
    _warn_differing_repeats(order, last, e, a_km, locate)
    if epoch is not None:
        epoch = epoch.astype("datetime64[us]")[keep]
        t_days = (epoch - epoch[0]).astype(np.int64) / US_PER_DAY
    else:
        with np.errstate(over="ignore"):
            t_days = t_days[keep] - t_days[keep][0]
        if not np.all(np.isfinite(t_days)):
            raise ObservationError(f"{source}: t_days spans more than a float64 holds")
        epoch = np.full(keep.shape, np.datetime64("NaT"), dtype="datetime64[us]")
    return Observations(
        epoch=epoch,
        t_days=np.asarray(t_days, dtype=np.float64),
        e=np.asarray(e[keep], dtype=np.float64),
        a_km=np.asarray(a_km[keep], dtype=np.float64),
        hp_km=np.asarray(hp_km[keep], dtype=np.float64),
        ha_km=np.asarray(ha_km[keep], dtype=np.float64),
        source=source,
        catalogue=catalogue,
        name=name,
        i_deg=None if i_deg is None else np.asarray(i_deg[keep], dtype=np.float64),
        argp_deg=None if argp_deg is None else np.asarray(argp_deg[keep], dtype=np.float64),
    )


def _warn_differing_repeats(order, last, e, a_km, locate) -> None:
    """An ObservationWarning for each row dropped for a later one of its epoch with other
    elements (an identical repeat is a republication: nothing to say)."""
    ends = np.flatnonzero(last)  # the kept row of each run of equal epochs, in sorted order
    for i, j in zip(order[~last], order[ends[np.searchsorted(ends, np.flatnonzero(~last))]]):
        if e[i] != e[j] or a_km[i] != a_km[j]:
            warnings.warn(
                f"{locate(i)} and {locate(j)}: the same epoch, other elements (e {e[i]:.7f} and "
                f"{e[j]:.7f}, a {a_km[i]:.3f} and {a_km[j]:.3f} km): the later in the file, "
                f"{locate(j)}, is kept", ObservationWarning, stacklevel=4)


def _check_consistent(name, given, derived, locate) -> None:
    for i in np.flatnonzero(~(np.abs(given - derived) <= CSV_CONSISTENCY_KM)):
        raise ObservationError(
            f"{locate(i)}: {name} = {float(given[i])!r} disagrees with e and hp_km, which give "
            f"{derived[i]:.3f} (tolerance {CSV_CONSISTENCY_KM:g} km)"
        )


def _float_column(values: Any, source: str, key: str) -> np.ndarray:
    try:
        out = np.asarray(values, dtype=np.float64).reshape(-1)
    except (ValueError, TypeError):
        raise ObservationError(f"{source}: {key} is not a column of numbers") from None
    for i in np.flatnonzero(~np.isfinite(out)):
        raise ObservationError(f"{source}: row {i}: {key} = {float(out[i])!r} is not finite")
    return out


def _iso(t: np.datetime64) -> str | None:
    return None if np.isnat(t) else f"{np.datetime_as_string(t, unit='us')}Z"


def clip_text(s: str, n: int = 40) -> str:
    return s if len(s) <= n else s[: n - 3] + "..."
