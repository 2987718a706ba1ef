"""The ``swarm`` command line: one subcommand per job, one clear message per error."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from rangeswarm.generate import SCHEDULE_KINDS, ScheduleKindError, random_scenario
from rangeswarm.policies import PolicyError, resolve
from rangeswarm.progress import ProgressBar
from rangeswarm.scenario import BUILTIN, Scenario, ScenarioError, load, to_toml
from rangeswarm.trace import format_summary, save_run
from viz.commands import add_commands, observer_args, record_trace
from viz.options import VizError, add_record_options, wants_recording

USER_ERRORS = (ScenarioError, PolicyError, ScheduleKindError, FileNotFoundError,
               NotADirectoryError, PermissionError, VizError)


class CommandError(Exception):
    """A user-facing failure of a command: printed as one line, exit status 2."""


def default_run_dir(name: str, kind: str) -> Path:
    """runs/<scenario>-<kind>-<UTC timestamp> (unique per second)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return Path("runs") / f"{name}-{kind}-{stamp}"


def scenario_and_run_dir(args: argparse.Namespace, kind: str) -> tuple[Scenario, Path]:
    """The scenario of a run command (with --policy applied) and its run directory."""
    scenario = load(args.scenario)
    if args.policy:
        resolve(args.policy)
        scenario = scenario.with_policy(args.policy)
    return scenario, Path(args.out) if args.out else default_run_dir(scenario.name, kind)


def add_run_arguments(p: argparse.ArgumentParser, kind: str, scenario_help: str) -> None:
    """SCENARIO, --out, --policy, --quiet and the recording options of a run command."""
    p.add_argument("scenario", help=scenario_help)
    p.add_argument("--out", help=f"run directory (default runs/<name>-{kind}-<time>)")
    p.add_argument("--policy", help="override the scenario's range policy")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_record_options(p)


def cmd_simulate(args: argparse.Namespace) -> int:
    from rangeswarm.sim import simulate

    scenario, out = scenario_and_run_dir(args, "sim")
    trace = simulate(scenario, ProgressBar("simulate", enabled=not args.quiet))
    save_run(trace, out, {"engine": "simulator"})
    recording = record_trace(trace, out.name, args, out)
    print(format_summary(trace.summary()))
    print(f"run directory: {out}" + (f" (recording {recording})" if recording else ""))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from channel.emulator import EmulationError, Interrupted, emulate

    if args.clock == "realtime":
        return cmd_run_realtime(args)
    if args.speed is not None or args.drift is not None:
        raise CommandError("--speed and --drift need --clock realtime")
    scenario, out = scenario_and_run_dir(args, "emu")
    observer = observer_args(args, out) if wants_recording(args) else None
    if args.agents_per_process > 1 and (args.auth or scenario.faults.crashes):
        raise CommandError("--agents-per-process > 1 works without --auth and without crash "
                           "faults (both act on one agent's process)")
    try:
        trace = emulate(scenario, out, quiet=args.quiet, observer=observer, auth=args.auth,
                        tls=args.tls, agents_per_process=args.agents_per_process,
                        bundle=args.bundle)
    except Interrupted as exc:
        if exc.trace is not None:
            print(format_summary(exc.trace.summary()))
        print(f"run directory: {out} (partial)")
        print(f"swarm: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except EmulationError as exc:
        raise CommandError(f"{exc}\n(completed steps kept in {out})") from exc
    print(format_summary(trace.summary()))
    recording = " (recording " + observer[1] + ")" if observer and observer[0] == "--record" \
        else ""
    print(f"run directory: {out}{recording}")
    return 0


def cmd_run_realtime(args: argparse.Namespace) -> int:
    """`swarm run --clock realtime`: channel.realtime (docs/emulator.md, "Real-time clock")."""
    from channel.emulator import EmulationError, Interrupted
    from channel.realtime import check_drift, emulate_realtime

    scenario, out = scenario_and_run_dir(args, "rt")
    if args.agents_per_process > 1:
        raise CommandError("--clock realtime works without --agents-per-process "
                           "(not implemented)")
    observer = observer_args(args, out) if wants_recording(args) else None
    speed = 1.0 if args.speed is None else args.speed
    try:  # --drift overrides the scenario's agents[i].drift
        drift = check_drift(args.drift, scenario.n) if args.drift else None
    except ValueError as exc:
        raise CommandError(f"--{exc}") from None
    try:
        trace = emulate_realtime(scenario, out, speed=speed, drift=drift, quiet=args.quiet,
                                 observer=observer, tls=args.tls, auth=args.auth)
    except Interrupted as exc:
        print(f"run directory: {out} (partial)")
        print(f"swarm: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except EmulationError as exc:
        raise CommandError(f"{exc}\n(completed steps kept in {out})") from exc
    summary = json.loads((out / "summary.json").read_text())
    print(format_summary(trace.summary()))
    lat = summary["latency_ms"]
    if lat["count"]:
        print(f"report latency ms: p50 {lat['p50']:.3f}  p90 {lat['p90']:.3f}  "
              f"p99 {lat['p99']:.3f}  ({lat['count']} reports)")
    lat = summary["delivery_latency_ms"]
    if lat["count"] and (scenario.faults.latency or scenario.faults.jitter):
        print(f"delivery latency ms (held by the latency fault): p50 {lat['p50']:.3f}  "
              f"p90 {lat['p90']:.3f}  p99 {lat['p99']:.3f}  ({lat['count']} deliveries)")
    counts = {k: v for k, v in summary["fault_counts"].items() if v}
    if counts:
        print("faults: " + ", ".join(f"{k} {v}" for k, v in counts.items())
              + f" (events in {out / 'events.jsonl'})")
    recording = " (recording " + observer[1] + ")" if observer and observer[0] == "--record" \
        else ""
    print(f"run directory: {out}{recording}")
    return 0


def drift_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected D or D0,D1,..., got {text!r}") from None


def positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < x < float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return x


def cmd_scenario_random(args: argparse.Namespace) -> int:
    resolve(args.policy)
    scenario = random_scenario(
        agents=args.agents, seed=args.seed, schedule=args.schedule, policy=args.policy,
        steps=args.steps, T=args.T, gamma=args.gamma, name=args.name,
    )
    text = to_toml(scenario)
    if args.out in (None, "-"):
        sys.stdout.write(text)
    else:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}: {scenario.n} agents, schedule {args.schedule}, "
              f"policy {scenario.policy}, T = {scenario.T:g}")
    return 0


