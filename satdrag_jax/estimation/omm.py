"""OMM (CCSDS Orbit Mean-Elements Message) records, as catalogues export them: CSV, XML or
JSON, one satellite's history or many satellites' records in one file."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from sgp4.api import SGP4_ERRORS, Satrec

from .observations import ObservationError, Observations, assemble, parse_iso, read_text

OMM_SUFFIXES = (".xml", ".json")
"""Extensions of an OMM file; an OMM CSV (``.csv``) is told from the library's own by its header."""

OMM_FIELDS = ("EPOCH", "MEAN_MOTION", "ECCENTRICITY")
"""Header fields that mark a CSV file as OMM (CCSDS Orbit Mean-Elements Message)."""

_OMM_DEFAULTS = {"CLASSIFICATION_TYPE": "U", "OBJECT_ID": "", "EPHEMERIS_TYPE": "0",
                 "ELEMENT_SET_NO": "999", "REV_AT_EPOCH": "0", "BSTAR": "0",
                 "MEAN_MOTION_DOT": "0", "MEAN_MOTION_DDOT": "0", "INCLINATION": "0",
                 "RA_OF_ASC_NODE": "0", "ARG_OF_PERICENTER": "0", "MEAN_ANOMALY": "0"}


def _omm_records(path: Path) -> list[dict]:
    import json
    import xml.etree.ElementTree as ET

    suffix = path.suffix.lower()
    text = read_text(path)
    if suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ObservationError(f"{path}:{exc.lineno}: not JSON: {exc.msg}") from None
        except RecursionError:  # arrays or objects nested thousands deep
            raise ObservationError(f"{path}: not OMM JSON: nested deeper than the parser "
                                   "follows (OMM records are objects in a list)") from None
        records = data if isinstance(data, list) else [data]
        if not all(isinstance(r, dict) for r in records):
            raise ObservationError(f"{path}: an OMM JSON file holds an object or a list of objects")
        return [{k.upper(): (None if v is None else str(v)) for k, v in r.items()} for r in records]
    if suffix == ".xml":
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ObservationError(f"{path}: not XML: {exc}") from None
        out = []
        for el in root.iter():  # namespaced or not: compare local names
            if el.tag.rsplit("}", 1)[-1] == "segment":
                out.append({f.tag.rsplit("}", 1)[-1]: (f.text or "").strip()
                            for f in el.iter() if len(f) == 0})
        return out
    return [{k.strip().upper(): v for k, v in row.items() if k}
            for row in csv.DictReader(text.splitlines())]


def _omm_epoch(text: str) -> str:
    """An OMM epoch as sgp4.omm parses it: no ``Z``, fractional seconds present."""
    s = text.strip().removesuffix("Z").removesuffix("z")
    return s if "." in s else s + ".000000"


def _omm_rows(path: Path, problems: list | None = None) -> list[tuple]:
    """Each record of an OMM file read: ``(catalogue, name, k, epoch, e, a_km, i_deg,
    argp_deg)``, ``k`` its
    number (1-based). With ``problems`` a bad record is left out and ``(catalogue or None,
    message)`` appended there; otherwise it raises."""
    from sgp4 import omm

    records = _omm_records(path)
    if not records:
        raise ObservationError(f"{path}: no OMM records")
    out = []
    for k, rec in enumerate(records, 1):
        cat = (rec.get("NORAD_CAT_ID") or "").strip() or None
        try:
            missing = [f for f in (*OMM_FIELDS, "NORAD_CAT_ID") if not rec.get(f)]
            if missing:
                raise ObservationError(f"{path}: record {k}: no {', '.join(missing)}")
            fields = {**_OMM_DEFAULTS, **{f: v for f, v in rec.items() if v not in (None, "")}}
            fields["EPOCH"] = _omm_epoch(fields["EPOCH"])
            sat = Satrec()
            try:
                omm.initialize(sat, fields)
            except (ValueError, KeyError) as exc:
                raise ObservationError(f"{path}: record {k}: {exc}") from None
            if sat.error or not (0.0 <= sat.ecco < 1.0) or not sat.a > 0.0:
                raise ObservationError(f"{path}: record {k}: sgp4 rejects it "
                                       f"({SGP4_ERRORS.get(sat.error, 'bad elements')})")
            epoch = parse_iso(fields["EPOCH"], f"{path}: record {k}: EPOCH")
        except ObservationError as exc:
            if problems is None:
                raise
            problems.append((cat, str(exc)))
            continue
        name = (rec.get("OBJECT_NAME") or "").strip()
        out.append((cat, name, k, epoch, sat.ecco, sat.a * sat.radiusearthkm,
                    math.degrees(sat.inclo), math.degrees(sat.argpo)))
    return out


