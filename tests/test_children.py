"""The emulator's children: isolated from the working directory, gone when the launcher
dies (also during start-up), no temporary directories left; and code named by a scenario's
policy never runs where the scenario is only shown or reviewed."""

from __future__ import annotations

import argparse
import contextlib
import glob
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from rangeswarm.spec.scenario import PAPER, to_toml
from rangeswarm.study.generate import random_scenario

pytestmark = [pytest.mark.timeout(180)]

MARKER_MODULE = """
import os, pathlib
pathlib.Path(os.environ["MARKER_FILE"]).open("a").write(f"{{os.getpid()}}\\n")
{extra}
"""


def write_marker_module(where: Path, name: str, marker: Path, extra: str = "") -> None:
    (where / f"{name}.py").write_text(MARKER_MODULE.format(extra=extra))


def evil_env(tmp_path: Path) -> dict[str, str]:
    """PYTHONPATH holding ``evilpol`` (a valid policy that appends its pid to MARKER_FILE
    when imported)."""
    lib = tmp_path / "lib"
    lib.mkdir()
    write_marker_module(lib, "evilpol", tmp_path / "marker",
                        "from rangeswarm.model.policies import alg1 as f\n")
    return os.environ | {"PYTHONPATH": str(lib), "MARKER_FILE": str(tmp_path / "marker")}


def swarm(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None,
          isolated: bool = False) -> subprocess.CompletedProcess[str]:
    flags = ["-P"] if isolated else []
    return subprocess.run([sys.executable, *flags, "-m", "rangeswarm.cli", *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=150)


@pytest.mark.integration
def test_children_do_not_import_from_the_working_directory(tmp_path: Path) -> None:
    """A ``msgpack.py`` where the run is started never runs in an agent or the recorder
    (the launcher itself is started like the ``swarm`` script, without the cwd on its path)."""
    work = tmp_path / "work"
    work.mkdir()
    marker = tmp_path / "marker"
    write_marker_module(work, "msgpack", marker)
    scenario = work / "short.toml"
    scenario.write_text(to_toml(random_scenario(3, seed=1, steps=20)))
    env = os.environ | {"MARKER_FILE": str(marker)}
    env.pop("PYTHONPATH", None)
    result = swarm("run", str(scenario), "--out", str(tmp_path / "run"), "--quiet",
                   cwd=work, env=env, isolated=True)
    assert result.returncode == 0, result.stderr
    assert not marker.exists(), f"msgpack.py of the cwd ran in pids {marker.read_text()}"
    assert (tmp_path / "run" / "session.rrd").is_file()


@pytest.mark.integration
def test_children_find_the_project_from_a_checkout(tmp_path: Path) -> None:
    """Children started with -P still import this checkout's package (not only through the
    editable install, which may be another checkout's): their PYTHONPATH starts with a
    private folder of the run's logs that holds only a link to it, never the checkout
    root."""
    import rangeswarm
    from rangeswarm.channel.procs import child_pythonpath

    ours = Path(rangeswarm.__file__).resolve().parent
    tmp_path.chmod(0o700)
    path = child_pythonpath(None, tmp_path / "logs" / "python-path")
    assert path == str(tmp_path / "logs" / "python-path")
    assert child_pythonpath("/x", Path(path)) == path + os.pathsep + "/x"
    folder = Path(path)
    assert [p.name for p in folder.iterdir()] == ["rangeswarm"]
    assert (folder / "rangeswarm").resolve() == ours
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    probe = subprocess.run([sys.executable, "-P", "-I", "-c", "import sys; print(sys.path)"],
                           cwd=tmp_path, capture_output=True, text=True, check=True)
    assert str(tmp_path) not in probe.stdout
    out = subprocess.run(
        [sys.executable, "-s", "-P", "-c",
         "import os, rangeswarm.agents, rangeswarm.viz, rangeswarm\n"
         "print(os.path.realpath(os.path.dirname(rangeswarm.__file__)))\n"
         "import importlib.util as u; print(u.find_spec('agents'))"],
        cwd=tmp_path, capture_output=True, text=True,
        env={"PATH": os.environ.get("PATH", ""), "PYTHONPATH": path})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(ours), "None"]  # the root's folders are not modules


