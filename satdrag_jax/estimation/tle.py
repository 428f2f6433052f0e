"""Two-line element sets (TLE): one satellite's history, or the sets of many in one file.

Each set is checked before ``sgp4`` reads it (``sgp4``'s own parser accepts short lines and
garbled fields silently), then taken as ``sgp4`` defines its mean elements
([`read_tle`][satdrag_jax.estimation.tle.read_tle]). [`read_tle_objects`][satdrag_jax.estimation.tle.read_tle_objects] reads a file that holds several
satellites (CelesTrak's three-line form, a catalogue) into one history each.
"""

from __future__ import annotations

import math
import re
import warnings
from decimal import Decimal
from pathlib import Path
from typing import NamedTuple

import numpy as np
from sgp4.api import SGP4_ERRORS, WGS72, Satrec

from .observations import US_PER_DAY, ObservationError, Observations, assemble, clip_text, read_text

TLE_LINE_LENGTH = 69
"""Length of a TLE data line: 68 characters and the checksum digit."""
TLE_SUFFIXES = (".tle", ".txt")
"""File name endings read as TLE files by [`load_observations`][satdrag_jax.estimation.histories.load_observations]."""


class TleSet(NamedTuple):
    """One element set as read: its catalogue number, the name line before it (or ""), the
    line number of its line 1, its epoch, mean eccentricity, Brouwer semi-major axis (km),
    inclination and argument of perigee (deg)."""

    catalogue: str
    name: str
    line: int
    epoch: np.datetime64
    e: float
    a_km: float
    i_deg: float = math.nan
    argp_deg: float = math.nan


def tle_sets(path: str | Path, *, checksum: str = "error", problems: list | None = None):
    """The element sets of a TLE file, checked and read (see [`read_tle`][satdrag_jax.estimation.tle.read_tle]), in file order.

    Args:
        path: the file.
        checksum: ``"error"`` or ``"warn"`` (see [`read_tle`][satdrag_jax.estimation.tle.read_tle]).
        problems: where given, a set that fails a check is left out and
            ``(catalogue or None, message)`` appended to it (the catalogue where its line
            names one), and reading goes on; otherwise the first failure raises.

    Returns:
        A list of [`TleSet`][satdrag_jax.estimation.tle.TleSet].

    Raises:
        ObservationError: the file is missing or not text, or (without ``problems``) a set is
            malformed; the message names the line.
    """
    if checksum not in ("error", "warn"):
        raise ValueError(f"checksum = {checksum!r}: must be 'error' or 'warn'")
    path = Path(path)
    lines = [(n, s.rstrip()) for n, s in enumerate(read_text(path).splitlines(), 1)]
    lines = [(n, s) for n, s in lines if s]
    out: list[TleSet] = []
    name = ""
    i = 0
    while i < len(lines):
        n, s = lines[i]
        try:
            if not s.startswith("1 "):
                if s.startswith("2 "):
                    raise ObservationError(f"{path}:{n}: line 2 of an element set without line 1")
                if len(s) >= 60 and s[0].isdigit():  # names are short: a garbled data line
                    raise ObservationError(
                        f"{path}:{n}: a TLE data line must start with '1 ' or '2 ', got {s[:2]!r}"
                    )
                nxt = lines[i + 1] if i + 1 < len(lines) else None
                if nxt is None or not nxt[1].startswith("1 "):
                    where = f"{path}:{nxt[0]}" if nxt else f"{path}:{n}"
                    got = f"got {clip_text(nxt[1])!r}" if nxt else "the file ends"
                    raise ObservationError(
                        f"{where}: expected line 1 of an element set (starting '1 ') after the "
                        f"name line {clip_text(s)!r}, {got}"
                    )
                name = s.removeprefix("0 ").strip()
                i += 1
                continue
            out.append(_one_set(path, lines, i, name, checksum))
        except ObservationError as exc:
            if problems is None:
                raise
            cat = _catalogue(s[2:7]) if s.startswith(("1 ", "2 ")) and len(s) > 7 else None
            problems.append((cat, str(exc)))
            pair = s.startswith("1 ") and i + 1 < len(lines) and lines[i + 1][1].startswith("2 ")
            i += 2 if pair else 1  # on after the set, or after the one stray line
            continue
        i += 2
    return out


