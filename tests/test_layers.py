"""The house's floors: inside the core (rangeswarm/) each part imports only the parts below
it (model -> spec -> runs -> wire, engine -> study; net for the transport), the core
imports none of the processes, the processes (agents, channel, viz) not the command line
nor each other (agents and viz take the transport from rangeswarm.net, never from the
channel), no circle of imports (typing-only imports count), and the installed
distribution takes one top-level name."""

from __future__ import annotations

import ast
import importlib.metadata
import itertools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLOORS = ("agents", "channel", "viz", "cli")  # folders beside the core, rangeswarm.<floor>
# the core's parts, each with the parts it may import (itself included)
PARTS = {
    "model": {"model"},
    "spec": {"model", "spec"},
    "runs": {"model", "spec", "runs"},
    "wire": {"model", "spec", "runs", "wire"},
    "engine": {"model", "spec", "runs", "wire", "engine"},
    "study": {"model", "spec", "runs", "engine", "study"},
    "net": {"model", "wire", "net"},
}


def module_name(path: Path) -> str:
    """rangeswarm.<...> for a file of the core or of a floor (the folders beside it)."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts if parts[0] == "rangeswarm" else ["rangeswarm", *parts])


def files(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def imports(path: Path) -> set[str]:
    """Every module a file imports, at the top, inside functions or under ``if
    TYPE_CHECKING:`` (a typing-only import is still a dependency of the code's meaning)."""
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def core_files() -> list[Path]:
    """The core's own files: rangeswarm/*.py and its parts (its links to the floors are
    folders that ``files`` of the parts do not enter)."""
    top = sorted((ROOT / "rangeswarm").glob("*.py"))
    return top + [p for part in PARTS for p in files(f"rangeswarm/{part}")]


def test_the_core_imports_no_process_and_no_transport() -> None:
    """The core (laws, engines, formats) never imports agents, channel, viz or the command
    line; only its transport part rangeswarm.net imports zenoh or asyncio, and nothing of it
    rerun; only the public facade rangeswarm.api starts the emulator, lazily, as the
    command line does."""
    for path in core_files():
        if path.name == "api.py":
            continue
        transport = ("rerun",) if path.parent.name == "net" else ("zenoh", "rerun", "asyncio")
        bad = {m for m in imports(path)
               if any(under(m, f"rangeswarm.{f}") for f in FLOORS)
               or any(under(m, x) for x in (*transport, *FLOORS))}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_each_part_of_the_core_imports_only_the_parts_below() -> None:
    for part, allowed in PARTS.items():
        for path in files(f"rangeswarm/{part}"):
            used = {m.split(".")[1] for m in imports(path)
                    if under(m, "rangeswarm") and m.count(".") >= 1}
            bad = used - allowed - {"api"}
            assert not bad, f"{path.relative_to(ROOT)} imports the parts {sorted(bad)}"
            assert "api" not in used, f"{path.relative_to(ROOT)} imports the facade"


def test_processes_import_neither_the_command_line_nor_each_other() -> None:
    """The channel, the agents and the viewer share only the core: agents and viz take the
    transport from rangeswarm.net; nothing below the command line imports it."""
    for floor in ("agents", "channel", "viz"):
        others = [f for f in FLOORS if f != floor]
        for path in files(floor):
            bad = {m for m in imports(path)
                   if any(under(m, f"rangeswarm.{o}") or under(m, o) for o in others)}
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
        inside, top = ROOT / "rangeswarm" / floor, ROOT / floor
        if inside.is_symlink():  # a checkout
            assert inside.resolve() == top.resolve()
        else:  # an unpacked source distribution: copies, equal to the top folder's files
            names = sorted(p.name for p in top.glob("*.py"))
            assert names == sorted(p.name for p in inside.glob("*.py"))
            assert all((inside / n).read_bytes() == (top / n).read_bytes() for n in names)
