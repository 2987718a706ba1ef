"""Fuzz the swarm command line (hypothesis over arguments and scenario files): every
invocation exits 0, or exits 2 with exactly one line on stderr; nothing else escapes.

Bounded on purpose: scenario files have at most 4 agents and either few steps (<= 30) or
absurdly many (>= 1e11, which must be refused before anything is allocated), or are the
built-in paper (400 steps); `swarm run`
never starts the emulator here (a stand-in checks the sizes it would get and runs the
simulator instead). Among the inputs: arrays nested up to 6000 deep, non-UTF-8 scenario
and sweep files, viewer URLs that are not (`--connect`), empty paths, and outputs naming
an existing file or a device (`--record /dev/full`, `figures --out FILE`).
"""

from __future__ import annotations

import contextlib
import gc
import io
import json
import math
import tempfile
import warnings
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from rangeswarm.cli.main import main
from rangeswarm.engine.sim import simulate
from rangeswarm.runs.trace import save_run
from rangeswarm.spec.scenario import PAPER

SMALL_STEPS = st.integers(-2, 30)
HUGE = st.sampled_from([10**11, 10**14, 2**62, 2**63, 10**30])
NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -1.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 3.5, 1e200, -0.0]),
    st.integers(-3, 5),
)
POLICY = st.sampled_from(["alg1", "lemma", "fixed", "safe", "os:system", ":", "x:", ":y",
                          "rangeswarm.model.policies:PlanInput", "rangeswarm.model.policies:nope",
                          "os.path:join", "no.such.module:f", "rangeswarm.model.policies:alg1",
                          "bogus", "", "a b:c", "json:loads"])
ODD = st.one_of(st.text(max_size=8), st.booleans(), st.lists(st.integers(-2, 5), max_size=3),
                st.just({"a": 1}))


def maybe(value: st.SearchStrategy[Any], odd: float = 0.15) -> st.SearchStrategy[Any]:
    """Mostly ``value``, sometimes a value of the wrong kind."""
    return st.one_of(value, value, value, value, ODD) if odd else value


SEND = st.one_of(
    st.fixed_dictionaries({"every": maybe(st.integers(-1, 4))},
                          optional={"offset": st.one_of(st.integers(-1, 40), HUGE)}),
    st.fixed_dictionaries({"at": st.lists(st.one_of(st.integers(-1, 40), HUGE), max_size=5)}),
    st.fixed_dictionaries({"random": st.lists(st.one_of(st.integers(-1, 6), HUGE), min_size=0,
                                              max_size=3)}),
    ODD,
)
AGENT = st.fixed_dictionaries(
    {"position": maybe(st.lists(NUMBER, min_size=2, max_size=2)), "range": maybe(NUMBER)},
    optional={"send": SEND, "name": maybe(st.text(max_size=6)),
              "drift": NUMBER, "colour": st.just(1)},
)
CRASH = st.fixed_dictionaries({"agent": st.integers(-1, 5), "step": st.integers(-1, 40)},
                              optional={"restart": st.integers(-1, 45)})
STEPS = st.one_of(SMALL_STEPS, SMALL_STEPS, HUGE, ODD)
SCENARIO_FIELDS: dict[str, st.SearchStrategy[Any]] = {
    "steps": STEPS,
    "T": maybe(NUMBER),
    "name": st.one_of(st.text(max_size=12), st.sampled_from(["../../x", "/etc", ".."])),
    "gamma": maybe(NUMBER),
    "seed": st.one_of(st.integers(-2, 5), HUGE),
    "tolerance": NUMBER,
    "agents": st.one_of(st.lists(AGENT, min_size=0, max_size=4), ODD),
    "energy": st.fixed_dictionaries({}, optional={"epsilon": NUMBER, "alpha": NUMBER}),
    "policy": st.fixed_dictionaries({"range": maybe(POLICY)}),
    "allow": st.fixed_dictionaries({}, optional={"any_alpha": maybe(st.booleans()),
                                                 "no_spanning_tree": st.booleans()}),
    "faults": st.fixed_dictionaries({}, optional={"loss": NUMBER,
                                                  "crash": st.lists(CRASH, max_size=2)}),
}
SCENARIO = st.fixed_dictionaries(
    {"steps": STEPS, "T": SCENARIO_FIELDS["T"]},
    optional={k: v for k, v in SCENARIO_FIELDS.items() if k not in ("steps", "T")},
)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"


def toml_text(doc: dict[str, Any]) -> str:
    lines, tables = [], []
    for k, v in doc.items():
        if k == "agents" and isinstance(v, list) and v and all(isinstance(a, dict) for a in v):
            tables += ["[[agents]]\n" + "".join(f"{a} = {toml_value(x)}\n"
                                                for a, x in agent.items()) for agent in v]
        elif k == "faults" and isinstance(v, dict):
            body = "".join(f"{a} = {toml_value(x)}\n" for a, x in v.items() if a != "crash")
            tables.append("[faults]\n" + body)
            tables += ["[[faults.crash]]\n" + "".join(f"{a} = {toml_value(x)}\n"
                                                      for a, x in c.items())
                       for c in v.get("crash", [])]
        else:
            lines.append(f"{k} = {toml_value(v)}")
    return "\n".join(lines) + "\n\n" + "\n".join(tables)


