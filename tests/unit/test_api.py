"""Guard tests for public API contracts that drift quietly."""

from __future__ import annotations

import ast
import builtins
import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

import server
from server import errors

ROOT = Path(__file__).resolve().parents[2]
SERVER = ROOT / "server"

# Built-in exceptions that bad input must not surface as bare (a Prs3Error subclass inheriting
# the kind is raised instead). OSError and TimeoutError stay allowed: the simulated cards raise
# what a real card's driver raises, and waiting for a condition is not an input error.
BARE = {"ArithmeticError", "AssertionError", "Exception", "IndexError", "KeyError", "LookupError",
        "OverflowError", "RuntimeError", "TypeError", "ValueError", "ZeroDivisionError"}


def _module_names() -> list[str]:
    return ["server"] + [info.name for info in pkgutil.walk_packages(server.__path__, "server.")]


def _is_public(name: str) -> bool:
    return not any(part.startswith("_") for part in name.split(".")[1:])


@pytest.mark.parametrize("name", _module_names())
def test_all_is_sorted_and_every_entry_exists(name):
    """Every module (packages and plain modules) that names its API has a sorted __all__ whose entries exist."""
    module = importlib.import_module(name)
    names = getattr(module, "__all__", None)
    if names is None:
        return
    assert list(names) == sorted(names), f"{name}.__all__ is not sorted"
    for entry in names:
        assert hasattr(module, entry), f"{name}.__all__ names missing {entry!r}"


@pytest.mark.parametrize("name", [n for n in _module_names() if _is_public(n)])
def test_every_public_module_names_its_api(name):
    """Every public module has __all__ (implementation-only modules start with an underscore)."""
    assert hasattr(importlib.import_module(name), "__all__"), f"{name} has no __all__ (or rename it _{name}.py)"


def test_errors_all_lists_every_class_and_each_inherits_a_builtin_kind():
    """errors.__all__ names every exception class there; each one below Prs3Error also inherits a built-in kind."""
    classes = {n for n, obj in vars(errors).items() if inspect.isclass(obj) and obj.__module__ == errors.__name__}
    assert set(errors.__all__) == classes
    for name in classes - {"Prs3Error"}:
        cls = getattr(errors, name)
        assert issubclass(cls, errors.Prs3Error)
        assert any(base.__module__ == "builtins" and base is not Exception for base in cls.__mro__), name


def _bare_raises(path: Path, root: Path = ROOT) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, ast.Name) and exc.id in BARE:
                found.append((node.lineno, f"{path.relative_to(root)}:{node.lineno}: raise {exc.id}"))
    return [hit for _, hit in sorted(found)]


def test_no_module_raises_a_bare_builtin_exception():
    """No module under server/ raises a bare ValueError, TypeError, RuntimeError, ... (the CLI and the socket
    would call it an internal error): each raises a Prs3Error subclass that inherits the kind."""
    assert BARE <= set(dir(builtins))
    found = [hit for path in sorted(SERVER.rglob("*.py")) for hit in _bare_raises(path)]
    assert found == []


def test_the_scan_finds_a_bare_raise(tmp_path):
    """The AST scan recognises both spellings of a bare raise (so its empty answer above means something)."""
    probe = tmp_path / "probe.py"
    probe.write_text("def f(x):\n    if x:\n        raise ValueError('bad')\n    raise TypeError\n"
                     "    raise errors.ConfigError('fine')\n")
    assert _bare_raises(probe, tmp_path) == ["probe.py:3: raise ValueError", "probe.py:4: raise TypeError"]


def test_the_repository_stands_alone():
    """No file of the repository cites the team's design notes, a file outside it: they cite the README."""
    skip = {".git", ".venv", ".hypothesis", "__pycache__", "node_modules", ".mypy_cache", ".ruff_cache",
            ".pytest_cache", "runs"}
    needle = "DESIGN" + ".md"  # spelled in two parts so that this file does not cite it either
    hits = []
    for path in ROOT.rglob("*"):
        parts = path.relative_to(ROOT).parts
        if path.is_file() and not skip & set(parts) and not any(p.endswith(".egg-info") for p in parts):
            try:
                text = path.read_text(encoding="utf-8")
            except (UnicodeDecodeError, OSError):
                continue
            if needle in text:
                hits.append(str(path.relative_to(ROOT)))
    assert hits == []


def test_public_api_contract():
    """The documented entry points exist: load_robot, robot.inverse_kinematics, forward_kinematics."""
    from server.model import load_robot

    robot = load_robot()
    assert callable(robot.inverse_kinematics) and callable(robot.forward_kinematics)
