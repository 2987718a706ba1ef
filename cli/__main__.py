"""``python -m rangeswarm.cli``: the ``swarm`` command."""

from rangeswarm.cli.main import main

raise SystemExit(main())
