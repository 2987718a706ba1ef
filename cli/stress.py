"""``swarm stress``: random scenarios through every policy (rangeswarm.study.runner)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rangeswarm.cli.args import POLICY_HELP, CommandError, positive_int, seed_int
from rangeswarm.model.policies import COMPARED
from rangeswarm.runs.progress import ProgressBar
from rangeswarm.runs.rundir import run_dir
from rangeswarm.study.generate import SCHEDULE_KINDS
from rangeswarm.viz.options import path_text

HOW_TO_RUN = {"command", "func", "workers", "scheduler", "batch", "emulate", "out", "force",
              "resume", "quiet"}  # the arguments of `swarm stress` that leave its rows alone


def cmd_stress(args: argparse.Namespace) -> int:
    """`swarm stress`: rangeswarm.study.runner does the work (as for rs.stress_trials)."""
    import importlib

    from rangeswarm.study import runner as study
    from rangeswarm.study.journal import Interrupted, JournalError, check, read
    from rangeswarm.study.sweep import PARAMS, SweepError

    options = {k: getattr(args, k) for k in ("agents", "trials", "seed", *PARAMS)
               if k != "policy"}
    # arguments that say what to run (without any, --resume runs the recorded sweep)
    given = any(v not in (None, [], False) for k, v in vars(args).items()
                if k not in HOW_TO_RUN)
    if args.resume and (args.out or args.force):
        raise CommandError("--resume DIR writes into DIR: give no --out or --force with it")
    try:
        recorded = read(Path(args.resume)) if args.resume else None
        if recorded and not given:
            study.check_cluster(args.workers, args.scheduler)
            sweep = recorded.sweep
        else:
            sweep = study.plan(options, args.policies, args.param, args.sweep, args.batch,
                               args.workers, args.scheduler)
        if recorded:
            check(recorded, sweep, f"--resume {args.resume}")
    except (SweepError, JournalError) as exc:
        raise CommandError(str(exc)) from None
    emulate = None
    if args.emulate:
        try:
            emulate = importlib.import_module("rangeswarm.channel").emulate
        except (ImportError, AttributeError) as exc:
            raise CommandError(f"--emulate needs the Zenoh emulator (channel.emulate), which "
                               f"is not available here: {exc}") from exc
    out = args.written = Path(args.resume) if recorded else \
        run_dir(args, f"stress-n{sweep.points[0].agents}", "stress")
    progress = ProgressBar("stress", enabled=not args.quiet, unit="trials")
    try:
        result = study.run(sweep, out, progress, args.workers, args.scheduler, args.batch,
                           recorded)
        print(result.table())
        bad = study.emulate(result, args.emulate, emulate) if emulate is not None else []
    except Interrupted as stop:
        if progress.enabled and progress.tty:
            print(file=sys.stderr)  # below the bar
        print(f"swarm: {stop.kept} of {stop.total} trial runs are kept in "
              f"{out / 'journal.jsonl'}; finish with: swarm stress --resume {out}",
              file=sys.stderr)
        raise
    except study.StudyError as exc:
        raise CommandError(str(exc)) from None
    lossy = sum(t.reproducer is not None for t in result.trials)
    if lossy:
        print(f"{lossy} lossy run(s) saved as reproducers in {out / 'reproducers'}")
    print(f"results: {out / 'stress.json'}, {out / 'summary.csv'}, {out / 'trials.csv'}")
    if emulate is not None:
        runs = len(result.emulated)
        print(f"emulator: {runs - len(bad)} of {runs} runs agree with the simulator to 1e-9")
        if bad:
            raise CommandError(study.disagreement(bad[0]))
    return 0


STRESS_SETTINGS = {  # single-value options of `swarm stress` beside --agents ... --T
    "gamma": "control bound (default 1.0)",
    "alpha": "path-loss exponent in [2, 4] (default 2.0)",
    "epsilon": "energy per transmission at range 1 (default 1.0)",
    "loss": "delivery loss probability in [0, 1) (default 0)",
    "crashes": "agents that crash once (default 0)",
    "down": "steps a crashed agent stays down (default 0: for good)",
    "spacing": "side of the placement square over sqrt(N) (default 1.5)",
    "send": "send policy: schedule (the drawn send tables, default), every_step, "
            "selftriggered or package.module:function",
    "max_gap": "largest gap a send policy may choose (default 10)",
}



def add_stress_command(sub: Any) -> None:
    """The ``stress`` subcommand on the subparsers ``sub`` of ``swarm``."""
    p = sub.add_parser("stress", help="run random scenarios through every policy",
                       description="Generate TRIALS random scenarios with a connected initial "
                       "graph, run every policy on each (batched simulator, locally or on Dask), "
                       "report lost edges (numerical ones apart), consensus, energy and the "
                       "time and energy to consensus per policy and point of the parameter "
                       "grid (--param, --zip, --sweep), and save every lossy trial as a "
                       "replayable scenario file (docs/stress.md).")
    p.add_argument("--agents", type=positive_int, default=None,
                   help="team size N (required unless swept or in the sweep file)")
    p.add_argument("--trials", type=positive_int, default=None,
                   help="number of scenarios B per point (required unless in the sweep file)")
    p.add_argument("--schedule", default=None,
                   help=f"send schedule kind: {', '.join(SCHEDULE_KINDS)} (default random:1-5)")
    p.add_argument("--policies", default=None,
                   help=f"comma-separated range policies ({POLICY_HELP}; default "
                   f"{','.join(COMPARED)})")
    p.add_argument("--steps", default=None, metavar="K",
                   help="steps K (default 300), or Ctc: C times the consensus time scale "
                   "spacing sqrt(N) / gamma, in steps of T (docs/stress.md)")
    p.add_argument("--seed", type=seed_int, default=None, help="root seed (default 0)")
    p.add_argument("--T", default=None, metavar="T",
                   help="sampling period (default min(0.1, 0.5/N)), or C/N: C times 1/N")
    for name, what in STRESS_SETTINGS.items():
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, default=None, metavar="V",
                       help=what)
    p.add_argument("--param", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="sweep a parameter (repeatable; the grid is the product): agents, "
                   "steps, schedule, T, gamma, alpha, epsilon, loss, crashes, down, spacing, "
                   "policy, policy.send, policy.max_gap (docs/stress.md)")
    p.add_argument("--zip", action="append", dest="param", nargs="+",
                   metavar="NAME=V1,V2,...",
                   help="axes that advance together, as one axis of the grid (repeatable; "
                   "equal numbers of values), e.g. --zip agents=4,16,64 steps=3tc,2tc,2tc")
    p.add_argument("--sweep", default=None, metavar="FILE",
                   help="a sweep TOML file: settings, base values and a [grid] table")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="run on a private local Dask cluster of N processes "
                   "(rangeswarm[cluster])")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786)")
    p.add_argument("--batch", type=positive_int, default=None, metavar="B",
                   help="trials per simulator batch (default 250; on Dask about 4 tasks "
                   "per worker thread); results do not depend on it")
    p.add_argument("--emulate", type=positive_int, default=None, metavar="M",
                   help="also run the first M trials (every policy) through the Zenoh "
                   "emulator and require agreement to 1e-9")
    p.add_argument("--out", type=path_text,
                   help="output directory (default runs/stress-n<N>-stress-<time>); "
                   "refused if not empty, unless --force")
    p.add_argument("--force", action="store_true",
                   help="--out names a previous stress directory: replace it whole")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="finish the interrupted run in DIR (its journal.jsonl) to the rows "
                   "of an uninterrupted run: DIR's recorded sweep, or the one the other "
                   "arguments make, which must be the same")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_stress)
