"""``python -m viz``: see viz.process."""

from viz.process import main

raise SystemExit(main())