def cmd_scenario_show(args: argparse.Namespace) -> int:
    sys.stdout.write(to_toml(load(args.scenario)))
    return 0


def cmd_stress(args: argparse.Namespace) -> int:
    import importlib

    from rangeswarm.generate import parse_kind
    from rangeswarm.stress import (
        StressConfig,
        emulate_trials,
        format_table,
        run_stress,
        write_outputs,
        write_reproducers,
    )

    parse_kind(args.schedule)
    policies = tuple(p.strip() for p in args.policies.split(",") if p.strip())
    if not policies:
        raise CommandError("--policies: give at least one policy")
    for p in policies:
        resolve(p)
    emulate = None
    if args.emulate:
        try:
            emulate = importlib.import_module("channel").emulate
        except (ImportError, AttributeError) as exc:
            raise CommandError(f"--emulate needs the Zenoh emulator (channel.emulate), which "
                               f"is not available here: {exc}") from exc
    cfg = StressConfig(agents=args.agents, trials=args.trials, schedule=args.schedule,
                       policies=policies, steps=args.steps, seed=args.seed)
    out = Path(args.out) if args.out else default_run_dir(f"stress-n{args.agents}", "stress")
    result = run_stress(cfg, ProgressBar("stress", enabled=not args.quiet, unit="trials"),
                        keep=args.emulate or 0)
    write_reproducers(result, out)
    write_outputs(result, out)
    print(format_table(result))
    extra = {}
    if emulate is not None:
        try:
            extra["emulate"] = emulate_trials(result, out, args.emulate, emulate)
        except RuntimeError as exc:  # channel.EmulationError: a child failed
            raise CommandError(f"the emulator failed: {exc}") from exc
        write_outputs(result, out, extra)
    lossy = sum(r.reproducer is not None for r in result.trials)
    if lossy:
        print(f"{lossy} lossy run(s) saved as reproducers in {out / 'reproducers'}")
    print(f"results: {out / 'stress.json'}, {out / 'summary.csv'}, {out / 'trials.csv'}")
    if emulate is not None:
        bad = [r for r in extra["emulate"] if not r["ok"]]
        print(f"emulator: {len(extra['emulate']) - len(bad)} of {len(extra['emulate'])} runs "
              "agree with the simulator to 1e-9")
        if bad:
            first = bad[0]
            raise CommandError(f"emulator disagrees with the simulator on trial "
                               f"{first['trial']} policy {first['policy']}: "
                               f"{first['differences'][0]}")
    return 0


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="rangeswarm: consensus with variable communication ranges, simulated "
        "and emulated over Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    builtins = ", ".join(sorted(BUILTIN))
    scenario_help = f"a scenario TOML file or a built-in name ({builtins})"

    p = sub.add_parser("simulate", help="run the vectorized reference simulator",
                       description="Run SCENARIO in the reference simulator and write its run "
                       "directory (scenario.toml, trace.npz, summary.json, session.rrd).")
    add_run_arguments(p, "sim", scenario_help)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("run", help="run the Zenoh emulator (processes of 1 or M agents)",
                       description="Run SCENARIO on real processes: a channel process hosting "
                       "the Zenoh router on loopback and one process per agent. Writes the run "
                       "directory as steps complete; Ctrl-C keeps what was done.")
    add_run_arguments(p, "emu", scenario_help)
    p.add_argument("--auth", action="store_true",
                   help="Zenoh username/password per process (generated per run) and access "
                   "control: each agent may publish only under its own report key")
    p.add_argument("--tls", action="store_true",
                   help="TLS on the loopback endpoint, with a certificate made for the run")
    p.add_argument("--agents-per-process", type=positive_int, default=1, metavar="M",
                   help="pack M agents into each agent process (default 1: one process per "
                   "agent)")
    p.add_argument("--bundle", action=argparse.BooleanOptionalAction, default=True,
                   help="packed processes send one bundled report and get one bundled "
                   "delivery per step (default on; --no-bundle: one message per agent)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default: equals `simulate`) or realtime: every agent on "
                   "its own wall-clock timer, no barrier (docs/emulator.md)")
    p.add_argument("--speed", type=positive_float, default=None, metavar="X",
                   help="realtime: step period T / X seconds (default 1)")
    p.add_argument("--drift", type=drift_list, default=None, metavar="D[,D...]",
                   help="realtime: relative clock drift, one value or one per agent, each in "
                   "(-0.5, 0.5): agent i's period is (T / X) * (1 + D_i) (overrides the "
                   "scenario's agents[i].drift)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("scenario", help="generate or show scenarios",
                       description="Generate or show scenario files.")
    ssub = p.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    r = ssub.add_parser("random", help="write a random scenario with a connected initial graph",
                        description="Write a random valid scenario whose initial graph has a "
                        "directed spanning tree.")
    r.add_argument("--agents", type=positive_int, required=True, help="team size N")
    r.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    r.add_argument("--schedule", default="sync",
                   help=f"send schedule kind: {', '.join(SCHEDULE_KINDS)} (default sync)")
    r.add_argument("--policy", default="alg1", help="range policy (default alg1)")
    r.add_argument("--steps", type=positive_int, default=300, help="steps K (default 300)")
    r.add_argument("--T", type=float, default=None,
                   help="sampling period (default min(0.1, 0.5/N))")
    r.add_argument("--gamma", type=float, default=1.0, help="control bound (default 1.0)")
    r.add_argument("--name", default=None, help="scenario name")
    r.add_argument("--out", default=None, help="output file (default: stdout)")
    r.set_defaults(func=cmd_scenario_random)
    s = ssub.add_parser("show", help="print a scenario (e.g. a built-in) as TOML")
    s.add_argument("scenario", help=scenario_help)
    s.set_defaults(func=cmd_scenario_show)

    p = sub.add_parser("stress", help="run random scenarios through every policy",
                       description="Generate TRIALS random scenarios with a connected initial "
                       "graph, run every policy on each (batched simulator), report lost "
                       "edges, consensus and energy per policy, and save every lossy trial as a "
                       "replayable scenario file (docs/stress.md).")
    p.add_argument("--agents", type=positive_int, required=True, help="team size N")
    p.add_argument("--trials", type=positive_int, required=True, help="number of scenarios B")
    p.add_argument("--schedule", default="random:1-5",
                   help=f"send schedule kind: {', '.join(SCHEDULE_KINDS)} (default random:1-5)")
    p.add_argument("--policies", default="fixed,lemma,alg1,safe",
                   help="comma-separated range policies (default fixed,lemma,alg1,safe)")
    p.add_argument("--steps", type=positive_int, default=300, help="steps K (default 300)")
    p.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    p.add_argument("--emulate", type=positive_int, default=None, metavar="M",
                   help="also run the first M trials (every policy) through the Zenoh "
                   "emulator and require agreement to 1e-9")
    p.add_argument("--out", help="output directory (default runs/stress-n<N>-stress-<time>)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_stress)
    add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (*USER_ERRORS, CommandError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
