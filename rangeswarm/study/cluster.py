"""Stress runs on a Dask cluster (optional extra ``rangeswarm[cluster]``, docs/stress.md).

The batches of ``stress.plan_batches`` become Dask tasks of ``stress.run_batch``, the pure
function the local run calls: each trial keeps its seed and ``simulate_batch`` is exact per
scenario, so the rows are those of the local run, in the same order. Dask does the
scheduling; nothing here shards or retries by itself.

``--workers N`` starts a private local cluster: scheduler and N worker processes on
127.0.0.1, mutual TLS with credentials made for the run (``Security.temporary``; other
local users cannot submit work to it), no dashboard and no HTTP routes. ``--scheduler
ADDRESS`` connects to a running scheduler (its security is its operator's: Dask's
configuration, e.g. ``distributed.comm.tls``). dask and distributed are imported only here,
and only when a cluster is used.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import rangeswarm
from rangeswarm.study.stress import (
    CHUNK,
    Batch,
    Progress,
    StressConfig,
    StressResult,
    TrialResult,
    run_batch,
    run_points,
)

CONNECT_TIMEOUT = 20  # seconds to reach a scheduler
WORKER_TIMEOUT = 60  # seconds for a first worker to join it


class ClusterError(RuntimeError):
    """The cluster cannot be used or a task failed there: one line for the user."""


def code_digest(root: Path | None = None) -> str:
    """SHA-256 of the rangeswarm package's sources (names and bytes) under ``root`` (default:
    the package's folder): equal on the client and every worker when they run the same
    code, whether it runs from a checkout (whose process folders are linked into the
    package) or from a wheel (where they are copies)."""
    root = Path(rangeswarm.__file__).parent if root is None else root
    found: list[tuple[str, Path]] = []
    for folder, dirs, names in os.walk(root, followlinks=True):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        rel = Path(folder).relative_to(root)
        found += [((rel / name).as_posix(), Path(folder, name)) for name in names
                  if name.endswith(".py")]
    h = hashlib.sha256()
    for name, path in sorted(found):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


@contextmanager
def connect(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A ``distributed.Client`` on a private local cluster of ``workers`` processes, or on
    the scheduler at ``scheduler``; closed (and the local cluster shut down) on exit."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ClusterError("--workers and --scheduler need dask.distributed: "
                           "pip install 'rangeswarm[cluster]'") from exc
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:  # TypeError: tls://
            # without TLS credentials in Dask's configuration
            raise ClusterError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        with client:
            yield client
        return
    quiet: dict[str, Any] = {"distributed.scheduler.http.routes": [],
                             "distributed.worker.http.routes": []}
    with (dask.config.set(quiet),
          LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                       host="127.0.0.1", dashboard_address=None,
                       scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                       worker_dashboard_address=None, security=True,
                       silence_logs=logging.ERROR) as cluster,
          Client(cluster) as client):
        yield client


def check_workers(client: Any) -> int:
    """Wait for a worker, require the client's rangeswarm code on every worker; the number
    of worker threads."""
    try:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
    except TimeoutError:
        raise ClusterError(f"no worker joined the scheduler within {WORKER_TIMEOUT} s") from None
    mine = code_digest()
    try:
        theirs = client.run(code_digest)
    except Exception as exc:  # a worker that cannot import rangeswarm
        raise ClusterError(f"a worker cannot run rangeswarm: {type(exc).__name__}: "
                           f"{exc}") from None
    other = sorted(addr for addr, digest in theirs.items() if digest != mine)
    if other:
        raise ClusterError(f"worker {other[0]} runs other rangeswarm code than this client "
                           f"(install the same version on every host)")
    return int(sum(client.nthreads().values()))


def cluster_batch(points: Sequence[StressConfig], threads: int) -> int:
    """Trials per task: small enough for about 4 tasks per worker thread, at most CHUNK."""
    groups = sum(len(p.policies) for p in points)
    per_group = math.ceil(4 * threads / groups)
    return max(1, min(CHUNK, math.ceil(max(p.trials for p in points) / per_group)))


def dask_runner(client: Any) -> Any:
    """A ``stress.Runner`` submitting each batch as one task; progress in trials."""

    def run(points: Sequence[StressConfig], batches: Sequence[Batch],
            progress: Progress | None = None) -> list[list[TrialResult]]:
        from distributed import as_completed

        token = uuid.uuid4().hex[:12]
        futures = [client.submit(run_batch, points[b.point], b.policy, b.start, b.stop,
                                 key=f"rangeswarm-stress-{token}-{i}", pure=False)
                   for i, b in enumerate(batches)]
        size = {f.key: b.stop - b.start for f, b in zip(futures, batches, strict=True)}
        total, done = sum(size.values()), 0
        try:
            for future in as_completed(futures):
                if future.status == "error":
                    exc = future.exception()
                    raise ClusterError(f"a stress batch failed on the cluster: "
                                       f"{type(exc).__name__}: {exc}")
                done += size[future.key]
                if progress is not None:
                    progress(done, total)
            return [f.result() for f in futures]
        finally:
            client.cancel(futures)

    return run


def run_on_cluster(points: Sequence[StressConfig], progress: Progress | None = None,
                   workers: int | None = None, scheduler: str | None = None,
                   batch: int | None = None) -> list[StressResult]:
    """``stress.run_points`` on Dask: the same results as the local run, row for row."""
    with connect(workers, scheduler) as client:
        threads = check_workers(client)
        return run_points(points, progress, dask_runner(client),
                          batch or cluster_batch(points, threads))
