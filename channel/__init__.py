"""The channel process: Zenoh router, clock (lockstep or real time), delivery rule, energy
ledger, trace.

``emulate(scenario, out, clock=...)`` runs a whole emulation under either clock (see
``channel.emulator``); ``recover`` and ``finish`` rebuild a run directory from its step
log. Imports are lazy so that agent processes, which use ``rangeswarm.net.bridge``, do not
load the channel's own modules.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rangeswarm.channel.emulator import EmulationError, Interrupted, Timeouts, emulate
    from rangeswarm.engine.steplog import finish, recover

__all__ = ["EmulationError", "Interrupted", "Timeouts", "emulate", "finish", "recover"]


def __getattr__(name: str) -> Any:
    if name in {"EmulationError", "Interrupted", "Timeouts", "emulate"}:
        from rangeswarm.channel import emulator

        return getattr(emulator, name)
    if name in {"finish", "recover"}:
        from rangeswarm.engine import steplog

        return getattr(steplog, name)
    raise AttributeError(f"module 'channel' has no attribute {name!r}")
