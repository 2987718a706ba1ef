"""Damaged run files never pass for data (docs/formats.md): random bit flips and
truncations of steps.bin and trace.npz. `swarm review` and `swarm figures` (both read a
run directory with viz.figures.load_trace) report exactly the steps before the first
damaged record, with one warning line, or refuse in one line (exit 2): never a value from a
damaged record."""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from emu_helpers import run_in_process
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rangeswarm.cli.main import main
from rangeswarm.engine.steplog import LOG_NAME, MAGIC, read_log, record_dtype
from rangeswarm.runs.trace import ARRAYS, RunDirError, Trace, save_run
from rangeswarm.spec.scenario import PAPER, to_toml
from rangeswarm.viz.figures import FIGURES, load_trace

S = replace(PAPER, steps=20)
HEADER = len(MAGIC) + 8
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
# up to four bit flips anywhere, and maybe a cut: offsets taken modulo the file's length
DAMAGE = st.tuples(st.lists(st.tuples(st.integers(0, 1 << 30), st.integers(0, 7)),
                            max_size=4),
                   st.one_of(st.none(), st.integers(0, 1 << 30)))


@pytest.fixture(scope="module")
def intact(tmp_path_factory: pytest.TempPathFactory) -> tuple[Trace, bytes, bytes]:
    """The reference trace of a 20-step run, its steps.bin and its trace.npz."""
    run = tmp_path_factory.mktemp("intact")
    run_in_process(S, run)
    log = read_log(run)
    assert log.damage is None and log.trace.steps == S.steps
    save_run(log.trace, run)
    return log.trace, (run / LOG_NAME).read_bytes(), (run / "trace.npz").read_bytes()


def damaged(raw: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    out = bytearray(raw)
    for at, bit in flips:
        out[at % len(out)] ^= 1 << bit
    return bytes(out if cut is None else out[:cut % (len(out) + 1)])


def first_change(raw: bytes, bad: bytes) -> int:
    """The offset of the first byte of ``bad`` that is not ``raw``'s (its length if it is
    a prefix of ``raw``, or ``len(raw)`` if equal)."""
    diff = [i for i, (a, b) in enumerate(zip(raw, bad, strict=False)) if a != b]
    return diff[0] if diff else len(bad)


def record_ends(trace: Trace) -> list[int]:
    """The offset in steps.bin at which each step's record ends."""
    size = record_dtype(S.n).itemsize + 4  # fixed part, then the keys, then the CRC-32
    counts = trace.delivered_sparse().counts
    return list(HEADER + np.cumsum(size + 8 * counts))


def prefix(trace: Trace, k: int) -> Trace:
    """The first k steps of ``trace``."""
    arrays = {name: getattr(trace, name)[:k + 1 if name == "positions" else k]
              for name in ARRAYS}
    return Trace(scenario=trace.scenario, **arrays)


def review(run: Path) -> tuple[int, str, list[str]]:
    """`swarm review RUN --json` in this process: status, stdout, stderr lines."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["review", str(run), "--json"])
    return status, out.getvalue(), err.getvalue().strip().splitlines()


def same(a: Trace, b: Trace) -> bool:
    return a.steps == b.steps and all(
        np.array_equal(getattr(a, n), getattr(b, n), equal_nan=True) for n in ARRAYS)


@SETTINGS
@given(damage=DAMAGE)
def test_a_damaged_step_log_gives_its_intact_steps_or_one_line(
        intact: tuple[Trace, bytes, bytes], damage: tuple[list[tuple[int, int]], int | None]
) -> None:
    reference, raw, _ = intact
    bad = damaged(raw, *damage)
    where = first_change(raw, bad)
    ends = record_ends(reference)
    whole = sum(end <= where for end in ends)  # records before the first changed byte
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp)
        (run / "scenario.toml").write_text(to_toml(S))
        (run / LOG_NAME).write_bytes(bad)
        warnings: list[str] = []
        try:
            trace = load_trace(run, warnings.append)
        except RunDirError as exc:
            assert where < HEADER or (whole == 0 and len(bad) > HEADER), (where, exc)
            status, out, err = review(run)
            assert status == 2 and len(err) == 1 and out == "", err
            return
        status, out, err = review(run)
    assert where >= HEADER
    assert trace.steps == whole and same(trace, prefix(reference, whole))
    assert status == 0 and json.loads(out) == json.loads(json.dumps(trace.summary()))
    torn = len(bad) > (ends[whole - 1] if whole else HEADER)  # bytes after the intact ones
    note = f"{run / LOG_NAME} is damaged at step {whole}; the first {whole} steps are intact"
    assert warnings == ([note] if torn else [])
    assert err == ([f"swarm: warning: {note}"] if torn else [])


@SETTINGS
@given(damage=DAMAGE, with_log=st.booleans())
def test_a_damaged_trace_file_is_refused_or_replaced_by_the_step_log(
        intact: tuple[Trace, bytes, bytes], damage: tuple[list[tuple[int, int]], int | None],
        with_log: bool) -> None:
    """A trace.npz with flipped bits or cut short: its values are never used (each zip
    member's CRC-32 is checked); steps.bin is read instead, else one line, exit 2."""
    reference, log, raw = intact
    bad = damaged(raw, *damage)
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp)
        (run / "scenario.toml").write_text(to_toml(S))
        (run / "trace.npz").write_bytes(bad)
        if with_log:
            (run / LOG_NAME).write_bytes(log)
        warnings: list[str] = []
        try:
            trace = load_trace(run, warnings.append)
        except RunDirError:
            assert not with_log
            status, out, err = review(run)
            assert status == 2 and len(err) == 1 and "trace.npz" in err[0], err
            return
        status, out, err = review(run)
    assert same(trace, reference)  # whichever file it came from, every value is intact
    assert status == 0 and json.loads(out) == json.loads(json.dumps(reference.summary()))
    assert len(err) == len(warnings) <= 1
    if warnings:
        assert "trace.npz" in warnings[0] and "reading steps.bin instead" in warnings[0]


def test_figures_of_a_damaged_step_log_draw_the_intact_steps(
        intact: tuple[Trace, bytes, bytes], tmp_path: Path) -> None:
    """One flipped bit in step 7's energy: figures exits 0 with the warning; before, the
    value was drawn (and review summed it into the total energy)."""
    reference, raw, _ = intact
    at = record_ends(reference)[6] + record_dtype(S.n).fields["energy"][1]  # type: ignore[index]
    (tmp_path / "scenario.toml").write_text(to_toml(S))
    (tmp_path / LOG_NAME).write_bytes(damaged(raw, [(at + 7, 6)], None))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["figures", str(tmp_path)])
    assert status == 0 and len(out.getvalue().splitlines()) == len(FIGURES)
    assert err.getvalue() == (f"swarm: warning: {tmp_path / LOG_NAME} is damaged at step 7; "
                              "the first 7 steps are intact\n")
    assert load_trace(tmp_path, lambda _: None).steps == 7


def test_a_step_log_of_the_format_without_checksums_is_refused(
        intact: tuple[Trace, bytes, bytes], tmp_path: Path) -> None:
    _, raw, _ = intact
    (tmp_path / "scenario.toml").write_text(to_toml(S))
    (tmp_path / LOG_NAME).write_bytes(b"RSWSTEP4" + raw[len(MAGIC):])
    status, _, err = review(tmp_path)
    assert status == 2 and len(err) == 1 and "RSWSTEP4" in err[0] and "older" in err[0]
