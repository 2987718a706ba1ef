"""Rerun visualization of rangeswarm runs: recorder, sinks, the telemetry listener process,
review of recordings and the paper's figures. Only this package imports rerun."""
