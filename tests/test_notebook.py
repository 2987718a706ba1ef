"""The example notebook runs top to bottom (a real Jupyter kernel) and shows its results."""

from __future__ import annotations

import importlib
import shutil
from pathlib import Path
from typing import Any

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def need(module: str) -> Any:
    """A test dependency: a missing one fails this test (never a silent skip)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        pytest.fail(f"{module} is missing: pip install -e '.[test]' (nbformat, nbclient, "
                    "ipykernel, pandas)")


def outputs(cell: object) -> str:
    text = []
    for out in getattr(cell, "outputs", []):
        if out.output_type == "stream":
            text.append(out.text)
        elif out.output_type == "error":
            text.append(f"ERROR {out.ename}: {out.evalue}")
        else:
            text.append(out.get("data", {}).get("text/plain", ""))
    return "\n".join(text)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_example_notebook_executes(tmp_path: Path) -> None:
    nbformat, nbclient = need("nbformat"), need("nbclient")
    need("ipykernel")
    for name in ("study.ipynb", "margin.py"):
        shutil.copy(EXAMPLES / name, tmp_path / name)
    nb = nbformat.read(tmp_path / "study.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    code = [c for c in nb.cells if c.cell_type == "code"]
    texts = [outputs(c) for c in code]
    assert all("ERROR" not in t for t in texts)
    sweep = texts[1]
    for word in ("gamma", "fixed", "lemma", "alg1", "safe", "0.25", "2.00"):
        assert word in sweep
    assert "refused: T: the paper requires T < 1/N" in texts[2]
    assert "lost edges: 0, consensus at step" in texts[3]
    assert "margin:padded" in texts[-1] and "safe" in texts[-1]
    assert any(o.get("data", {}).get("image/png") for c in code for o in c.outputs)
