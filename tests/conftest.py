"""Shared fixtures: the default robot, seeded generators of workspace poses."""

from __future__ import annotations

import numpy as np
import pytest

from server.model import Robot, load_robot


@pytest.fixture(scope="session")
def robot() -> Robot:
    """The default robot (the README, "The robot file")."""
    return load_robot()


def random_poses(robot: Robot, n: int, seed: int = 0, *, shrink: float = 1.0) -> np.ndarray:
    """n reachable (heave, roll, pitch) poses drawn uniformly in the workspace box [m, rad]."""
    from server.model.workspace import reach_codes

    w = robot.params.workspace
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while sum(len(o) for o in out) < n:
        c = np.column_stack([rng.uniform(*w.heave_range, 4 * n), rng.uniform(*w.roll_range, 4 * n) * shrink,
                             rng.uniform(*w.pitch_range, 4 * n) * shrink])
        out.append(c[reach_codes(robot.params, c) == 0])
    return np.concatenate(out)[:n]
