"""The house's floors: the core (rangeswarm/) imports none of the processes, the processes
(agents, channel, viz) not the command line, no circle of imports, and the installed
distribution takes one top-level name."""

from __future__ import annotations

import ast
import importlib.metadata
import itertools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLOORS = ("agents", "channel", "viz", "cli")  # folders beside the core, rangeswarm.<floor>


def module_name(path: Path) -> str:
    """rangeswarm.<...> for a file of the core or of a floor (the folders beside it)."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts if parts[0] == "rangeswarm" else ["rangeswarm", *parts])


def files(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def _typing_only(tree: ast.Module) -> set[ast.AST]:
    """The statements under ``if TYPE_CHECKING:`` (never run)."""
    return {stmt for node in ast.walk(tree) if isinstance(node, ast.If)
            and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"
            for stmt in node.body}


def imports(path: Path) -> set[str]:
    """Every module a file imports when it runs, at the top or inside functions (absolute
    names; ``if TYPE_CHECKING:`` imports are left out)."""
    tree = ast.parse(path.read_text())
    skip = _typing_only(tree)
    out: set[str] = set()
    for node in ast.walk(tree):
        if node in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def core_files() -> list[Path]:
    """rangeswarm/*.py: the core's own files (its links to the floors are folders)."""
    return sorted((ROOT / "rangeswarm").glob("*.py"))


def test_the_core_imports_no_process_and_no_transport() -> None:
    """rangeswarm/*.py (the laws, engines, formats) never import agents, channel, viz or
    the command line, nor zenoh, rerun or asyncio; only the public facade rangeswarm.api
    starts the emulator, lazily, as the command line does."""
    for path in core_files():
        if path.name == "api.py":
            continue
        bad = {m for m in imports(path)
               if any(under(m, f"rangeswarm.{f}") for f in FLOORS)
               or any(under(m, x) for x in ("zenoh", "rerun", "asyncio", *FLOORS))}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_processes_do_not_import_the_command_line() -> None:
    for floor in ("agents", "channel", "viz"):
        for path in files(floor):
            bad = {m for m in imports(path) if under(m, "rangeswarm.cli") or under(m, "cli")}
            assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_no_circle_of_imports() -> None:
    """No two modules of the project import each other, directly or around a circle (lazy
    imports inside functions count: they hide a circle, they do not remove it)."""
    paths = [*core_files(), *itertools.chain.from_iterable(files(f) for f in FLOORS)]
    # the root package is not a node: Python loads it before any submodule anyway, and its
    # names load rangeswarm.api on first use (a facade over every floor, like the CLI)
    names = {module_name(p): p for p in paths if module_name(p) != "rangeswarm"}
    graph = {n: {m for m in imports(p) if m in names and m != n} for n, p in names.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(n: str, path: list[str]) -> None:
        state[n] = 1
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                circle = [*path[path.index(m):], m]
                raise AssertionError("import circle: " + " -> ".join(circle))
            if m not in state:
                visit(m, [*path, m])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])


def test_installed_under_one_top_level_name() -> None:
    """pip installs the processes as rangeswarm.agents, .channel, .viz and the command line
    as rangeswarm.cli, so generic names (agents, viz on PyPI) are never taken."""
    top = importlib.metadata.distribution("rangeswarm").read_text("top_level.txt")
    assert top is not None and top.split() == ["rangeswarm"]
    for floor in FLOORS:
        link = ROOT / "rangeswarm" / floor
        assert link.is_symlink() and link.resolve() == (ROOT / floor).resolve()
