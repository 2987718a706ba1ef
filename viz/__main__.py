"""``python -m rangeswarm.viz``: see viz.process."""

from rangeswarm.net.lifeline import watch_parent

watch_parent("viz")  # started by a launcher: leave when it dies, even while still loading

from rangeswarm.viz.process import main  # noqa: E402

raise SystemExit(main())
