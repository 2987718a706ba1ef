"""swarm stress on Dask: a real scheduler and two workers started here on 127.0.0.1, and a
private --workers cluster; both give the local run's rows, row for row."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rangeswarm.cli.main import main

pytestmark = [pytest.mark.integration, pytest.mark.timeout(280)]

if importlib.util.find_spec("distributed") is None:
    if os.environ.get("RANGESWARM_REQUIRE_SYSTEM"):
        raise RuntimeError("RANGESWARM_REQUIRE_SYSTEM is set but dask.distributed is not "
                           "installed (pip install -e '.[cluster]')")
    pytest.skip("dask.distributed not installed (pip install -e '.[cluster]')",
                allow_module_level=True)

GRID = ["stress", "--agents", "5", "--trials", "14", "--steps", "50", "--seed", "11",
        "--policies", "fixed,lemma,safe", "--param", "gamma=0.6,1.4",
        "--param", "schedule=sync,bursty:2-6", "--quiet"]


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture
def scheduler(tmp_path: Path) -> Iterator[str]:
    """`dask scheduler` and two `dask worker` processes on loopback; the scheduler address."""
    file = tmp_path / "scheduler.json"
    log = (tmp_path / "cluster.log").open("wb")
    cmd = [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
           "--port", "0", "--no-dashboard", "--scheduler-file", str(file)]
    procs = [subprocess.Popen(cmd, stdout=log, stderr=log)]
    try:
        deadline = time.monotonic() + 120
        while not file.is_file() or not file.read_text().strip():
            assert procs[0].poll() is None, "the scheduler exited"
            assert time.monotonic() < deadline, "no scheduler file"
            time.sleep(0.2)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--host",
                 "127.0.0.1", "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
                stdout=log, stderr=log))
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        stop(procs)
        log.close()


def rows(out: Path, name: str) -> list[dict[str, str]]:
    with (out / name).open() as f:
        table = list(csv.DictReader(line for line in f if not line.startswith("#")))
    for r in table:
        if "reproducer" in r:  # a path under the run's own directory
            r["reproducer"] = Path(r["reproducer"]).name
    return table


def assert_same_results(a: Path, b: Path) -> None:
    assert rows(a, "trials.csv") == rows(b, "trials.csv")
    assert rows(a, "summary.csv") == rows(b, "summary.csv")
    assert sorted(p.name for p in (a / "reproducers").iterdir()) == \
        sorted(p.name for p in (b / "reproducers").iterdir())


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local") / "run"
    assert main([*GRID, "--out", str(out)]) == 0
    assert len(rows(out, "trials.csv")) == 4 * 3 * 14
    return out


def test_existing_scheduler_gives_the_local_rows(
    scheduler: str, local: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "dask"
    grid = [a for a in GRID if a != "--quiet"]
    assert main([*grid, "--out", str(out), "--scheduler", scheduler, "--batch", "3"]) == 0
    assert_same_results(local, out)
    err = capsys.readouterr().err
    assert f"{4 * 3 * 14}/{4 * 3 * 14}" in err  # progress in completed trials


def test_private_local_cluster_gives_the_local_rows(local: Path, tmp_path: Path) -> None:
    out = tmp_path / "workers"
    assert main([*GRID, "--out", str(out), "--workers", "2"]) == 0
    assert_same_results(local, out)


def test_the_api_on_a_private_cluster_gives_the_local_rows(local: Path, tmp_path: Path) -> None:
    import rangeswarm as rs

    out = tmp_path / "api"
    rs.stress_trials(agents=5, trials=14, steps=50, seed=11, policies="fixed,lemma,safe",
                     param={"gamma": [0.6, 1.4], "schedule": ["sync", "bursty:2-6"]},
                     workers=2, out=out)
    assert_same_results(local, out)


def test_unreachable_scheduler_is_one_line_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    import rangeswarm.study.cluster

    monkeypatch.setattr(rangeswarm.study.cluster, "CONNECT_TIMEOUT", 2)
    with socket.socket() as s:  # a port that nobody listens on while the test runs
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        code = main([*GRID, "--out", str(tmp_path / "x"), "--scheduler",
                     f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("swarm: error: --scheduler") and err.count("\n") == 1


class FakeClient:
    def __init__(self, digests: dict[str, str]) -> None:
        self.digests = digests

    def wait_for_workers(self, n: int, timeout: float) -> None:
        pass

    def run(self, fn: object) -> dict[str, str]:
        return self.digests

    def nthreads(self) -> dict[str, int]:
        return dict.fromkeys(self.digests, 1)


def test_workers_running_other_code_are_refused() -> None:
    from rangeswarm.study.cluster import ClusterError, check_workers, code_digest

    mine = code_digest()
    assert check_workers(FakeClient({"tcp://a:1": mine, "tcp://b:1": mine})) == 2
    with pytest.raises(ClusterError, match="tcp://b:1 runs other rangeswarm code"):
        check_workers(FakeClient({"tcp://a:1": mine, "tcp://b:1": "0" * 64}))


def test_tls_scheduler_without_credentials_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main([*GRID, "--out", str(tmp_path / "x"), "--scheduler", "tls://127.0.0.1:1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "TLS" in err, err


def test_a_failed_connection_leaves_no_client_for_a_later_collection() -> None:
    """A Client whose constructor failed is garbage in a reference cycle; its __del__ takes
    distributed's class-wide LoopRunner lock, so a collection that ran inside a later
    client's start (which holds that lock) hung the run (found by the full suite under
    load). connect collects it at once, while no lock is held."""
    import gc

    from distributed import Client

    from rangeswarm.study.cluster import ClusterError, connect

    gc.collect()
    gc.disable()  # only the code under test may collect
    try:
        with pytest.raises(ClusterError), connect(scheduler="tls://127.0.0.1:1"):
            pass
        orphans = [o for o in gc.get_objects() if isinstance(o, Client)]
    finally:
        gc.enable()
    assert orphans == [], orphans


def test_private_cluster_listens_on_loopback_with_tls_and_serves_no_http() -> None:
    import urllib.error
    import urllib.request

    import psutil

    from rangeswarm.study.cluster import connect

    with connect(workers=1) as client:
        assert client.scheduler.address.startswith("tls://127.0.0.1:")
        me = psutil.Process()
        listening = [c.laddr for p in [me, *me.children(recursive=True)]
                     for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), listening
        assert all(a.port != 8787 for a in listening)  # no dashboard on its usual port
        for a in listening:  # TLS comms reset a plain request; HTTP servers have no routes
            for route in ("/json/identity.json", "/status", "/metrics", "/info/main/workers.html"):
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{a.port}{route}", timeout=5)
                except urllib.error.HTTPError as exc:
                    assert exc.code == 404, (a, route)
                except OSError:
                    pass  # not HTTP (a TLS listener)
                else:
                    raise AssertionError(f"port {a.port} served {route}")


def same_bytes(a: Path, b: Path) -> None:
    """trials.csv and summary.csv equal byte for byte, the run directory's own path aside."""
    for name in ("trials.csv", "summary.csv"):
        assert (a / name).read_bytes().replace(str(a).encode(), b"DIR") == \
            (b / name).read_bytes().replace(str(b).encode(), b"DIR"), name


