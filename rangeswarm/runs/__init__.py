"""Run results: the trace and its file, summary, tables, provenance, run directories,
comparisons and progress display."""
