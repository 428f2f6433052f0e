"""One process of the two-process ``jax.distributed`` study in tests/test_study.py.

Usage: python _dist_worker.py PORT NUM_PROCESSES PROCESS_ID SPEC.json OUT_DIR

Joins the coordinator at 127.0.0.1:PORT (process 0 runs it), then runs the sweep (written to
OUT_DIR/sweep.csv by process 0, chunks saved by each process) and the Monte Carlo (no file:
gathered through the runtime) of SPEC, and saves what this process returned and how many
members it ran itself.
"""

import json
import sys
from pathlib import Path

import jax


def main(port, nproc, pid, spec_path, out_dir):
    jax.config.update("jax_enable_x64", True)
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=nproc,
                               process_id=pid, initialization_timeout=120)
    import satdrag_jax as sd

    spec = json.loads(Path(spec_path).read_text())
    out = Path(out_dir)
    ran = {"sweep": 0, "monte_carlo": 0}

    def counter(kind):
        def progress(done, total):
            ran[kind] = total  # this process's share of the members

        return progress

    df = sd.sweep(spec["scenario"], spec["grid"], model=spec["model"], out=out / "sweep.csv",
                  chunk_size=spec["chunk_size"], progress=counter("sweep"))
    mc = sd.monte_carlo(spec["scenario"], spec["dists"], n=spec["n"], seed=spec["seed"],
                        model=spec["model"], chunk_size=spec["chunk_size"],
                        progress=counter("monte_carlo"))
    df.to_parquet(out / f"sweep-{pid}.parquet")
    mc.to_parquet(out / f"mc-{pid}.parquet")
    info = {"process_index": jax.process_index(), "process_count": jax.process_count(),
            "local_devices": len(jax.local_devices()), "global_devices": len(jax.devices()),
            "ran": ran, "n_processes_attr": df.attrs["n_processes"]}
    (out / f"info-{pid}.json").write_text(json.dumps(info))
    jax.distributed.shutdown()


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5])
