"""Modules of the project that are not part of the installed package (deploy/, bench/),
loaded from their files: the tests never need the repository root on ``sys.path``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent


def project_module(relpath: str) -> ModuleType:
    """The module at ``ROOT / relpath`` (loaded once, named after its path)."""
    name = "project_" + relpath.removesuffix(".py").replace("/", "_")
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / relpath)
    assert spec is not None and spec.loader is not None, relpath
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
