"""The ``swarm`` command line: one subcommand per job, one clear message per error."""

from __future__ import annotations

import os
import signal
import threading


def _interrupted_early(signum: int, frame: object) -> None:
    """Ctrl-C while the modules below load: one line, not a traceback of an import."""
    os.write(2, b"swarm: interrupted\n")
    os._exit(130)


_MAIN = threading.current_thread() is threading.main_thread()
_previous = signal.signal(signal.SIGINT, _interrupted_early) if _MAIN else None

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tomllib  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import TYPE_CHECKING, Any, NoReturn  # noqa: E402

from rangeswarm.cli.args import (  # noqa: E402
    POLICY_HELP,
    CommandError,
    positive_int,
    seed_int,
)
from rangeswarm.cli.stress import add_stress_command  # noqa: E402
from rangeswarm.model.policies import PolicyError, resolve  # noqa: E402
from rangeswarm.model.sendpolicies import NAMES as SEND_NAMES  # noqa: E402
from rangeswarm.model.sendpolicies import SendPolicyError  # noqa: E402
from rangeswarm.model.sendpolicies import resolve as resolve_send  # noqa: E402
from rangeswarm.runs.atomic import WriteFailed, write_text  # noqa: E402
from rangeswarm.runs.progress import ProgressBar  # noqa: E402
from rangeswarm.runs.provenance import provenance, version  # noqa: E402
from rangeswarm.runs.rundir import discard_if_empty, run_dir  # noqa: E402
from rangeswarm.runs.trace import RunDirError, Trace, format_summary, save_run  # noqa: E402
from rangeswarm.spec.engines import require_lockstep  # noqa: E402
from rangeswarm.spec.limits import (  # noqa: E402
    TooLarge,
    require_scenario_fits,
    require_trace_fits,
)
from rangeswarm.spec.scenario import (  # noqa: E402
    BUILTIN,
    Scenario,
    ScenarioError,
    load,
    parse,
    to_toml,
)
from rangeswarm.study.generate import (  # noqa: E402
    SCHEDULE_KINDS,
    ScheduleKindError,
    parse_kind,
    random_scenario,
)
from rangeswarm.viz.commands import add_commands, observer_args, record_trace  # noqa: E402
from rangeswarm.viz.options import (  # noqa: E402
    VizError,
    add_record_options,
    check_record,
    path_text,
    wants_recording,
)
from rangeswarm.viz.stressplot import add_plot_command  # noqa: E402

if TYPE_CHECKING:
    from rangeswarm.channel.emulator import Interrupted

if _MAIN:
    signal.signal(signal.SIGINT, _previous)

USER_ERRORS = (ScenarioError, PolicyError, SendPolicyError, ScheduleKindError, FileNotFoundError,
               NotADirectoryError, PermissionError, VizError, RunDirError, TooLarge)


WRITE_FAILED = 1  # exit status when a file could not be written (docs/runs.md)


def kept(out: Path | None) -> str:
    """What a run directory holds after a failed write: its run files (steps.bin with its
    intact steps), for the one line that reports a full disk."""
    from rangeswarm.runs.rundir import RUN_FILES

    if out is None or not out.is_dir():
        return ""
    names = [n for n in (*RUN_FILES, "session.rrd") if (out / n).is_file()]
    if "steps.bin" in names:
        from rangeswarm.engine.steplog import steps_on_disk

        names[names.index("steps.bin")] = f"steps.bin ({steps_on_disk(out)} steps)"
    return f"{out}: {', '.join(names)}" if names else f"nothing in {out}"


def scenario_and_run_dir(args: argparse.Namespace, kind: str,
                         check: Callable[[Scenario], None] | None = None) -> tuple[Scenario, Path]:
    """The scenario of a run command (with --policy applied, its trace known to fit in
    memory, ``check``ed) and its run directory, created only once all of that passed."""
    scenario = load(args.scenario)
    if args.policy:
        resolve(args.policy)
        scenario = scenario.with_policy(args.policy)
    if args.send:
        resolve_send(args.send)
        scenario = dataclasses.replace(scenario, send_policy=args.send)
    require_trace_fits(scenario.n, scenario.steps)
    check_record(args)
    if check is not None:
        check(scenario)
    args.written = run_dir(args, scenario.name, kind)
    return scenario, args.written


