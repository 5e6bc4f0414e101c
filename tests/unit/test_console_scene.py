"""RobotScene: what the 3D view draws matches the kinematics, and only poses are re-sent."""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator

import numpy as np
import pytest
import viser.transforms as vtf
from viser import _messages as viser_messages

from server.console.scene import RAIL_ANGLES, RobotScene, robot_frame
from server.control.link.sample import Sample
from server.control.safety.supervisor import SafetyState
from server.errors import ConfigError, SceneError
from server.model import kinematics
from server.model.robot import Robot, load_robot

ROBOT = load_robot()

POSE_MESSAGES = (viser_messages.SetPositionMessage, viser_messages.SetOrientationMessage)


def make_sample(pose: tuple[float, float, float], pose_ref: tuple[float, float, float] | None = None,
                index: int = 1, robot: Robot = ROBOT) -> Sample:
    """A loop sample at a pose, its sliders from the inverse kinematics."""
    ref = pose if pose_ref is None else pose_ref
    sliders = tuple(float(s) for s in robot.inverse_kinematics(*pose).sliders)
    slider_ref = tuple(float(s) for s in robot.inverse_kinematics(*ref).sliders)
    zero = (0.0, 0.0, 0.0)
    return Sample(index=index, t=index * 1e-3, period=1e-3, compute=1e-4, late=0.0, slider_ref=slider_ref,  # type: ignore[arg-type]
                  pose_ref=ref, sliders=sliders, slider_velocity=zero, pose=pose, forces=zero,  # type: ignore[arg-type]
                  volts=zero, overruns=0, controller=0, state=SafetyState.RUNNING, flags=0,
                  saturated=(False, False, False), late_cycle=False)


def random_poses(count: int, seed: int) -> list[tuple[float, float, float]]:
    """Reachable poses drawn in the workspace's heave range and ±15° of roll and pitch."""
    rng = np.random.default_rng(seed)
    lo, hi = ROBOT.params.workspace.heave_range
    out = []
    while len(out) < count:
        pose = (float(rng.uniform(lo, hi)), *(float(a) for a in rng.uniform(-0.26, 0.26, 2)))
        if ROBOT.reachable(*pose):
            out.append(pose)
    return out


class Source:
    """A settable sample source (what LoopClient.snapshot is to the console)."""

    def __init__(self) -> None:
        self.sample: Sample | None = None

    def __call__(self) -> Sample | None:
        return self.sample


@pytest.fixture
def scene() -> Iterator[tuple[RobotScene, Source]]:
    source = Source()
    # A slow rate: the tests drive update() themselves; the thread only must not interfere.
    with RobotScene(ROBOT, source, rate=0.1) as started:
        yield started, source


def rotate(wxyz: np.ndarray, vector: np.ndarray) -> np.ndarray:
    return vtf.SO3(np.asarray(wxyz)).apply(vector)


def drawn_joints(scene: RobotScene) -> np.ndarray:
    """World positions of the drawn joint spheres (children of the platform frame)."""
    handles = scene._handles
    return np.array([handles.platform.position + rotate(handles.platform.wxyz, joint.position)
                     for joint in handles.joints])


def test_drawn_joints_equal_kinematics(scene: tuple[RobotScene, Source]) -> None:
    """The spherical joints drawn on the platform frame are where the inverse kinematics puts them."""
    robot_scene, source = scene
    for k, pose in enumerate(random_poses(25, seed=1)):
        source.sample = make_sample(pose, index=k + 1)
        assert robot_scene.update()
        expected = kinematics.inverse_kinematics(ROBOT.geometry, *pose).joints
        np.testing.assert_allclose(drawn_joints(robot_scene), expected, atol=1e-9)


def test_rods_join_slider_and_joint(scene: tuple[RobotScene, Source]) -> None:
    """Each rod runs from its slider's revolute axis on the rail to its spherical joint, at full length."""
    robot_scene, source = scene
    handles = robot_scene._handles
    g, rod_length = ROBOT.geometry.base_radius, ROBOT.geometry.rod_length
    for k, pose in enumerate(random_poses(25, seed=2)):
        source.sample = make_sample(pose, index=k + 1)
        robot_scene.update()
        joints = drawn_joints(robot_scene)
        for i, rod in enumerate(handles.rods):
            assert rod.height == pytest.approx(rod_length)
            half = rotate(rod.wxyz, np.array([0.0, 0.0, rod.height / 2.0]))
            base, tip = rod.position - half, rod.position + half
            slider = handles.sliders[i].position
            np.testing.assert_allclose(base, slider, atol=1e-9)
            np.testing.assert_allclose(base[:2], g * np.array([math.cos(RAIL_ANGLES[i]), math.sin(RAIL_ANGLES[i])]),
                                       atol=1e-12)
            assert slider[2] == pytest.approx(source.sample.sliders[i], abs=1e-12)
            np.testing.assert_allclose(tip, joints[i], atol=1e-9)
            assert np.linalg.norm(tip - base) == pytest.approx(rod_length, abs=1e-12)


