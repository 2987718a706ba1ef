"""The wire: every message between the run's processes (msgpack), bundled for packed
processes, sealed with per-run keys, and the per-step telemetry records."""