VALID_SEND = st.sampled_from([{"every": 1}, {"every": 2, "offset": 1}, {"at": [0, 3, 9]},
                              {"random": [1, 3]}, {"random": [2, 2], "offset": 1}])
PAPER_AGENTS = [([2.0, 2.0], 3.5), ([1.4, 3.2], 2.5), ([3.7, 5.2], 1.5), ([4.5, 4.3], 1.4)]
VALID = st.fixed_dictionaries({
    "name": st.sampled_from(["paper", "../../x", "a/b", "é"]),
    "steps": st.integers(1, 30), "T": st.sampled_from([0.05, 0.1, 0.2]),
    "seed": st.integers(0, 5),
    "policy": st.fixed_dictionaries({"range": st.sampled_from(["alg1", "lemma", "fixed",
                                                                "safe"])}),
    "agents": st.lists(VALID_SEND, min_size=4, max_size=4).map(
        lambda sends: [{"position": pos, "range": d, "send": send}
                       for (pos, d), send in zip(PAPER_AGENTS, sends, strict=True)]),
})
MUTATION = st.dictionaries(st.sampled_from(sorted({"steps", "T", "name", "gamma", "seed",
                                                   "tolerance", "agents", "energy", "policy",
                                                   "allow", "faults", "extra"})),
                           st.just(None), max_size=2)


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    """A valid scenario (4 agents, <= 30 steps) with up to two keys given fuzzed values."""
    doc = draw(VALID)
    for k in draw(MUTATION):
        if k == "extra":
            doc["colour"] = 1
        else:
            doc[k] = draw(SCENARIO_FIELDS[k])
    return doc


FILE_BODY = st.one_of(
    mutated().map(toml_text).map(str.encode),
    mutated().map(toml_text).map(str.encode),
    mutated().map(toml_text).map(str.encode),
    SCENARIO.map(toml_text).map(str.encode),
    st.binary(max_size=40),
    st.text(max_size=40).map(str.encode),
    st.sampled_from([b"\xff\xfe", b"steps = 10\nT = [", b"", b"[[agents]]\n",
                     b"trials = 1\nagents = 3\nname = \"caf\xe9\"\n"]),
    st.integers(1, 6000).map(  # arrays nested up to 6000 deep
        lambda depth: b"steps = 10\nT = 0.1\nx = " + b"[" * depth + b"]" * depth + b"\n"),
)
SCENARIO_ARG = st.sampled_from(["@file"] * 6 + ["paper", "nope", "@dir", "@out"])
OUT = st.sampled_from(["@fresh"] * 4 + ["@out", "@file", "@dir", ""])
INT_TEXT = st.one_of(st.integers(0, 6).map(str), st.integers(0, 6).map(str),
                     st.integers(-3, 6).map(str), HUGE.map(str),
                     st.sampled_from(["x", "1.5", "", "nan", "1e3", "-0"]))
SMALL_TEXT = st.one_of(st.integers(1, 30).map(str), st.integers(1, 30).map(str),
                       st.integers(-3, 30).map(str), HUGE.map(str),
                       st.sampled_from(["x", "1.5", ""]))
FLOAT_TEXT = st.sampled_from(["0.05"] * 6 + ["0", "nan", "0.5", "-1", "inf", "1", "x",
                                              "1e-300"])
SCHEDULE = st.sampled_from(["sync", "sync", "random:1-3", "random:1-3",
                            "at:1-99999999999999999999", "periodic:2-2", "bursty:1-2",
                            "at:0-1", "weird", "random:3-1", "at:1-", ""])
RUN_FLAGS = st.lists(st.sampled_from(
    [["--no-record"], ["--no-record"], ["--quiet"], ["--force"], ["--force"],
     ["--record", "@dir"],
     ["--record", "@rec"], ["--policy", "lemma"], ["--policy", "os:system"],
     ["--record", "@file"], ["--record", "/dev/full"], ["--record", "@nowhere"],
     ["--record", ""], ["--connect", "not a url"], ["--connect", "rerun+http://:1/proxy"],
     ["--connect", "http://127.0.0.1:9876"],
     ["--clock", "realtime"], ["--speed", "0"], ["--drift", "0.1"], ["--auth"],
     ["--agents-per-process", "0"], ["--agents-per-process", "2"], ["--bogus"]]),
    max_size=4)

