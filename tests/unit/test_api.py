"""Guard tests for public API contracts that drift quietly."""

from __future__ import annotations

import importlib
import pkgutil

import pytest

import server


def _packages():
    yield server
    for info in pkgutil.walk_packages(server.__path__, "server."):
        if info.ispkg:
            yield importlib.import_module(info.name)


@pytest.mark.parametrize("package", list(_packages()), ids=lambda m: m.__name__)
def test_all_is_sorted_and_every_entry_exists(package):
    """Every package names its public API in a sorted __all__ whose entries all exist."""
    names = package.__all__
    assert list(names) == sorted(names), f"{package.__name__}.__all__ is not sorted"
    for name in names:
        assert hasattr(package, name), f"{package.__name__}.__all__ names missing {name!r}"


def test_public_api_contract():
    """The documented entry points exist: load_robot, robot.inverse_kinematics, forward_kinematics."""
    from server.model import load_robot

    robot = load_robot()
    assert callable(robot.inverse_kinematics) and callable(robot.forward_kinematics)