def _one_set(path: Path, lines, i: int, name: str, checksum: str) -> TleSet:
    """The set whose line 1 is ``lines[i]``, checked and read."""
    n, s = lines[i]
    if i + 1 >= len(lines):
        raise ObservationError(f"{path}:{n}: the file ends after line 1: line 2 is missing")
    n2, s2 = lines[i + 1]
    if not s2.startswith("2 "):
        raise ObservationError(
            f"{path}:{n2}: expected line 2 of the element set begun at line {n} "
            f"(starting '2 '), got {clip_text(s2)!r}"
        )
    _check_tle_line(path, n, s, 1, checksum)
    _check_tle_line(path, n2, s2, 2, checksum)
    cat1, cat2 = _catalogue(s[2:7]), _catalogue(s2[2:7])
    if cat1 != cat2:
        raise ObservationError(
            f"{path}:{n2}: catalogue number {s2[2:7].strip()!r} differs from line 1's "
            f"{s[2:7].strip()!r} (line {n})"
        )
    sat = Satrec.twoline2rv(s, s2, WGS72)
    if sat.error:
        raise ObservationError(
            f"{path}:{n2}: sgp4 rejects the set: {SGP4_ERRORS.get(sat.error, sat.error)}"
        )
    if not (0.0 <= sat.ecco < 1.0):
        raise ObservationError(f"{path}:{n2}: eccentricity {sat.ecco} is outside [0, 1)")
    if not (sat.a > 0.0 and math.isfinite(sat.a)):
        raise ObservationError(f"{path}:{n2}: mean motion gives semi-major axis {sat.a}")
    return TleSet(cat1, name, n, _tle_epoch(s[18:32]), sat.ecco, sat.a * sat.radiusearthkm,
                  math.degrees(sat.inclo), math.degrees(sat.argpo))


def history_of(path: Path, sets: list[TleSet]) -> Observations:
    """One satellite's [`Observations`][satdrag_jax.estimation.observations.Observations] from its sets (all of one catalogue number)."""
    cat = sets[0].catalogue
    name = next((s.name for s in sets if s.name), "")
    label = f"TLE {path.name}: catalogue {cat}" + (f" ({name})" if name else "")
    return assemble(np.array([s.epoch for s in sets], dtype="datetime64[us]"), None,
                    np.array([s.e for s in sets]), None, np.array([s.a_km for s in sets]), None,
                    label, lambda k: f"{path}:{sets[k].line}: set {k + 1}", cat, name,
                    np.array([s.i_deg for s in sets]), np.array([s.argp_deg for s in sets]))


def read_tle_objects(path: str | Path, *, checksum: str = "error") -> list[Observations]:
    """The history of each satellite in a TLE file (a catalogue: CelesTrak's three-line form,
    or any file of several satellites' sets), in the order each first appears.

    Raises:
        ObservationError: as [`read_tle`][satdrag_jax.estimation.tle.read_tle].
    """
    path = Path(path)
    groups: dict[str, list[TleSet]] = {}
    for s in tle_sets(path, checksum=checksum):
        groups.setdefault(s.catalogue, []).append(s)
    if not groups:
        raise ObservationError(f"{path}: no element sets")
    return [history_of(path, sets) for sets in groups.values()]


def read_tle(path: str | Path, *, checksum: str = "error") -> Observations:
    """Read a history of two-line element sets of one satellite.

    Each set is two 69-column lines (``1 ...`` and ``2 ...``), optionally after a name line
    (the three-line form; any line that starts with neither ``1 `` nor ``2 ``). Blank lines
    are skipped. Lines may carry explicit ``+`` signs and a space-padded catalogue number
    (``1  6073U``): both are valid TLE forms. The sets need not be in time order.

    Each pair is checked before ``sgp4`` sees it, because ``sgp4``'s parser accepts short
    lines and garbled fields silently: the line numbers in columns 1, the length (69), the
    blank separator columns, every numeric field, the checksum (column 69: the sum of the
    digits of columns 1-68, each ``-`` counting 1, modulo 10), equal catalogue numbers on
    both lines and across the file, and ``sgp4`` initialisation without error.

    The elements are then taken as ``sgp4`` defines them (WGS72 constants, as SGP4 uses):

    - ``e`` is the mean eccentricity ``ecco``;
    - ``a_km`` is ``sat.a * sat.radiusearthkm``: ``sgp4`` converts the TLE's Kozai mean
      motion to the Brouwer mean motion ``no_unkozai`` (removing the J2 part) and takes
      ``a = (xke / no_unkozai)**(2/3)`` Earth radii, Kepler's third law with the WGS72
      ``mu``;
    - ``hp_km``/``ha_km`` are ``a_km (1 -/+ e) - R_E_KM``, from the library's
      ``R_E_KM`` = 6378.137 km (``sgp4``'s own ``altp``/``alta`` use WGS72's 6378.135 km;
      the 2 m difference is far below the TLEs' accuracy).

    These are mean (averaged) elements, the quantities the averaged model evolves.

    Args:
        path: the TLE file.
        checksum: what a wrong checksum does: ``"error"`` (the default) raises
            [`ObservationError`][satdrag_jax.estimation.observations.ObservationError]; ``"warn"`` issues a ``UserWarning`` naming the line
            and keeps the set. A wrong checksum means some digit of the line is corrupt, and
            which one cannot be told, so by default the file is refused rather than fitted.

    Returns:
        The sets as [`Observations`][satdrag_jax.estimation.observations.Observations] (sorted, duplicate epochs removed: see there).

    Raises:
        ObservationError: the file is missing or malformed; the message names the line.
        ValueError: for a ``checksum`` other than ``"error"`` or ``"warn"``.
    """
    path = Path(path)
    sets = tle_sets(path, checksum=checksum)
    if not sets:
        raise ObservationError(f"{path}: no element sets")
    other = next((s for s in sets if s.catalogue != sets[0].catalogue), None)
    if other is not None:
        raise ObservationError(
            f"{path}:{other.line}: catalogue number {other.catalogue!r} differs from the "
            f"file's first set ({sets[0].catalogue}): a history holds one satellite (a file "
            "of several: read_tle_objects, or read_histories)"
        )
    return history_of(path, sets)


