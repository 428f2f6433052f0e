"""Functions the Dask tests run inside the worker processes (sent by value, see test_dask.py)."""

import os
import time


def slow_chunks(seconds: float) -> int:
    """Make every chunk this worker runs take ``seconds`` longer; its PID."""
    from satdrag_jax.studies import cluster

    original = getattr(cluster, "_original_compute_chunk", cluster._compute_chunk)
    cluster._original_compute_chunk = original

    def slow(task):
        time.sleep(seconds)
        return original(task)

    cluster._compute_chunk = slow
    return os.getpid()


def normal_chunks() -> None:
    """Undo ``slow_chunks``."""
    from satdrag_jax.studies import cluster

    if hasattr(cluster, "_original_compute_chunk"):
        cluster._compute_chunk = cluster._original_compute_chunk