COMMAND = st.one_of(
    st.tuples(st.sampled_from(["simulate", "run"]), SCENARIO_ARG, OUT, RUN_FLAGS).map(
        lambda t: [t[0], t[1], "--out", t[2], "--no-record", "--quiet",
                   *[x for f in t[3] for x in f]]),
    st.tuples(SCENARIO_ARG).map(lambda t: ["scenario", "show", t[0]]),
    st.tuples(st.sampled_from(["@run", "@run", "@out", "@file", "@dir", "@rec", "nope"]),
              st.booleans()).map(lambda t: ["review", t[0], *(["--json"] if t[1] else [])]),
    st.tuples(st.sampled_from(["@file", "@dir", "nope", "@file", "@dir", "@run", "@out"]),
              st.sampled_from([[], [], ["--out", "@file"], ["--out", ""], ["--out", "@dir"]])
              ).map(lambda t: ["figures", t[0], *t[1]]),
    st.tuples(st.one_of(st.integers(1, 6).map(str), st.integers(1, 6).map(str),
                        st.sampled_from(["100000000", "x", "0", "-1"])),
              INT_TEXT, SCHEDULE, SMALL_TEXT, FLOAT_TEXT, FLOAT_TEXT,
              st.one_of(st.sampled_from(["alg1", "safe"]), POLICY),
              st.sampled_from(["@new", "@new", "-", "@fresh", "@dir", "@file"])).map(
        lambda t: ["scenario", "random", "--agents", t[0], "--seed", t[1], "--schedule", t[2],
                   "--steps", t[3], "--T", t[4], "--gamma", "1" if t[5] == "0.05" else t[5],
                   "--policy", t[6] or "alg1",
                   "--out", t[7]]),
    st.tuples(st.one_of(st.integers(2, 5).map(str), st.integers(2, 5).map(str),
                        st.sampled_from(["100000", "x", "0", "1"])),
              st.sampled_from(["1", "2", "1", "2", "0", "-1", "x"]), SCHEDULE, SMALL_TEXT,
              INT_TEXT, st.sampled_from(["fixed,lemma", "alg1", "fixed,lemma", "alg1", "",
                                         ",", "os:system", "bogus"]),
              OUT).map(
        lambda t: ["stress", "--agents", t[0], "--trials", t[1], "--schedule", t[2],
                   "--steps", t[3], "--seed", t[4], "--policies", t[5], "--out", t[6],
                   "--quiet"]),
    st.tuples(OUT).map(lambda t: ["stress", "--sweep", "@file", "--out", t[0], "--quiet"]),
    st.lists(st.sampled_from(["simulate", "run", "--out", "-x", "paper", "stress", "scenario",
                              "--help", "--policy", ""]), max_size=3),
)


def fake_emulate(scenario: Any, out: Path, *args: Any, **kw: Any) -> Any:
    """Stands in for the emulator: refuses sizes a fuzzed run must never reach, simulates."""
    assert scenario.n <= 4 and scenario.steps <= 400, (scenario.n, scenario.steps)
    trace = simulate(scenario)
    none = {"count": 0}  # the real-time clock's own summary keys
    save_run(trace, Path(out), {"engine": "fake emulator", "latency_ms": none,
                                "delivery_latency_ms": none, "fault_counts": {}})
    return trace


def resolve_args(args: list[str], root: Path, body: bytes) -> list[str]:
    scenario, run_dir, directory = root / "s.toml", root / "out", root / "dir"
    scenario.write_bytes(body)
    directory.mkdir(exist_ok=True)
    run_dir.mkdir(exist_ok=True)
    (run_dir / "scenario.toml").write_bytes(body)
    (run_dir / "steps.bin").write_bytes(body[:30])
    names = {"@file": scenario, "@out": run_dir, "@dir": directory, "@rec": root / "x.rrd",
             "@fresh": root / "fresh" / "new", "@new": root / "new.toml", "@run": root / "run",
             "@nowhere": root / "no" / "such" / "dir.rrd"}
    if "@run" in args:  # a real run directory
        save_run(simulate(PAPER), root / "run", {"engine": "simulator"})
    return [str(names[a]) if a in names else a for a in args]


@pytest.mark.timeout(300)
@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(args=COMMAND, body=FILE_BODY)
def test_cli_exits_0_or_2_with_one_line(args: list[str], body: bytes,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import rangeswarm.channel.emulator

    monkeypatch.setattr(rangeswarm.channel.emulator, "emulate", fake_emulate)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        argv = resolve_args(args, root, body)
        out, err = io.StringIO(), io.StringIO()
        gc.collect()  # what earlier examples left warns now, not inside this call
        with contextlib.chdir(root), contextlib.redirect_stdout(out), \
                contextlib.redirect_stderr(err), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                status = main(argv)
            except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
                status = int(exc.code or 0)
    lines = err.getvalue().strip().splitlines()
    event(f"{' '.join(args[:2]) if args else '(none)'}: exit {status}")
    assert status in (0, 2), (argv, status, err.getvalue())
    if status == 2:
        assert len(lines) == 1 and not caught, (argv, err.getvalue(), [
            (w.category.__name__, str(w.message), w.filename, w.lineno) for w in caught])