_FLOAT = r"[ +-]*(\d+\.?\d*|\.\d+)"
_EXP = r"[ +-]\d{5}[ +-]\d"  # assumed leading decimal point and power of ten: +15357-5
_TLE_FIELDS = {
    1: (
        ("epoch year", slice(18, 20), r"\d\d"),
        ("epoch day", slice(20, 32), r"[ \d]{2}\d\.\d+"),
        ("first derivative of mean motion", slice(33, 43), _FLOAT),
        ("second derivative of mean motion", slice(44, 52), _EXP),
        ("BSTAR drag term", slice(53, 61), _EXP),
        ("ephemeris type", slice(62, 63), r"[ \d]"),
        ("element set number", slice(64, 68), r" *\d*"),
    ),
    2: (
        ("inclination", slice(8, 16), _FLOAT),
        ("right ascension of the node", slice(17, 25), _FLOAT),
        ("eccentricity", slice(26, 33), r" *\d+"),
        ("argument of perigee", slice(34, 42), _FLOAT),
        ("mean anomaly", slice(43, 51), _FLOAT),
        ("mean motion", slice(52, 63), _FLOAT),
        ("revolution number", slice(63, 68), r" *\d*"),
    ),
}
# 0-based columns that are blank in every TLE line of that number.
_TLE_BLANKS = {1: (1, 8, 17, 32, 43, 52, 61, 63), 2: (1, 7, 16, 25, 33, 42, 51)}


def _check_tle_line(path: Path, n: int, s: str, number: int, checksum: str) -> None:
    """Validate one TLE data line (format, fields, checksum) or raise ObservationError."""
    where = f"{path}:{n}: line {number}"
    if len(s) != TLE_LINE_LENGTH:
        what = "truncated" if len(s) < TLE_LINE_LENGTH else "too long"
        raise ObservationError(
            f"{where} is {what}: {len(s)} characters, a TLE line has {TLE_LINE_LENGTH}"
        )
    for c, ch in enumerate(s):
        if not (ch.isascii() and ch.isprintable()):  # sgp4 would choke on a NUL
            raise ObservationError(f"{where}: column {c + 1} holds {ch!r}, not a printable "
                                   "ASCII character")
    for c in _TLE_BLANKS[number]:
        if s[c] != " ":
            raise ObservationError(f"{where}: column {c + 1} must be blank, got {s[c]!r}")
    cat = s[2:7]
    if not re.fullmatch(r" *\d+|[A-HJ-NP-Z]\d{4}", cat):
        raise ObservationError(f"{where}: catalogue number (columns 3-7) {cat!r} is not valid")
    for field, sl, pattern in _TLE_FIELDS[number]:
        text = s[sl]
        if not re.fullmatch(pattern, text):
            raise ObservationError(
                f"{where}: {field} (columns {sl.start + 1}-{sl.stop}) {text!r} is not a number "
                "in TLE format"
            )
    if number == 1:
        day = float(s[20:32])
        if not 1.0 <= day < 367.0:
            raise ObservationError(f"{where}: epoch day {s[20:32]!r} is outside 1 to 366")
    else:
        inclination = float(s[8:16])
        if not 0.0 <= inclination <= 180.0:
            raise ObservationError(f"{where}: inclination {s[8:16]!r} is outside 0 to 180 deg")
        if not float(s[52:63]) > 0.0:
            raise ObservationError(f"{where}: mean motion {s[52:63]!r} must be positive")
    if not s[68].isdigit():
        raise ObservationError(f"{where}: checksum (column 69) {s[68]!r} is not a digit")
    expected = sum(int(c) if c.isdigit() else c == "-" for c in s[:68]) % 10
    if int(s[68]) != expected:
        msg = f"{where}: checksum is {s[68]}, the line's digits give {expected}"
        if checksum == "error":
            raise ObservationError(msg)
        warnings.warn(msg + " (kept)", UserWarning, stacklevel=3)


def _catalogue(field: str) -> str:
    """Normalised catalogue number: '06073' and ' 6073' are the same satellite."""
    field = field.strip()
    return str(int(field)) if field.isdigit() else field


def _tle_epoch(field: str) -> np.datetime64:
    """TLE epoch field 'YYDDD.DDDDDDDD' to datetime64[us] (years 57-99 are 19xx, as sgp4)."""
    yy = int(field[:2])
    year = 1900 + yy if yy >= 57 else 2000 + yy
    us = round((Decimal(field[2:]) - 1) * US_PER_DAY)  # exact: Decimal, day 1.0 = 1 Jan 0h
    return np.datetime64(f"{year:04d}-01-01", "us") + np.timedelta64(int(us), "us")
