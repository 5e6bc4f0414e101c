"""Guard test: imports run one way through the layers (README, Layout).

Top level: errors <- model <- io <- control <- runs <- experiments, twin (the digital twin; one
rank: it may use the experiments' run records), scripts (the motion scripts: they run on the
twin's virtual robot) <- bench <- cli (and the console). Inside
control: the laws (modules directly in ``server/control/``) <- trajectories <- safety <- link
<- runtime. Every import counts, also one inside a function or under
``TYPE_CHECKING``: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import server

ROOT = Path(server.__file__).resolve().parent

TOP = {"errors": 0, "model": 1, "io": 2, "control": 3, "runs": 4, "experiments": 5, "twin": 5, "scripts": 5,
       "bench": 6, "console": 6, "cli": 7}
"""Rank of each top-level part; a module may import parts of its own rank or below."""

CONTROL = {"": 0, "trajectories": 1, "safety": 2, "link": 3, "runtime": 4}
"""Rank inside server.control ("": the laws, modules directly in the package)."""


def _modules() -> list[Path]:
    return sorted(p for p in ROOT.rglob("*.py") if "__pycache__" not in p.parts)


def _name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _rank(module: str) -> tuple[int, int] | None:
    """(top rank, control rank) of a server module; None for the package root ``server``."""
    parts = module.split(".")
    if len(parts) < 2:
        return None
    top = parts[1]
    if top not in TOP:
        raise AssertionError(f"{module}: top-level part {top!r} has no layer; add it to TOP in this test")
    inner = 0
    if top == "control" and len(parts) > 2:
        inner = CONTROL.get(parts[2], 0)  # a module directly in control/ is a law: rank 0
    return TOP[top], inner


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # "from server.control import link" imports the subpackage server.control.link
            found += [(node.lineno, f"{target}.{a.name}") for a in node.names
                      if (ROOT.parent / Path(*f"{target}.{a.name}".split("."))).exists()]
    return [(line, name) for line, name in found if name == "server" or name.startswith("server.")]


def _violations() -> list[str]:
    out = []
    for path in _modules():
        module = _name(path)
        mine = _rank(module)
        if mine is None:
            continue
        for line, target in _imports(path, module):
            theirs = _rank(target)
            if theirs is None:
                continue
            if theirs[0] > mine[0] or (theirs[0] == mine[0] == TOP["control"] and theirs[1] > mine[1]):
                out.append(f"{path.relative_to(ROOT.parent)}:{line}: {module} imports {target}")
    return out


def test_imports_run_one_way_through_the_layers():
    """No module imports a module of a higher layer (top level, and inside server.control)."""
    bad = _violations()
    assert not bad, "imports up the stack:\n" + "\n".join(bad)


@pytest.mark.parametrize("module,expected", [
    ("server.model.kinematics", (1, 0)), ("server.control.cycle", (3, 0)), ("server.control.link.shm", (3, 3)),
    ("server.control.runtime.loop", (3, 4)), ("server.cli", (7, 0)),
])
def test_layer_ranks_are_read_from_the_module_path(module, expected):
    """The rank of a module follows from its path (the check itself is not vacuous)."""
    assert _rank(module) == expected


def test_an_upward_import_is_caught(tmp_path, monkeypatch):
    """A model module importing control is reported (the detector works on a planted violation)."""
    fake = tmp_path / "server" / "model"
    fake.mkdir(parents=True)
    (tmp_path / "server" / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "bad.py").write_text("def f():\n    from server.control.runtime import loop\n")
    monkeypatch.setattr(__import__(__name__, fromlist=["ROOT"]), "ROOT", tmp_path / "server")
    assert any("server.model.bad imports server.control.runtime" in v for v in _violations())
