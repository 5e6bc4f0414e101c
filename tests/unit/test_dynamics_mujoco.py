"""Dynamics against MuJoCo, an independent multibody engine (soft loop closure made tight)."""

from __future__ import annotations

import numpy as np
import pytest

from server.model import load_robot
from tests.conftest import random_poses

mujoco = pytest.importorskip("mujoco")

from server.model.mjcf import MujocoRobot, build_mjcf  # noqa: E402

ROBOT = load_robot()
N_STATES = 250


def _robot_with_payload():
    params = ROBOT.params.replace(inertia={"payload_mass": 3.0, "payload_com": [0.02, -0.01, 0.06],
                                           "payload_inertia": [0.02, 0.03, 0.025]})
    from server.model import Robot

    return Robot(params)


@pytest.fixture(scope="module", params=["default", "payload"])
def pair(request):
    robot = ROBOT if request.param == "default" else _robot_with_payload()
    return robot, MujocoRobot.build(robot.params)


def test_mjcf_compiles_with_the_expected_structure():
    """The MJCF has 3 slide + 3 hinge + 1 free joint, 3 connect equalities and 3 motors."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(ROBOT.params))
    assert (model.njnt, model.nv, model.neq, model.nu) == (7, 12, 3, 3)
    assert model.opt.gravity[2] == pytest.approx(-ROBOT.params.gravity)
    slide = model.joint("s1").dofadr[0]
    assert model.dof_armature[slide] == pytest.approx(ROBOT.params.drive.reflected_inertia)


def test_state_from_our_kinematics_closes_the_loops(pair):
    """qpos from our FK puts every rod tip on its platform joint."""
    robot, mj = pair
    for p in random_poses(robot, 20, 11):
        mj.set_state(robot.inverse_kinematics(*p).sliders)
        assert mj.closure_error() < 1e-12


def test_inverse_dynamics_forces_give_mujoco_the_requested_accelerations(pair):
    """Our inverse-dynamics forces make MuJoCo's slider accelerations match within 1% (250 states)."""
    robot, mj = pair
    rng = np.random.default_rng(2024)
    errors = []
    for p in random_poses(robot, N_STATES, 7):
        s = robot.inverse_kinematics(*p).sliders
        sd = rng.normal(0.0, 0.3, 3)
        sdd = rng.normal(0.0, 3.0, 3)
        mj.set_state(s, sd)
        f = robot.inverse_dynamics(s, sd, sdd, friction=False)
        errors.append(np.linalg.norm(mj.slider_accelerations(f) - sdd) / np.linalg.norm(sdd))
    assert len(errors) == N_STATES
    assert max(errors) < 0.01, f"max relative error {max(errors):.3g}"


def test_velocity_terms_alone_match_mujoco():
    """Without gravity, C(s, ṡ)·ṡ alone keeps MuJoCo's sliders unaccelerated (1% of M⁻¹·C·ṡ)."""
    from server.model import Robot

    robot = Robot(ROBOT.params.replace(gravity=0.0))
    mj = MujocoRobot.build(robot.params)
    rng = np.random.default_rng(5)
    for p in random_poses(robot, 60, 9):
        s = robot.inverse_kinematics(*p).sliders
        sd = rng.normal(0.0, 0.6, 3)
        mj.set_state(s, sd)
        c = robot.dynamics.coriolis(s, sd)
        # What leaving the velocity terms out would do, as the scale.
        scale = np.linalg.norm(robot.forward_dynamics(s, sd, np.zeros(3), friction=False))
        assert scale > 0.0
        assert np.linalg.norm(mj.slider_accelerations(c)) < 0.01 * scale


def test_gravity_at_rest_matches_mujoco(pair):
    """G(s) equals MuJoCo's holding forces at rest within 0.5%."""
    robot, mj = pair
    for p in random_poses(robot, 60, 13):
        s = robot.inverse_kinematics(*p).sliders
        mj.set_state(s)
        g_ours = robot.dynamics.gravity(s)
        g_mj = mj.gravity_forces()
        assert np.abs(g_mj - g_ours).max() < 0.005 * np.abs(g_ours).max()


def test_mass_matrix_matches_mujoco(pair):
    """M(s) equals the inverse of MuJoCo's force-to-slider-acceleration map within 1%."""
    robot, mj = pair
    for p in random_poses(robot, 30, 17):
        s = robot.inverse_kinematics(*p).sliders
        mj.set_state(s)
        a0 = mj.slider_accelerations(np.zeros(3))
        inv_m = np.column_stack([mj.slider_accelerations(e) - a0 for e in np.eye(3)])
        m = robot.dynamics.mass_matrix(s)
        assert np.abs(np.linalg.inv(inv_m) - m).max() < 0.01 * np.abs(m).max()
