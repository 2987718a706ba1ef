"""The channel alone: ``python -m rangeswarm.channel --scenario FILE --listen EP --out DIR
[--zenoh-config CFG] [--run RUN] [--wait-viz]`` (the command-line contract of
docs/deploy.md). Agents are started elsewhere with ``python -m rangeswarm.agents --connect EP
--scenario FILE --id N``; ``swarm run`` starts everything on one machine instead.

Exit status: 0 after a complete run, 2 on a user error or a failed run (an agent lost, a
timeout), 128 + signal after SIGINT/SIGTERM. The run directory holds the completed steps
in every case. With ``RANGESWARM_RUN_KEY`` (a hex master key every service of the
deployment shares) every message is authenticated (docs/deploy.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import zenoh

from rangeswarm.channel.emulator import EmulationError, Interrupted, Timeouts, serve
from rangeswarm.model.policies import PolicyError
from rangeswarm.runs.trace import format_summary
from rangeswarm.spec.scenario import ScenarioError, load
from rangeswarm.wire.mac import RUN_KEY_ENV, Keys


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rangeswarm.channel",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", required=True, help="scenario TOML file (or a built-in name)")
    p.add_argument("--listen", required=True, metavar="ENDPOINT",
                   help="the router's listen endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file merged into the session's")
    p.add_argument("--run", help="run key swarm/<run>/... (default: the run directory's name)")
    p.add_argument("--wait-viz", action="store_true",
                   help="start the clock only once swarm/<run>/ready/viz is declared")
    p.add_argument("--ready-timeout", type=float, default=600.0,
                   help="seconds to wait for every agent (default 600)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        keys = Keys.from_env()  # the deployment's master key (docs/deploy.md, Security)
        if keys is None:
            print(f"channel: warning: no {RUN_KEY_ENV}: messages are not authenticated",
                  file=sys.stderr)
        scenario = load(args.scenario)
        trace = serve(scenario, Path(args.out), args.listen, args.quiet, run=args.run,
                      zenoh_config=args.zenoh_config, wait_viz=args.wait_viz,
                      timeouts=replace(Timeouts(), ready=args.ready_timeout), keys=keys)
    except Interrupted as exc:
        if exc.trace is not None:
            print(format_summary(exc.trace.summary()))
        print(f"channel: {exc}; completed steps kept in {args.out}", file=sys.stderr)
        return 128 + exc.signum
    except EmulationError as exc:
        print(f"channel: error: {exc}\n(completed steps kept in {args.out})", file=sys.stderr)
        return 2
    except (ScenarioError, PolicyError, OSError, zenoh.ZError, ValueError) as exc:
        print(f"channel: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(trace.summary()))
    print(f"run directory: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
