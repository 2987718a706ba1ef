"""The CSV files of a stress run (trials.csv, summary.csv): a provenance comment line, the
header, the rows (docs/stress.md, "trials.csv, summary.csv, stress.json")."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rangeswarm.runs.atomic import write_text


def cell(value: Any) -> str:
    """One CSV cell as ``csv.writer`` writes it (None empty, floats by repr, quoted when it
    holds a comma, a quote or a line break), and quoted as well when it holds a ``#``, so
    that ``pandas.read_csv(path, comment="#")`` keeps it whole."""
    text = "" if value is None else float.__repr__(value) if isinstance(value, float) \
        else str(value)
    if any(c in text for c in ',"\r\n#'):
        return '"' + text.replace('"', '""') + '"'
    return text


def line(values: Sequence[Any]) -> str:
    """One CSV line (without its end): the cells, a lone empty cell as ``""``."""
    text = ",".join(cell(v) for v in values)
    return '""' if text == "" and len(values) == 1 else text


def write_csv(path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str] = (),
              comment: str = "") -> None:
    """``comment`` (one line starting with ``#``, if given), the header ``columns`` (default:
    the first row's keys), then one line per row; lines end with CRLF as csv's do. The
    file is written whole or not at all (rangeswarm.runs.atomic)."""
    names = list(columns or rows[0])
    lines = [comment] if comment else []
    lines.append(line(names))
    for row in rows:
        if set(row) != set(names):
            raise ValueError(f"{path.name}: a row has other columns than {names}")
        lines.append(line([row[n] for n in names]))
    write_text(path, "".join(line + "\r\n" for line in lines))  # whole or not at all
