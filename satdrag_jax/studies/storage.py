"""A study's files: the result table, and the chunks saved as they finish.

[`write_table`][satdrag_jax.studies.storage.write_table] and [`read_table`][satdrag_jax.studies.storage.read_table] handle ``.csv``, ``.parquet`` and ``.nc``;
[`Sidecar`][satdrag_jax.studies.storage.Sidecar] is the folder ``OUT.chunks/`` of one run, its manifest (a hash of the
inputs, so that a resume with other inputs is refused) and one ``.npz`` per finished chunk.
Every file is written atomically ([`atomic_write`][satdrag_jax.studies.storage.atomic_write]).
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..results import RESULT_FIELDS
from ..scenario import ScenarioError

FORMATS = (".csv", ".parquet", ".nc")


MANIFEST = "manifest.json"


MANIFEST_FORMAT = 1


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


def atomic_write(path: Path, write: Callable[[str], None]) -> None:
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
        ScenarioError: as [`check_out_path`][satdrag_jax.studies.storage.check_out_path] (extension, folder, missing writer package).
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

    atomic_write(path, write)


def read_table(path):
    """Read back a table written by [`write_table`][satdrag_jax.studies.storage.write_table] as a DataFrame.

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


class Sidecar:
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
        path = self.dir / MANIFEST
        if not resume:
            if not path.exists() and not any(self.dir.glob("chunk-*.npz")):
                return None
            return (f"{self.dir} holds the chunks of an interrupted run: pass resume=True "
                    "(--resume) to continue it, or delete the folder to start afresh")
        if not path.exists():
            if any(self.dir.glob("chunk-*.npz")):
                return f"{self.dir}: chunks without {MANIFEST}; delete the folder to start afresh"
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
        return (self.dir / MANIFEST).exists()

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
        path = self.dir / MANIFEST

        def write(tmp):
            Path(tmp).write_text(text)

        atomic_write(path, write)

    def load(self, c: int, member: np.ndarray) -> dict | None:
        """The results of chunk ``c`` if it is on disk, whole and of the members ``member``
        (indices, in the order run)."""
        path = self.chunk(c)
        if not path.exists():
            return None
        try:
            with np.load(path) as z:
                res = {f: z[f] for f in RESULT_FIELDS}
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

        atomic_write(self.chunk(c), write)

    def remove(self) -> None:
        """Delete the folder, its manifest last: a kill part-way leaves a folder that resumes
        (recomputing the chunks already deleted) rather than chunks without a manifest."""
        for chunk in self.dir.glob("chunk-*.npz"):
            with contextlib.suppress(OSError):
                chunk.unlink()
        with contextlib.suppress(OSError):
            (self.dir / MANIFEST).unlink()
        shutil.rmtree(self.dir, ignore_errors=True)