def test_interrupted_run_resumes_on_workers_2_to_the_local_files(
        local: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rangeswarm.study.journal import Journal

    original, seen = Journal.__call__, [0]

    def interrupt_after_two(self: Journal, batch: Any, rows: Any) -> None:
        original(self, batch, rows)
        seen[0] += 1
        if seen[0] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(Journal, "__call__", interrupt_after_two)
    out = tmp_path / "workers"  # interrupted locally (a cluster's sink: the test below)
    assert main([*GRID, "--out", str(out), "--batch", "4"]) == 130
    assert not (out / "trials.csv").exists()
    monkeypatch.undo()
    assert main([*GRID, "--resume", str(out), "--workers", "2"]) == 0
    assert_same_results(local, out)
    same_bytes(local, out)
    run = json.loads((out / "stress.json").read_text())["run"]
    assert run["cluster"]["scheduler"] == "private" and len(run["cluster"]["workers"]) == 2
    assert [s["trials"] for s in run["sessions"]] == [8, 4 * 3 * 14 - 8]


def test_a_killed_scheduler_client_resumes_to_the_local_files(
        scheduler: str, local: Path, tmp_path: Path) -> None:
    """A preempted job: the client of --scheduler killed (SIGKILL) in the middle, then
    `--resume` on the same scheduler."""
    from machine import generous

    from rangeswarm.study.journal import NAME

    out = tmp_path / "preempted"
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    child = subprocess.Popen([sys.executable, "-m", "rangeswarm.cli", *GRID, "--out",
                              str(out), "--scheduler", scheduler, "--batch", "1"],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + generous(120.0)
        while child.poll() is None and (not (out / NAME).is_file() or
                                        (out / NAME).read_bytes().count(b'{"point"') < 3):
            assert time.monotonic() < deadline, "no trial finished"
            time.sleep(0.01)
        child.kill()
        child.wait()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    kept = (out / NAME).read_bytes().count(b'{"point"')
    assert 3 <= kept < 4 * 3 * 14 and not (out / "trials.csv").exists(), kept
    assert main(["stress", "--resume", str(out), "--scheduler", scheduler, "--quiet"]) == 0
    assert_same_results(local, out)
    same_bytes(local, out)
    run = json.loads((out / "stress.json").read_text())["run"]
    assert run["cluster"]["scheduler"] == scheduler and len(run["cluster"]["workers"]) == 2


def test_the_code_digest_covers_the_linked_process_folders(tmp_path: Path) -> None:
    """A checkout links agents/, channel/, viz/, cli/ into the package; a wheel copies them:
    both digests are equal, and a change inside a linked folder changes the digest."""
    import shutil

    import rangeswarm
    from rangeswarm.study.cluster import code_digest

    package = Path(rangeswarm.__file__).parent
    copy = tmp_path / "rangeswarm"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert not any(p.is_symlink() for p in copy.iterdir())  # as in a wheel
    assert code_digest(copy) == code_digest(package)
    (copy / "agents" / "state.py").write_text("# changed\n")
    assert code_digest(copy) != code_digest(package)