def test_ghost_follows_reference(scene: tuple[RobotScene, Source]) -> None:
    """The ghost platform and rods sit at the reference pose, not at the measured one."""
    robot_scene, source = scene
    handles = robot_scene._handles
    poses = random_poses(20, seed=3)
    for k, (pose, ref) in enumerate(zip(poses[::2], poses[1::2], strict=True)):
        source.sample = make_sample(pose, ref, index=k + 1)
        robot_scene.update()
        expected = robot_frame(ROBOT.geometry, ref)
        ik = kinematics.inverse_kinematics(ROBOT.geometry, *ref)
        np.testing.assert_allclose(handles.ghost.position, ik.pose6[:3], atol=1e-12)
        local = ROBOT.geometry.platform_radius * np.column_stack([np.cos(RAIL_ANGLES), np.sin(RAIL_ANGLES),
                                                                  np.zeros(3)])
        ghost_joints = handles.ghost.position + rotate(handles.ghost.wxyz, local)
        np.testing.assert_allclose(ghost_joints, ik.joints, atol=1e-9)
        for i, rod in enumerate(handles.ghost_rods):
            np.testing.assert_allclose(rod.position, expected.rod_centres[i], atol=1e-12)
        assert not np.allclose(handles.ghost.position, handles.platform.position, atol=1e-6) or \
            not np.allclose(handles.ghost.wxyz, handles.platform.wxyz, atol=1e-6)


def test_home_pose_without_sample(scene: tuple[RobotScene, Source]) -> None:
    """While the loop starts (no sample) the robot is drawn at its home pose."""
    robot_scene, _ = scene
    np.testing.assert_allclose(drawn_joints(robot_scene), ROBOT.home.joints, atol=1e-9)
    heights = [s.position[2] for s in robot_scene._handles.sliders]
    np.testing.assert_allclose(heights, ROBOT.home.sliders, atol=1e-12)


def test_only_poses_after_first_frame(scene: tuple[RobotScene, Source]) -> None:
    """After the meshes, a new sample sends pose messages only and an unchanged one sends nothing."""
    robot_scene, source = scene
    sent: list[object] = []
    connection = robot_scene.server._websock_server
    original = connection.queue_message

    def spy(message: viser_messages.Message) -> None:
        sent.append(message)
        original(message)

    connection.queue_message = spy  # type: ignore[method-assign]
    poses = random_poses(10, seed=4)
    for k, pose in enumerate(poses):
        source.sample = make_sample(pose, poses[-1 - k], index=k + 1)
        assert robot_scene.update()
    assert sent, "a changed sample sent nothing"
    assert {type(m) for m in sent} <= set(POSE_MESSAGES), {type(m).__name__ for m in sent}
    names = {m.name for m in sent}  # type: ignore[attr-defined]
    assert {"/platform", "/ghost", "/rod1", "/slider3", "/ghost_rod2"} <= names
    sent.clear()
    assert not robot_scene.update()
    assert sent == []


def test_trail_places_points_at_origin(scene: tuple[RobotScene, Source]) -> None:
    """With the trail on, each distinct platform origin leaves a visible point there; off hides them."""
    robot_scene, source = scene
    handles = robot_scene._handles
    robot_scene.set_trail(True)
    assert handles.trail_root.visible
    poses = random_poses(5, seed=5)
    for k, pose in enumerate(poses):
        source.sample = make_sample(pose, index=k + 1)
        robot_scene.update()
    shown = [p for p in handles.trail if p.visible]
    assert len(shown) == len(poses)
    for point, pose in zip(shown, poses, strict=True):
        np.testing.assert_allclose(point.position, kinematics.inverse_kinematics(ROBOT.geometry, *pose).pose6[:3],
                                   atol=1e-12)
    robot_scene.set_trail(False)
    assert not handles.trail_root.visible
    assert not any(p.visible for p in handles.trail)


def test_unassembled_sample_keeps_last_picture(scene: tuple[RobotScene, Source]) -> None:
    """A NaN pose (a doubtful measurement) leaves the last good picture and raises nothing."""
    robot_scene, source = scene
    source.sample = make_sample(random_poses(1, seed=6)[0])
    robot_scene.update()
    before = robot_scene._handles.platform.position.copy()
    bad = make_sample(ROBOT.home.pose, index=99)
    source.sample = Sample(**{**bad.__dict__, "pose": (math.nan, 0.0, 0.0)})
    assert not robot_scene.update()
    np.testing.assert_array_equal(robot_scene._handles.platform.position, before)


@pytest.mark.parametrize("rate", [0.0, -1.0, math.nan, 1000.0])
def test_bad_rate_is_refused(rate: float) -> None:
    """A scene rate outside [0.1, 240] Hz is a ConfigError naming the unit and the bound."""
    with pytest.raises(ConfigError, match=r"rate must be in \[0.1, 240\] Hz"):
        RobotScene(ROBOT, lambda: None, rate=rate)


def test_stop_frees_port_and_restarts() -> None:
    """After stop() the viser port accepts no connection; a restarted scene draws the robot afresh."""
    scene = RobotScene(ROBOT, lambda: None)
    scene.start()
    port = scene.port
    scene.stop()
    with socket.socket() as sock, pytest.raises(OSError):
        sock.connect(("127.0.0.1", port))
    with pytest.raises(SceneError, match="not started"):
        scene.update()
    with scene:
        assert len(scene._handles.sliders) == 3
        np.testing.assert_allclose(drawn_joints(scene), ROBOT.home.joints, atol=1e-9)
        with pytest.raises(SceneError, match="already started"):
            scene.start()
