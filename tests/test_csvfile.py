"""The stress CSV writer: csv.writer's cells, and a '#' in a value quoted (so that
pandas.read_csv(path, comment="#") keeps it)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rangeswarm.study.csvfile import line, write_csv

values = st.one_of(st.none(), st.integers(), st.floats(allow_nan=True), st.booleans(),
                   st.text(alphabet=st.characters(blacklist_categories=("Cs",))))


@given(st.lists(values, min_size=1, max_size=6))
def test_cells_are_those_of_csv_writer_and_read_back(row: list[object]) -> None:
    buf = io.StringIO()
    csv.writer(buf).writerow(["" if v is None else v for v in row])
    text = line(row) + "\r\n"
    if not any(isinstance(v, str) and "#" in v for v in row):
        assert text == buf.getvalue()
    assert next(csv.reader(io.StringIO(text, newline=""))) == \
        next(csv.reader(io.StringIO(buf.getvalue(), newline="")))


def test_a_hash_in_a_value_is_quoted_and_read_back_by_pandas(tmp_path: Path) -> None:
    pd = pytest.importorskip("pandas")
    path = tmp_path / "t.csv"
    write_csv(path, [{"a": 1, "b": "runs/#1/x.toml"}, {"a": 2, "b": None}], comment="# c")
    assert path.read_bytes() == b'# c\r\na,b\r\n1,"runs/#1/x.toml"\r\n2,\r\n'
    frame = pd.read_csv(path, comment="#")
    assert list(frame["a"]) == [1, 2] and frame["b"][0] == "runs/#1/x.toml"
    with pytest.raises(ValueError, match="other columns"):
        write_csv(path, [{"a": 1}], ["a", "b"])
