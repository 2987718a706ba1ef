"""trace.npz size with ``delivered`` dense against sparse, from one simulated run.

    python bench/trace_size.py [N] [K]   (default 1000 agents, 100 steps)

Prints the file size in each form, the size of the ``delivered`` members (raw, as numpy
holds them in memory when read, and deflated), and the time to write and read back.
"""

from __future__ import annotations

import sys
import tempfile
import time
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import trace_arrays
from rangeswarm.runs.tracefile import SparseDelivered, load_arrays, write_trace
from rangeswarm.study.generate import random_scenario


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    k = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    trace = simulate(random_scenario(n, seed=0, schedule="random:1-5", steps=k))
    arrays = trace_arrays(trace)
    deliveries = int(trace.delivered.sum())
    print(f"{n} agents, {k} steps, {deliveries} deliveries "
          f"(dense delivered in memory: {trace.delivered.nbytes / 1e6:.1f} MB)")
    with tempfile.TemporaryDirectory() as tmp:
        for form, value in (("dense", trace.delivered),
                            ("sparse", SparseDelivered.from_dense(trace.delivered))):
            path = Path(tmp) / f"{form}.npz"
            t0 = time.perf_counter()
            # the form follows N; write_trace's n picks it: 1 forces dense, N sparse
            write_trace(path, arrays | {"delivered": value}, n if form == "sparse" else 1)
            t1 = time.perf_counter()
            load_arrays(path)
            t2 = time.perf_counter()
            with zipfile.ZipFile(path) as z:
                parts = [i for i in z.infolist() if i.filename.startswith("delivered")]
            raw = sum(i.file_size for i in parts) / 1e6
            packed = sum(i.compress_size for i in parts) / 1e6
            print(f"{form:>6}: file {path.stat().st_size / 1e6:7.2f} MB; delivered "
                  f"{raw:8.2f} MB raw, {packed:6.2f} MB deflated; write {t1 - t0:5.2f} s, "
                  f"read back dense {t2 - t1:5.2f} s")


if __name__ == "__main__":
    main()