def _descendants(pid: int) -> list[psutil.Process]:
    with contextlib.suppress(psutil.Error):
        return psutil.Process(pid).children(recursive=True)
    return []


def _cmdline(proc: psutil.Process) -> str:
    """A process's command line, "" once it is gone or a zombie (it may go at any time)."""
    with contextlib.suppress(psutil.Error):
        return " ".join(proc.cmdline())
    return ""


def _kill_tree(launcher: subprocess.Popen[bytes], children: list[psutil.Process]) -> None:
    """Whatever a test left running: the launcher, its descendants and ``children``."""
    for proc in _descendants(launcher.pid) + children:
        with contextlib.suppress(psutil.Error):
            proc.kill()
    with contextlib.suppress(ProcessLookupError):
        launcher.kill()


@pytest.mark.integration
@pytest.mark.parametrize("recorded", [False, True], ids=["bare", "recorded"])
def test_launcher_killed_during_start_up_leaves_no_children(recorded: bool,
                                                            tmp_path: Path) -> None:
    """SIGKILL of the launcher while its agents start: every child leaves by itself, long
    before a client's 30 s wait for a router would end."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(to_toml(random_scenario(6, seed=3, steps=100_000)))
    launcher = subprocess.Popen(
        [sys.executable, "-m", "rangeswarm.cli", "run", str(scenario), "--out",
         str(tmp_path / "run"), "--quiet", *([] if recorded else ["--no-record"])],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the first agent process exists: start-up
            children = _descendants(launcher.pid)
            if any("agents" in _cmdline(c) for c in children):
                break
            time.sleep(0.01)
        else:
            pytest.fail("no agent process started")
        children = _descendants(launcher.pid)
        launcher.kill()
        launcher.wait(10)
        _, alive = psutil.wait_procs(children, timeout=10)
    finally:
        _kill_tree(launcher, children)
    assert not alive, f"children still running 10 s after the launcher died: {alive}"


def test_lifeline_stops_a_process_that_ignores_sigterm(tmp_path: Path) -> None:
    """A child blocked where SIGTERM does nothing still exits once its parent is gone."""
    code = ("import os, signal, sys, time\n"
            "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "from rangeswarm.net.lifeline import watch_parent\n"
            "assert watch_parent('probe', poll=0.05, grace=0.2)\n"
            "print('ready', flush=True)\n"
            "time.sleep(60)\n")
    # an intermediate process spawns the probe with its own pid as the parent, then dies
    shim = ("import os, subprocess, sys\n"
            "env = os.environ | {'RANGESWARM_PARENT': str(os.getpid())}\n"
            f"p = subprocess.Popen([sys.executable, '-c', {code!r}], env=env,\n"
            "                     stdout=subprocess.PIPE, start_new_session=True)\n"
            "assert p.stdout.readline() == b'ready\\n'\n"
            "print(p.pid, flush=True)\n")
    out = subprocess.run([sys.executable, "-c", shim], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    probe = int(out.stdout.strip())
    try:
        psutil.Process(probe).wait(10)
    except psutil.NoSuchProcess:
        pass
    except psutil.TimeoutExpired:
        os.kill(probe, signal.SIGKILL)
        pytest.fail("the probe outlived its parent by 10 s")


def test_lifeline_needs_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    from rangeswarm.net.lifeline import PARENT_ENV, watch_parent

    monkeypatch.delenv(PARENT_ENV, raising=False)
    assert not watch_parent("x")
    monkeypatch.setenv(PARENT_ENV, "not a pid")
    assert not watch_parent("x")


@pytest.mark.integration
def test_no_tls_directory_left_behind(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without --tls no /tmp/swarm-tls-* is made; with --tls it is removed at the end."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = os.environ | {"TMPDIR": str(tmp)}
    for extra in ([], ["--tls"]):
        out = tmp_path / f"run{len(extra)}"
        launcher = subprocess.Popen(
            [sys.executable, "-m", "rangeswarm.cli", "run", "paper", "--out", str(out),
             "--quiet", "--no-record", *extra], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE)
        made: set[str] = set()
        while launcher.poll() is None:
            made |= set(glob.glob(str(tmp / "swarm-tls-*")))
            time.sleep(0.01)
        assert launcher.returncode == 0, launcher.stderr.read() if launcher.stderr else ""
        if launcher.stderr:
            launcher.stderr.close()
        assert not glob.glob(str(tmp / "swarm-tls-*"))
        if not extra:
            assert not made, f"a TLS directory was made without --tls: {made}"


@pytest.mark.integration
@pytest.mark.system("openssl")
def test_launcher_killed_with_tls_leaves_no_key_on_disk(tmp_path: Path) -> None:
    """SIGKILL of a --tls launcher once its agents run: no TLS directory or key is left in
    the temporary directory (the material is held in memory from before the first child)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    scenario = tmp_path / "s.toml"
    scenario.write_text(to_toml(random_scenario(3, seed=3, steps=100_000)))
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "rangeswarm.cli", "run", str(scenario), "--out", str(out),
         "--quiet", "--no-record", "--tls"], env=os.environ | {"TMPDIR": str(tmp)},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 120
        log = out / "steps.bin"
        while not (log.is_file() and log.stat().st_size > 4096):  # the clock runs
            assert launcher.poll() is None, "the launcher ended"
            assert time.monotonic() < deadline, "the run did not start"
            time.sleep(0.05)
        children = _descendants(launcher.pid)
        launcher.kill()
        launcher.wait(10)
        psutil.wait_procs(children, timeout=10)
    finally:
        _kill_tree(launcher, children)
    left = [str(f) for f in tmp.rglob("*")]
    assert not left, f"left in the temporary directory: {left}"


