"""``python -m rangeswarm.viz``: listen to a run's telemetry on Zenoh and record it with Rerun.

    python -m rangeswarm.viz --connect tcp/127.0.0.1:PORT --run RUN [--record FILE.rrd] [--live]
                  [--viewer URL]

Subscribes (Zenoh client) to ``swarm/<run>/telemetry``, then declares the liveliness token
``swarm/<run>/ready/viz`` so that the channel may start. Logs the StartRecord, every
StepRecord, every EventRecord (the real-time clock's faults) and the EndRecord, then
exits. SIGINT or SIGTERM, or the death of the parent process, end the recording early:
what was received is flushed to the .rrd.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import tomllib
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

import zenoh

from rangeswarm.net.ready import own_secret, viz_token
from rangeswarm.net.runtime import apply as apply_runtime
from rangeswarm.net.threadstate import keep_thread_state
from rangeswarm.spec.scenario import ScenarioError, parse
from rangeswarm.viz.options import add_record_options, live_ports, record_path, wants_recording
from rangeswarm.viz.recorder import Recorder
from rangeswarm.viz.sinks import open_sinks
from rangeswarm.wire.mac import Keys, MacError, sealer
from rangeswarm.wire.telemetry import (
    EndRecord,
    EventRecord,
    StartRecord,
    StepRecord,
    TelemetryError,
    decode,
)

POLL = 0.2  # seconds between checks for a stop request


def telemetry_key(run: str) -> str:
    return f"swarm/{run}/telemetry"


def ready_key(run: str) -> str:
    """``swarm/<run>/ready/viz``, under the secret ready id the launcher gave this process
    (channel.ready), if any."""
    return viz_token(run, own_secret())


def client_config(endpoint: str, config_file: str | None = None) -> zenoh.Config:
    """A Zenoh client of the router at ``endpoint``, loopback only (no multicast scouting),
    on top of the JSON5 file given with --zenoh-config (TLS, credentials...), if any."""
    cfg = zenoh.Config() if config_file is None else zenoh.Config.from_file(config_file)
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    # reconnect within about 0.5 s after a router restart (a real-time channel fault)
    cfg.insert_json5("connect/retry", json.dumps({"period_init_ms": 50, "period_max_ms": 500}))
    from rangeswarm.net.auth import apply_client_auth

    apply_client_auth(cfg)  # swarm run --auth: the observer's credentials (environment)
    return cfg


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m rangeswarm.viz",
                                description="Record a run's telemetry (Zenoh) with Rerun.")
    p.add_argument("--connect", required=True, metavar="ENDPOINT",
                   help="the channel's Zenoh router, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--run", required=True, help="the run's key: swarm/<run>/...")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file merged into the session's")
    p.add_argument("--nice", type=int, default=10,
                   help="lower this process's CPU priority by this much (default 10): the "
                   "recording yields the CPU to the run it observes")
    p.add_argument("--zenoh-runtime", metavar="RON",
                   help="this process's ZENOH_RUNTIME (default: one worker thread; '' for "
                   "Zenoh's defaults; rangeswarm/net/runtime.py)")
    add_record_options(p, viewer_flags=("--viewer",), many_viewers=True)
    return p


class Listener:
    """Feeds decoded telemetry to a Recorder, in Zenoh's subscriber thread.

    Handling a record in the callback itself (under a lock) costs far less CPU than handing
    it to another thread; while it runs, Zenoh holds back further samples, and BLOCK
    publishers with them. The main thread only waits for the end, flushes the Recorder's
    buffered steps every POLL seconds (so a live viewer stays current) and handles signals.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        # telemetry is taken from the channel only: with the run's telemetry key (from the
        # launcher, in the environment) every record must carry the channel's tag
        self.mac = sealer(Keys.from_env(), "telemetry", telemetry_key(args.run))
        self.refused: Counter[str] = Counter()
        self.lock = threading.Lock()
        self.done = threading.Event()  # set by the EndRecord or a stop request
        self.sinks = open_sinks(args.run, record_path(args, Path.cwd()), args.live, args.viewer,
                                live_ports(args))
        self.recorder: Recorder | None = None
        self.early: list[StepRecord | EventRecord] = []  # arrived before the StartRecord
        self.ended = False

    def on_sample(self, sample: zenoh.Sample) -> None:
        keep_thread_state()
        with self.lock:
            if not self.done.is_set():
                self.handle(sample.payload.to_bytes())

    def handle(self, payload: bytes) -> None:
        try:
            record = decode(self.mac.open(payload))
        except (TelemetryError, MacError) as exc:
            kind = "forged" if isinstance(exc, MacError) else "garbage"
            if not self.refused[kind]:
                print(f"viz: ignored: {exc}", file=sys.stderr)
            self.refused[kind] += 1
            return
        match record:
            case StartRecord(run=run, scenario_toml=text, clock=clock) if self.recorder is None:
                try:
                    scenario = parse(tomllib.loads(text), import_policy=False)
                except (ScenarioError, tomllib.TOMLDecodeError) as exc:
                    print(f"viz: bad scenario in the start record: {exc}", file=sys.stderr)
                    return
                recorder = Recorder(self.sinks.stream, scenario, run or self.args.run,
                                    up_events=clock == "realtime")
                self.sinks.stream.flush(timeout_sec=2.0)  # the scenario on disk at once
                self.recorder = recorder
                for early in self.early:
                    if isinstance(early, EventRecord):
                        recorder.log_event(early)
                    else:
                        recorder.log(early)
                self.early.clear()
            case StartRecord():
                pass  # a repeated start record
            case StepRecord() if self.recorder is not None:
                self.recorder.log(record)
            case StepRecord() | EventRecord() if self.recorder is None:
                self.early.append(record)
            case EventRecord():
                assert self.recorder is not None
                self.recorder.log_event(record)
            case EndRecord():
                if self.recorder is not None:
                    self.recorder.finish(record)
                self.ended = True
                self.done.set()

    def run(self, session: zenoh.Session) -> int:
        parent = os.getppid()
        with session.declare_subscriber(telemetry_key(self.args.run), self.on_sample):
            token = session.liveliness().declare_token(ready_key(self.args.run))
            try:
                while not self.done.wait(POLL):
                    if os.getppid() != parent:
                        print("viz: parent process gone; stopping", file=sys.stderr)
                        break
                    with self.lock:
                        if self.recorder is not None:
                            self.recorder.flush()
                            self.sinks.stream.flush(timeout_sec=1.0)  # survive a SIGKILL
            finally:
                self.done.set()
                token.undeclare()  # type: ignore[no-untyped-call]
        return 0

    def close(self) -> None:
        if self.refused:
            print("viz: refused telemetry messages: " + ", ".join(
                f"{kind} {count}" for kind, count in sorted(self.refused.items())),
                file=sys.stderr)
        with self.lock:
            if not self.ended and self.recorder is not None:
                self.recorder.finish(None)
            self.sinks.close()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not wants_recording(args):
        print("viz: nothing to record to (--no-record without --live or --viewer)",
              file=sys.stderr)
        return 2
    if args.nice > 0:
        os.nice(args.nice)
    try:
        listener = Listener(args)
    except ValueError as exc:  # a malformed key in the environment
        print(f"viz: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, frame: FrameType | None) -> None:
        listener.done.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        apply_runtime(args.zenoh_runtime, env=None)  # before the session: one subscriber
    except ValueError as exc:
        print(f"viz: {exc}", file=sys.stderr)
        return 2
    try:
        with zenoh.open(client_config(args.connect, args.zenoh_config)) as session:
            return listener.run(session)
    except zenoh.ZError as exc:
        print(f"viz: cannot reach the router at {args.connect}: {exc}", file=sys.stderr)
        return 1
    finally:
        listener.close()
