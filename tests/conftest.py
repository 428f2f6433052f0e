"""Test configuration: float64 everywhere, as the library requires, and one compilation cache.

The suite compiles the same models many times over: in fresh processes (the command line, the
sharded and distributed runs) and in new closures of the same function (``as_function`` per
test). JAX's persistent compilation cache, in a directory made fresh for each session, lets
each identical program compile once per session. Nothing outlives the session, so every CI
run still compiles from scratch. ``SATDRAG_TEST_CACHE=off`` turns it off. The same folder
root holds the NRLMSIS tables on disk (``$SATDRAG_CACHE_DIR/msis``; the programs are in its
``jax/``, where the command line looks), so they too are computed once
per session and never come from a user's cache.

Space weather: the session reads the shared ``SW-All.csv`` beside the repository
(``tests/_shared_data.py``) through ``$SATDRAG_SPACE_WEATHER``, so every test sees the same file
whatever the user has. Where it is absent, the variable is removed and the user cache is
pointed at an empty folder: a test that needs the file and is not marked so fails with the
lookup's error instead of reading some other file.

Nightly tier: tests marked ``nightly`` (the full-size notebook runs) are skipped unless the
marker expression names them (``pytest -m nightly``) or ``SATDRAG_NIGHTLY=1`` is set, so that
neither the full suite nor ``-m "not slow"`` pays their minutes.
"""

import atexit
import os
import shutil
import tempfile

import jax
import pytest
from _shared_data import SPACE_WEATHER

jax.config.update("jax_enable_x64", True)

if SPACE_WEATHER.is_file():
    os.environ["SATDRAG_SPACE_WEATHER"] = str(SPACE_WEATHER)
else:
    os.environ.pop("SATDRAG_SPACE_WEATHER", None)
    _empty_cache = tempfile.mkdtemp(prefix="satdrag-test-no-sw-")
    atexit.register(shutil.rmtree, _empty_cache, ignore_errors=True)
    os.environ["XDG_CACHE_HOME"] = _empty_cache

if os.environ.get("SATDRAG_TEST_CACHE", "").lower() != "off":
    _cache = tempfile.mkdtemp(prefix="satdrag-test-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    jax.config.update("jax_compilation_cache_dir", os.path.join(_cache, "jax"))  # as the CLI
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    os.environ["SATDRAG_CACHE_DIR"] = _cache  # read by the command line, in and out of process
else:
    os.environ["SATDRAG_CACHE_DIR"] = "off"


def pytest_collection_modifyitems(config, items):
    if "nightly" in (config.getoption("markexpr") or "") or os.environ.get("SATDRAG_NIGHTLY") == "1":
        return
    skip = pytest.mark.skip(reason="nightly: run with `pytest -m nightly` or SATDRAG_NIGHTLY=1")
    for item in items:
        if item.get_closest_marker("nightly") is not None:
            item.add_marker(skip)