def add_run_arguments(p: argparse.ArgumentParser, kind: str, scenario_help: str) -> None:
    """SCENARIO, --out, --policy, --quiet and the recording options of a run command."""
    p.add_argument("scenario", help=scenario_help)
    p.add_argument("--out", type=path_text,
                   help=f"run directory (default runs/<name>-{kind}-<time>); "
                   "refused if not empty, unless --force")
    p.add_argument("--force", action="store_true",
                   help="--out names a previous run directory: replace it whole")
    p.add_argument("--policy", help=f"override the scenario's range policy ({POLICY_HELP})")
    p.add_argument("--send", help="override the scenario's send policy ("
                   f"{', '.join(SEND_NAMES)} or package.module:function; schedule: the "
                   "agents' own send tables)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_record_options(p)


def cmd_simulate(args: argparse.Namespace) -> int:
    from rangeswarm.engine.sim import simulate

    scenario, out = scenario_and_run_dir(
        args, "sim", lambda s: require_lockstep(s, "the simulator"))
    origin = provenance("simulator", "lockstep")
    trace = simulate(scenario, ProgressBar("simulate", enabled=not args.quiet))
    save_run(trace, out, {"engine": "simulator", "provenance": origin})
    recording = record_trace(trace, out.name, args, out)
    print(format_summary(trace.summary()))
    print(f"run directory: {out}" + (f" (recording {recording})" if recording else ""))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """`swarm run` under either clock (docs/emulator.md; "Real-time clock" for realtime)."""
    from rangeswarm.channel.emulator import EmulationError, Interrupted, emulate
    from rangeswarm.channel.realtime import check_drift

    if args.insecure and args.auth:
        raise CommandError("--insecure turns off what --auth asks for: give one of them")
    realtime = args.clock == "realtime"
    if not realtime and (args.speed is not None or args.drift is not None or args.strict
                         or args.phases != "scenario"):
        raise CommandError("--speed, --drift, --phases and --strict need --clock realtime")
    options: dict[str, Any] = {}

    def check(scenario: Scenario) -> None:
        if not realtime:
            require_lockstep(scenario, "the lockstep clock")
        require_packable(args, scenario)
        if realtime:
            try:  # --drift overrides the scenario's agents[i].drift
                options["drift"] = check_drift(args.drift, scenario.n) if args.drift else None
            except ValueError as exc:
                raise CommandError(f"--{exc}") from None

    scenario, out = scenario_and_run_dir(args, "rt" if realtime else "emu", check)
    if args.phases == "spread":  # declared: the run directory's scenario says so
        scenario = scenario.with_spread_phases()
    observer = observer_args(args, out) if wants_recording(args) else None
    if realtime:
        options["speed"] = 1.0 if args.speed is None else args.speed
    else:
        options["bundle"] = args.bundle
    try:
        trace = emulate(scenario, out, quiet=args.quiet, clock=args.clock, observer=observer,
                        auth=not args.insecure, tls=args.tls,
                        agents_per_process=args.agents_per_process, **options)
    except Interrupted as exc:
        done = completed(exc, scenario, out, show_partial=not realtime)
        if done is None:
            return 128 + exc.signum
        trace = done
    except EmulationError as exc:
        if isinstance(exc.__cause__, WriteFailed):
            raise exc.__cause__ from None  # a full disk: one line, what was kept
        raise CommandError(f"{exc}\n(completed steps kept in {out})") from exc
    summary = json.loads((out / "summary.json").read_text()) if realtime else {}
    print(format_summary(trace.summary()))
    recording_warning(out)
    if realtime:
        realtime_lines(summary, scenario, out)
    recording = " (recording " + observer[1] + ")" if observer and observer[0] == "--record" \
        else ""
    print(f"run directory: {out}{recording}")
    if realtime and not summary["representative"]:  # the last line: a batch cannot miss it
        print(f"not representative: {summary['representative_reason']}")
        return 3 if args.strict else 0
    return 0


def require_packable(args: argparse.Namespace, scenario: Scenario) -> None:
    """Crash faults act on one agent's process: packed processes (either clock) refuse them."""
    if args.agents_per_process > 1 and scenario.faults.crashes:
        raise CommandError("--agents-per-process > 1 works without crash faults (they act "
                           "on one agent's process)")


def completed(exc: Interrupted, scenario: Scenario, out: Path, show_partial: bool
              ) -> Trace | None:
    """The trace of a run interrupted after its last step (complete: a warning), or None
    after telling that the run is partial (its summary first if ``show_partial``)."""
    if exc.trace is None or exc.trace.steps < scenario.steps:
        if show_partial and exc.trace is not None:
            print(format_summary(exc.trace.summary()))
        print(f"run directory: {out} (partial)")
        print(f"swarm: {exc}", file=sys.stderr)
        return None
    print(f"swarm: warning: {exc} after the last step; the run is complete", file=sys.stderr)
    return exc.trace  # every step done: the signal came while the processes left


def realtime_lines(summary: dict[str, Any], scenario: Scenario, out: Path) -> None:
    """What a real-time run adds to its summary: latencies, faults, the model's counts."""
    from rangeswarm.engine.rtassume import model_line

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
    print(model_line(summary["realtime_model"]))


def recording_warning(out: Path) -> None:
    """One line on stderr when summary.json says the recording lacks steps (its recorder
    died or was stopped before the end: the run went on, its steps are in trace.npz)."""
    try:
        rec = json.loads((out / "summary.json").read_text()).get("recording")
    except (OSError, ValueError):
        return
    if isinstance(rec, dict) and rec.get("complete") is False:
        print(f"swarm: warning: the recording is incomplete: {rec.get('lacks', '?')} "
              f"(every step is in {out / 'trace.npz'})", file=sys.stderr)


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
    parse_kind(args.schedule)
    require_scenario_fits(args.agents)
    require_trace_fits(args.agents, args.steps, "a run of this scenario")
    scenario = random_scenario(
        agents=args.agents, seed=args.seed, schedule=args.schedule, policy=args.policy,
        steps=args.steps, T=args.T, gamma=args.gamma, name=args.name,
    )
    text = to_toml(scenario)
    parse(tomllib.loads(text))  # valid as `load` will read it, before anything is written
    if args.out in (None, "-"):
        sys.stdout.write(text)
    else:
        try:
            write_text(Path(args.out), text)
        except WriteFailed as exc:
            raise CommandError(f"--out {args.out}: cannot write: {exc.strerror}") from None
        print(f"wrote {args.out}: {scenario.n} agents, schedule {args.schedule}, "
              f"policy {scenario.policy}, T = {scenario.T:g}")
    return 0


def cmd_scenario_show(args: argparse.Namespace) -> int:
    sys.stdout.write(to_toml(load(args.scenario, import_policy=False)))  # not run
    return 0


class OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line on stderr (exit 2), pointing to --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="swarm",
        description="rangeswarm: consensus with variable communication ranges, simulated "
        "and emulated over Zenoh.",
    )
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {version()} (rangeswarm)")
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
                   help="the default, kept for old command lines: Zenoh username/password per "
                   "process (made per run), an allow-list access control and authenticated "
                   "messages (docs/emulator.md, Security)")
    p.add_argument("--insecure", action="store_true",
                   help="turn that off (no credentials, no access control, no message tags): "
                   "for deployments that bring their own security")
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
    p.add_argument("--phases", choices=("scenario", "spread"), default="scenario",
                   help="realtime: when each agent ticks within its period: the scenario's "
                   "agents[i].phase (default, 0 unless set), or spread: agent i at i / N "
                   "of a period, so that the team's reports do not all come at once")
    p.add_argument("--strict", action="store_true",
                   help="realtime: exit 3 when the run is not representative (more than 1 %% "
                   "of the reports broke the real-time model's assumptions, or the report "
                   "latency swamps the period)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("scenario", help="generate or show scenarios",
                       description="Generate or show scenario files.")
    ssub = p.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    r = ssub.add_parser("random", help="write a random scenario with a connected initial graph",
                        description="Write a random valid scenario whose initial graph has a "
                        "directed spanning tree.")
    r.add_argument("--agents", type=positive_int, required=True, help="team size N")
    r.add_argument("--seed", type=seed_int, default=0, help="root seed (default 0)")
    r.add_argument("--schedule", default="sync",
                   help=f"send schedule kind: {', '.join(SCHEDULE_KINDS)} (default sync)")
    r.add_argument("--policy", default="alg1", help=f"range policy ({POLICY_HELP}; default alg1)")
    r.add_argument("--steps", type=positive_int, default=300, help="steps K (default 300)")
    r.add_argument("--T", type=float, default=None,
                   help="sampling period (default min(0.1, 0.5/N))")
    r.add_argument("--gamma", type=float, default=1.0, help="control bound (default 1.0)")
    r.add_argument("--name", default=None, help="scenario name")
    r.add_argument("--out", default=None, type=path_text,
                   help="output file (default: stdout)")
    r.set_defaults(func=cmd_scenario_random)
    s = ssub.add_parser("show", help="print a scenario (e.g. a built-in) as TOML")
    s.add_argument("scenario", help=scenario_help)
    s.set_defaults(func=cmd_scenario_show)

    add_stress_command(sub)
    add_commands(sub)
    add_plot_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = argparse.Namespace()
    try:
        args = build_parser().parse_args(argv)
        status = int(args.func(args))
        sys.stdout.flush()  # a closed pipe is noticed here, not at interpreter exit
        return status
    except WriteFailed as exc:  # a full disk: nothing partial was left; say what is there
        exc.kept = exc.kept or kept(getattr(args, "written", None))
        print(f"swarm: error: {exc}", file=sys.stderr)
        return WRITE_FAILED
    except (*USER_ERRORS, CommandError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        discard_if_empty(args)
        return 2
    except BrokenPipeError:  # `swarm review D | head`: the reader left
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print("swarm: error: standard output closed (broken pipe)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
