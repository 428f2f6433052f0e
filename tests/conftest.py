"""Test configuration: float64 everywhere, as the library requires, and one compilation cache.

The suite compiles the same models many times over: in fresh processes (the command line, the
sharded and distributed runs) and in new closures of the same function (``as_function`` per
test). JAX's persistent compilation cache, in a directory made fresh for each session, lets
each identical program compile once per session. Nothing outlives the session, so every CI
run still compiles from scratch. ``SATDRAG_TEST_CACHE=off`` turns it off.
"""

import atexit
import os
import shutil
import tempfile

import jax

jax.config.update("jax_enable_x64", True)

if os.environ.get("SATDRAG_TEST_CACHE", "").lower() != "off":
    _cache = tempfile.mkdtemp(prefix="satdrag-test-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    os.environ["SATDRAG_CACHE_DIR"] = _cache  # read by the command line, in and out of process
else:
    os.environ["SATDRAG_CACHE_DIR"] = "off"
