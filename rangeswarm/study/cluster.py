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

import gc
import logging
import math
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from rangeswarm.runs.progress import Weighted
from rangeswarm.runs.provenance import code_digest
from rangeswarm.study.stress import (
    CHUNK,
    Batch,
    Finished,
    Key,
    Progress,
    Sink,
    StressConfig,
    StressResult,
    TrialResult,
    run_batch,
    run_points,
    trial_cost,
)

CONNECT_TIMEOUT = 20  # seconds to reach a scheduler
WORKER_TIMEOUT = 60  # seconds for a first worker to join it
HEARTBEAT = 2.0  # seconds between progress reports while no task ends


class ClusterError(RuntimeError):
    """The cluster cannot be used or a task failed there: one line for the user."""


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
        failed = None
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:  # TypeError: tls://
            # without TLS credentials in Dask's configuration
            failed = f"--scheduler {scheduler}: cannot connect: {exc}"
        if failed is not None:
            # the half-made Client is cyclic garbage whose __del__ takes distributed's
            # class-wide LoopRunner lock: collected now, it cannot run inside a later
            # client's start, which holds that lock (a hang)
            gc.collect()
            raise ClusterError(failed)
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


def cluster_batch(points: Sequence[StressConfig], threads: int) -> list[int]:
    """Trials per task, per point: tasks of about equal cost (``stress.trial_cost``: a
    large point gets fewer trials per task), about 4 per worker thread in all, at most
    CHUNK trials."""
    cost = sum(trial_cost(p) * p.trials * len(p.policies) for p in points)
    budget = cost / (4 * threads)  # the cost of one task
    return [max(1, min(CHUNK, p.trials, math.ceil(budget / trial_cost(p)))) for p in points]


def dask_runner(client: Any) -> Any:
    """A ``stress.Runner`` submitting each batch as one task, yielding each batch's rows as
    its task ends; progress in trials as tasks end, and redrawn every HEARTBEAT seconds
    while none does (a long task of a large point)."""

    def run(points: Sequence[StressConfig], batches: Sequence[Batch],
            work: Weighted) -> Finished:
        from distributed import wait

        token = uuid.uuid4().hex[:12]
        futures = [client.submit(run_batch, points[b.point], b.policy, b.start, b.stop,
                                 key=f"rangeswarm-stress-{token}-{i}", pure=False)
                   for i, b in enumerate(batches)]
        index = {f.key: i for i, f in enumerate(futures)}
        pending = set(futures)
        try:
            while pending:
                try:
                    finished, pending = wait(pending, timeout=HEARTBEAT,
                                             return_when="FIRST_COMPLETED")
                except TimeoutError:
                    work.refresh()
                    continue
                for future in sorted(finished, key=lambda f: index[f.key]):
                    if future.status == "error":
                        exc = future.exception()
                        raise ClusterError(f"a stress batch failed on the cluster: "
                                           f"{type(exc).__name__}: {exc}")
                    i = index[future.key]
                    rows = future.result()
                    work.advance(i, batches[i].stop - batches[i].start)
                    yield i, rows
        finally:
            client.cancel(futures)

    return run


def run_on_cluster(points: Sequence[StressConfig], progress: Progress | None = None,
                   workers: int | None = None, scheduler: str | None = None,
                   batch: int | None = None, done: dict[Key, TrialResult] | None = None,
                   sink: Sink | None = None,
                   where: dict[str, Any] | None = None) -> list[StressResult]:
    """``stress.run_points`` on Dask: the same results as the local run, row for row.
    ``where``, if given, receives the cluster used: ``scheduler`` (its address, or
    ``private`` for --workers) and ``workers`` (address: threads)."""
    with connect(workers, scheduler) as client:
        threads = check_workers(client)
        if where is not None:
            where |= {"scheduler": scheduler or "private",
                      "workers": {str(a): int(n) for a, n in client.nthreads().items()}}
        return run_points(points, progress, dask_runner(client),
                          batch or cluster_batch(points, threads), done, sink)
