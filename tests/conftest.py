"""Shared fixtures: the default robot, seeded generators of workspace poses."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from server.model import Robot, load_robot


@pytest.fixture(scope="session", autouse=True)
def prs3_data_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """``PRS3_DATA_DIR`` is a temporary directory for the whole suite (subprocesses inherit it): no
    test writes a runs catalog or run file into the user's data directory."""
    path = tmp_path_factory.mktemp("prs3-data")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PRS3_DATA_DIR", str(path))
        yield path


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