def _history(path: Path, rows: list[tuple]) -> Observations:
    cat = rows[0][0]
    name = next((r[1] for r in rows if r[1]), "")
    return assemble(np.array([r[3] for r in rows], dtype="datetime64[us]"), None,
                    np.array([r[4] for r in rows]), None, np.array([r[5] for r in rows]), None,
                    f"OMM {path.name}: catalogue {cat}" + (f" ({name})" if name else ""),
                    lambda k: f"{path}: record {rows[k][2]}", cat, name,
                    np.array([r[6] for r in rows]), np.array([r[7] for r in rows]))


def read_omm(path: str | Path) -> Observations:
    """Read a history of OMM (CCSDS Orbit Mean-Elements Message) records of one satellite.

    The forms catalogues export: CSV (a header with ``EPOCH``, ``MEAN_MOTION``,
    ``ECCENTRICITY``, ...), XML (namespaced or not; one ``segment`` per record) or JSON (an
    object or a list of objects with the same field names). Each record initialises an SGP4
    satellite (``sgp4.omm.initialize``), so ``e`` and ``a_km`` are taken as for a TLE
    ([`read_tle`][satdrag_jax.estimation.tle.read_tle]): the mean eccentricity and the Brouwer mean semi-major axis.

    Raises:
        ObservationError: the file is missing or malformed, a record lacks a field, or the
            records are of more than one satellite.
    """
    path = Path(path)
    rows = _omm_rows(path)
    other = next((r for r in rows if r[0] != rows[0][0]), None)
    if other is not None:
        raise ObservationError(f"{path}: record {other[2]}: NORAD_CAT_ID {other[0]} differs "
                               f"from the first record's ({rows[0][0]}): a history holds one "
                               "satellite (a file of several: read_omm_objects, or "
                               "read_histories)")
    return _history(path, rows)


def read_omm_objects(path: str | Path) -> list[Observations]:
    """The history of each satellite of an OMM file (a catalogue's export), in the order each
    first appears.

    Raises:
        ObservationError: as [`read_omm`][satdrag_jax.estimation.omm.read_omm].
    """
    path = Path(path)
    groups: dict[str, list[tuple]] = {}
    for r in _omm_rows(path):
        groups.setdefault(r[0], []).append(r)
    return [_history(path, rows) for rows in groups.values()]


def omm_objects_with_problems(path: str | Path) -> tuple[list[Observations], list[tuple]]:
    """As [`read_omm_objects`][satdrag_jax.estimation.omm.read_omm_objects], leaving out bad records:
    ``(histories, [(catalogue or None, message), ...])``."""
    path = Path(path)
    problems: list[tuple] = []
    groups: dict[str, list[tuple]] = {}
    for r in _omm_rows(path, problems):
        groups.setdefault(r[0], []).append(r)
    return [_history(path, rows) for rows in groups.values()], problems


def is_omm_csv(path: Path) -> bool:
    """Whether a CSV file's header has the OMM fields ([`OMM_FIELDS`][satdrag_jax.estimation.omm.OMM_FIELDS])."""
    try:
        with open(path, encoding="utf-8") as fh:
            head = fh.readline()
    except (OSError, UnicodeDecodeError):
        return False
    names = {c.strip().strip('"').upper() for c in head.split(",")}
    return all(f in names for f in OMM_FIELDS)
