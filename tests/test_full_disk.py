"""A file that cannot be written (docs/runs.md, "A full disk"): `swarm simulate` and `swarm
run` exit 1 with one line naming the file and what was kept, leave no partial file (nor a
temporary one), and review and figures read what is there.

Two ways to fill the disk: a file-size limit (RLIMIT_FSIZE: every write beyond it fails
with EFBIG, in any environment) and a real small tmpfs, which needs root (marked
``system("tmpfs")``: skipped with a one-line reason elsewhere)."""

from __future__ import annotations

import resource
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from rangeswarm.runs.trace import load_run

ROOT = Path(__file__).resolve().parents[1]


def limited(size: int) -> Callable[[], None]:
    """A preexec_fn: files of this process tree may not grow beyond ``size`` bytes (Python
    ignores SIGXFSZ, so a write beyond it fails with EFBIG instead of killing)."""
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return apply


def swarm(*args: str, preexec: Callable[[], None] | None = None
          ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rangeswarm.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=600, preexec_fn=preexec)


def one_line_write_error(result: subprocess.CompletedProcess[str], name: str) -> str:
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode == 1, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"cannot write {name}" in lines[0], result.stderr
    assert "; kept: " in lines[0]
    return lines[0]


def no_partial_files(run: Path) -> None:
    """No temporary file is left, and every derived file there is whole."""
    assert not [p for p in run.rglob("*") if p.name.endswith(".tmp")], list(run.iterdir())
    if (run / "trace.npz").exists():
        load_run(run)  # whole: readable


def test_simulate_with_no_room_for_its_trace(tmp_path: Path) -> None:
    out = tmp_path / "s"
    result = swarm("simulate", "paper", "--quiet", "--no-record", "--out", str(out),
                   preexec=limited(4096))  # scenario.toml fits, trace.npz (17 kB) does not
    line = one_line_write_error(result, str(out / "trace.npz"))
    assert line.endswith(f"kept: {out}: scenario.toml")
    assert sorted(p.name for p in out.iterdir()) == ["scenario.toml"]  # no partial one


@pytest.mark.integration
def test_run_whose_step_log_fills_the_disk(tmp_path: Path) -> None:
    """steps.bin stops at a whole record (the failed one is cut off), trace.npz and
    summary.json of those steps are written, and review reads them."""
    out = tmp_path / "r"
    result = swarm("run", "paper", "--quiet", "--no-record", "--out", str(out),
                   preexec=limited(40_000))  # steps.bin needs 175 kB, trace.npz 17 kB
    line = one_line_write_error(result, str(out / "steps.bin"))
    from rangeswarm.engine.steplog import read_log

    log = read_log(out)
    assert log.damage is None and 0 < log.trace.steps < 400
    assert f"steps.bin ({log.trace.steps} steps)" in line
    no_partial_files(out)
    reviewed = swarm("review", str(out))
    assert reviewed.returncode == 0, reviewed.stderr
    assert f"partial run: {log.trace.steps} of 400 steps" in reviewed.stdout


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 96 kB tmpfs mounted for the test (root)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mount)],
                   check=True, capture_output=True, timeout=60)
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False, capture_output=True, timeout=60)


@pytest.mark.integration
@pytest.mark.system("tmpfs")
def test_run_on_a_full_disk(small_disk: Path) -> None:
    """ENOSPC itself: before, `swarm run` exited 1 with OSError tracebacks, no summary.json
    and sometimes a 0-byte trace.npz that made figures fail."""
    out = small_disk / "r"
    result = swarm("run", "paper", "--quiet", "--no-record", "--out", str(out))
    line = one_line_write_error(result, str(out))
    assert "No space left on device" in line
    no_partial_files(out)
    from rangeswarm.engine.steplog import read_log

    steps = read_log(out).trace.steps
    assert 0 < steps < 400
    reviewed = swarm("review", str(out))
    assert reviewed.returncode == 0, reviewed.stderr
    assert f"partial run: {steps} of 400 steps" in reviewed.stdout
    drawn = swarm("figures", str(out), "--out", str(small_disk.parent / "figures"))
    assert drawn.returncode == 0, drawn.stderr


@pytest.mark.system("tmpfs")
def test_simulate_on_a_full_disk(small_disk: Path) -> None:
    """The recording does not fit either: its file is removed, the rest is whole."""
    (small_disk / "ballast").write_bytes(b"\0" * 60_000)
    out = small_disk / "s"
    result = swarm("simulate", "paper", "--quiet", "--out", str(out))
    one_line_write_error(result, str(out))
    no_partial_files(out)
    assert not (out / "session.rrd").exists()