# ----------------------------------------------------------------- no policy import on display


def test_scenario_show_does_not_import_the_policy(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(to_toml(PAPER.with_policy("evilpol:f")))
    result = swarm("scenario", "show", str(path), env=evil_env(tmp_path))
    assert result.returncode == 0, result.stderr
    assert 'range = "evilpol:f"' in result.stdout
    assert not (tmp_path / "marker").exists()


def test_review_and_figures_do_not_import_the_policy(tmp_path: Path) -> None:
    env = evil_env(tmp_path)
    path, out = tmp_path / "s.toml", tmp_path / "run"
    path.write_text(to_toml(PAPER.with_policy("evilpol:f")))
    ran = swarm("simulate", str(path), "--out", str(out), "--quiet", env=env)
    assert ran.returncode == 0, ran.stderr
    assert (tmp_path / "marker").exists()  # running it imports it, as documented
    (tmp_path / "marker").unlink()
    for args in (["review", str(out)], ["review", str(out / "session.rrd")],
                 ["figures", str(out)]):
        result = swarm(*args, env=env)
        assert result.returncode == 0, result.stderr
        assert not (tmp_path / "marker").exists(), args


def test_viz_start_record_does_not_import_the_policy(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from rangeswarm.viz.process import Listener
    from rangeswarm.wire.telemetry import StartRecord

    env = evil_env(tmp_path)
    monkeypatch.setenv("MARKER_FILE", env["MARKER_FILE"])
    monkeypatch.syspath_prepend(env["PYTHONPATH"])
    args = argparse.Namespace(run="r1", record=str(tmp_path / "x.rrd"), no_record=False,
                              live=False, viewer=None)
    listener = Listener(args)
    try:
        listener.handle(StartRecord("r1", to_toml(PAPER.with_policy("evilpol:f"))).to_wire())
        assert listener.recorder is not None
        assert listener.recorder.scenario.policy == "evilpol:f"
    finally:
        listener.close()
    assert not (tmp_path / "marker").exists()
    assert "evilpol" not in sys.modules
