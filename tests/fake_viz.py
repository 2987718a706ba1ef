"""A tiny stand-in for the viz observer (run as a script by test_observer.py).

``fake_viz.py --connect EP --run RUN --out FILE [--linger S]``: subscribes to the run's
telemetry, declares ``swarm/<run>/ready/viz``, and at the EndRecord writes what it got to
FILE (npz) and exits 0 (after ``--linger`` seconds).
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np
import zenoh

from rangeswarm.net.bridge import client_config
from rangeswarm.net.keys import key
from rangeswarm.net.ready import own_secret, viz_token
from rangeswarm.wire.mac import Keys, sealer
from rangeswarm.wire.telemetry import EndRecord, StartRecord, StepRecord, decode


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--linger", type=float, default=0.0)
    args = p.parse_args()
    got: list[StartRecord | StepRecord | EndRecord] = []
    done = threading.Event()

    mac = sealer(Keys.from_env(), "telemetry", key(args.run, "telemetry"))

    def on_sample(sample: zenoh.Sample) -> None:
        record = decode(mac.open(sample.payload.to_bytes()))
        got.append(record)
        if isinstance(record, EndRecord):
            done.set()

    with zenoh.open(client_config(args.connect)) as session:
        sub = session.declare_subscriber(key(args.run, "telemetry"), on_sample)
        token = session.liveliness().declare_token(viz_token(args.run, own_secret()))
        done.wait(60)
        del sub, token
    steps = [r for r in got if isinstance(r, StepRecord)]
    end = got[-1]
    assert isinstance(end, EndRecord)
    np.savez(args.out, first_is_start=isinstance(got[0], StartRecord),
             ks=np.array([r.k for r in steps]), end_steps=end.steps, reason=end.reason,
             positions=np.array([r.positions for r in steps]),
             delivered=np.array([r.delivered for r in steps]))
    time.sleep(args.linger)


if __name__ == "__main__":
    main()
