"""The 3D view's replay robot (RobotScene.set_replay): drawn apart from the live one, from the IK of
the recorded pose, hidden when the replay stops; the live robot is untouched."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from server.console.replay import ReplayManager
from server.console.scene import RobotScene, robot_frame
from server.model.robot import load_robot
from tests._console_runs import synthetic_records

ROBOT = load_robot()


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def replay_scene() -> Iterator[tuple[RobotScene, ReplayManager, FakeClock]]:
    clock = FakeClock()
    manager = ReplayManager(clock=clock)
    with RobotScene(ROBOT, lambda: None, rate=0.1) as scene:
        scene.set_replay(manager.scene_pose)
        yield scene, manager, clock


def test_replay_robot_follows_the_recorded_pose(replay_scene: tuple[RobotScene, ReplayManager, FakeClock]) -> None:
    """Hidden without a replay; shown at the offset with the IK of the sample at the clock; hidden on stop."""
    scene, manager, clock = replay_scene
    handles = scene._handles
    live_before = handles.platform.position.copy()
    assert not scene.update_replay() and not scene.replay_visible
    records = synthetic_records(2.0, heave=float(ROBOT.home.pose[0]), amplitude=0.02)
    records["pose"][:, 1] = 0.05  # some roll: the platform turns, the sliders differ
    manager.load("r-test", records, speed=1.0)
    clock.now = 0.7
    assert scene.update_replay() and scene.replay_visible
    k = int(np.searchsorted(records["t"] - records["t"][0], 0.7, side="right")) - 1
    want = robot_frame(ROBOT.geometry, tuple(records["pose"][k]))
    np.testing.assert_allclose(handles.replay_platform.position, want.platform_position, atol=1e-12)
    np.testing.assert_allclose([s.position[2] for s in handles.replay_sliders], want.sliders, atol=1e-12)
    np.testing.assert_allclose([r.position for r in handles.replay_rods], want.rod_centres, atol=1e-12)
    ghost = robot_frame(ROBOT.geometry, tuple(records["pose_ref"][k]))
    np.testing.assert_allclose(handles.replay_ghost.position, ghost.platform_position, atol=1e-12)
    # apart from the live robot: the two bases stand more than two base plates apart
    offset = np.asarray(handles.replay.position)
    assert np.linalg.norm(offset[:2]) > 2.0 * (ROBOT.geometry.base_radius + 0.05)
    np.testing.assert_array_equal(handles.platform.position, live_before)
    assert not scene.update_replay()  # the same sample: nothing sent again
    manager.stop()
    assert scene.update_replay() and not scene.replay_visible
