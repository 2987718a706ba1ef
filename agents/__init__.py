"""Agent processes of the emulator: ``python -m rangeswarm.agents`` (see agents.__main__).

Started by a launcher (``RANGESWARM_PARENT`` set), an agent process watches it from here,
before numpy and Zenoh load, so that it leaves when the launcher dies even while it is
still starting (rangeswarm.net.lifeline)."""

from rangeswarm.net.lifeline import watch_parent

watch_parent("agents")
