"""Kinematics (server.model.kinematics): round trips, constraints, exact rates vs finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from server.errors import ConvergenceError, KinematicsError, SingularityError, UnreachableError
from server.model import Robot, load_robot
from server.model import kinematics as kin
from server.model._kernels import COS, SIN
from tests.conftest import random_poses

ROBOT = load_robot()
W = ROBOT.params.workspace
SETTINGS = settings(derandomize=True, max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.filter_too_much])

poses = st.tuples(st.floats(*W.heave_range), st.floats(*W.roll_range), st.floats(*W.pitch_range))


def _reachable(p) -> bool:
    return ROBOT.reachable(*p).reachable


@SETTINGS
@given(poses)
def test_fk_of_ik_is_identity(p):
    """FK(IK(p)) = p to 1e-10 over the workspace, parasitic motions included."""
    assume(_reachable(p))
    ik = ROBOT.inverse_kinematics(*p)
    fk = ROBOT.forward_kinematics(ik.sliders)
    assert np.allclose([fk.heave, fk.roll, fk.pitch], p, rtol=0, atol=1e-10)
    assert np.allclose([fk.x, fk.y, fk.yaw], [ik.x, ik.y, ik.yaw], rtol=0, atol=1e-10)
    assert np.allclose(fk.rod_angles, ik.rod_angles, rtol=0, atol=1e-10)


@SETTINGS
@given(poses, st.integers(0, 2**31 - 1))
def test_ik_of_fk_is_identity(p, seed):
    """IK(FK(s)) = s to 1e-10 for slider sets reached from the workspace, warm or cold started."""
    assume(_reachable(p))
    s = ROBOT.inverse_kinematics(*p).sliders
    rng = np.random.default_rng(seed)
    fk = ROBOT.forward_kinematics(s)
    warm = ROBOT.forward_kinematics(s + rng.normal(0, 1e-4, 3))
    fk2 = ROBOT.forward_kinematics(s, warm)
    for sol in (fk, fk2):
        back = ROBOT.inverse_kinematics(sol.heave, sol.roll, sol.pitch)
        assert np.allclose(back.sliders, s, rtol=0, atol=1e-10)


@SETTINGS
@given(poses)
def test_rods_keep_length_and_joints_their_leg_plane(p):
    """Every rod is l long and every joint lies in its leg plane (t_i·P_i = 0) to 1e-12."""
    assume(_reachable(p))
    ik = ROBOT.inverse_kinematics(*p)
    g, h, rod = ROBOT.geometry.base_radius, ROBOT.geometry.platform_radius, ROBOT.geometry.rod_length
    fk = ROBOT.forward_kinematics(ik.sliders)
    for sol_joints, s in ((ik.joints, ik.sliders), (fk.joints, fk.sliders)):
        for i in range(3):
            b = np.array([g * COS[i], g * SIN[i], s[i]])
            assert abs(np.linalg.norm(sol_joints[i] - b) - rod) < 1e-12
            assert abs(-SIN[i] * sol_joints[i, 0] + COS[i] * sol_joints[i, 1]) < 1e-12
        # The joints form the platform's triangle: sides l_m = h·√3 (paper eqs. 1-3).
        for i, j in ((0, 1), (0, 2), (1, 2)):
            assert abs(np.linalg.norm(sol_joints[i] - sol_joints[j]) - h * math.sqrt(3)) < 1e-12


def test_joints_match_the_pose():
    """IK's joints are p + R·h·e_i with R = Rz(yaw)Ry(pitch)Rx(roll) (paper eq. 6)."""
    from scipy.spatial.transform import Rotation

    for p in random_poses(ROBOT, 50, seed=1):
        ik = ROBOT.inverse_kinematics(*p)
        r = Rotation.from_euler("xyz", [p[1], p[2], ik.yaw]).as_matrix()  # extrinsic x-y-z
        local = ROBOT.geometry.platform_radius * np.column_stack([COS, SIN, np.zeros(3)])
        expect = np.array([ik.x, ik.y, p[0]]) + local @ r.T
        assert np.allclose(ik.joints, expect, atol=1e-14)
        assert ik.yaw == pytest.approx(math.atan2(math.sin(p[2]) * math.sin(p[1]), math.cos(p[1]) + math.cos(p[2])))


def test_home_pose():
    """At home every slider is at the same height and every rod at about −72.5° (the paper's −2π/5)."""
    home = ROBOT.home
    assert np.ptp(home.sliders) < 1e-15
    assert home.sliders[0] == pytest.approx(0.45 - math.sqrt(0.3**2 - 0.09**2))
    assert np.allclose(np.degrees(home.rod_angles), math.degrees(-math.acos(0.09 / 0.3)), atol=1e-9)
    assert abs(home.x) < 1e-15 and abs(home.y) < 1e-15 and home.yaw == 0.0


def test_batch_ik_equals_single():
    """The vectorised IK gives the single-pose answers, and NaN rows for unassemblable poses."""
    p = random_poses(ROBOT, 200, seed=2)
    p = np.vstack([p, [[0.45, float("nan"), 0.0]]])
    batch = ROBOT.inverse_kinematics_batch(p)
    for k in range(200):
        one = ROBOT.inverse_kinematics(*p[k])
        assert np.array_equal(batch.sliders[k], one.sliders)
        assert np.array_equal(batch.pose6[k], one.pose6)
    assert batch.assembled[:200].all() and not batch.assembled[200]
    assert np.isnan(batch.sliders[200]).all()
    assert not batch.sliders.flags.writeable


def test_jacobian_matches_finite_differences():
    """Analytic J⁻¹ (ṡ = J⁻¹·Ẋ) and D (parasitic rates) match central differences of IK."""
    eps = 1e-6
    for p in random_poses(ROBOT, 40, seed=3):
        ik = ROBOT.inverse_kinematics(*p)
        jac, jinv, dmap = kin.velocity_jacobians(ROBOT.geometry, ik.pose6, ik.sliders)
        fd_s, fd_dep = np.empty((3, 3)), np.empty((3, 3))
        for k in range(3):
            dp = np.zeros(3)
            dp[k] = eps
            a, b = ROBOT.inverse_kinematics(*(p + dp)), ROBOT.inverse_kinematics(*(p - dp))
            fd_s[:, k] = (a.sliders - b.sliders) / (2 * eps)
            fd_dep[:, k] = (a.pose6[[0, 1, 5]] - b.pose6[[0, 1, 5]]) / (2 * eps)
        assert np.allclose(jinv, fd_s, atol=1e-8, rtol=1e-7)
        assert np.allclose(dmap, fd_dep, atol=1e-8, rtol=1e-7)
        assert np.allclose(jac @ jinv, np.eye(3), atol=1e-12)


def _path(p0, v, a):
    """A task-space path through p0 with rate v and acceleration a at t = 0."""
    return lambda t: p0 + v * t + 0.5 * a * t * t


def test_accelerations_match_finite_differences():
    """s̈, the velocity-product term, rod and parasitic accelerations match second differences."""
    rng = np.random.default_rng(4)
    h = 1e-4
    for p in random_poses(ROBOT, 30, seed=4, shrink=0.9):
        v = rng.normal(0, [0.1, 0.5, 0.5])
        a = rng.normal(0, [1.0, 5.0, 5.0])
        m = ROBOT.motion_from_task(*p, v, a)
        f = _path(p, v, a)

        def full(t, f=f):
            ik = ROBOT.inverse_kinematics(*f(t))
            return np.concatenate([ik.sliders, ik.pose6, ik.rod_angles, ik.joints.ravel()])

        y0, yp, ym = full(0.0), full(h), full(-h)
        d1 = (yp - ym) / (2 * h)
        d2 = (yp - 2 * y0 + ym) / (h * h)
        assert np.allclose(m.velocity, d1[:3], atol=1e-8)
        assert np.allclose(m.pose_dot, d1[3:9], atol=1e-8)
        assert np.allclose(m.rod_rates, d1[9:12], atol=1e-7)
        assert np.allclose(m.joint_velocities.ravel(), d1[12:], atol=1e-8)
        assert np.allclose(m.acceleration, d2[:3], atol=2e-5, rtol=1e-5)
        assert np.allclose(m.pose_ddot, d2[3:9], atol=2e-5, rtol=1e-5)
        assert np.allclose(m.rod_accels, d2[9:12], atol=2e-4, rtol=1e-5)
        assert np.allclose(m.joint_accels.ravel(), d2[12:], atol=2e-5, rtol=1e-5)
        # The bias is what s̈ has at zero task acceleration.
        m0 = ROBOT.motion_from_task(*p, v, np.zeros(3))
        assert np.allclose(m0.acceleration, m.slider_bias, atol=1e-12)
        assert np.allclose(m.acceleration, m.inverse_jacobian @ a + m.slider_bias, atol=1e-12)


def test_angular_velocity_and_acceleration_match_rotation_derivative():
    """ω and ω̇ match finite differences of R(t): [ω]× = Ṙ·Rᵀ."""
    from server.model._kernels import rotation

    rng = np.random.default_rng(5)
    h = 1e-5
    for p in random_poses(ROBOT, 20, seed=5):
        v, a = rng.normal(0, [0.1, 0.5, 0.5]), rng.normal(0, [1, 5, 5])
        m = ROBOT.motion_from_task(*p, v, a)
        f = _path(p, v, a)

        def rot(t, f=f):
            ik = ROBOT.inverse_kinematics(*f(t))
            return rotation(ik.pose6[3], ik.pose6[4], ik.pose6[5])

        def omega(t):
            w = (rot(t + h) - rot(t - h)) / (2 * h) @ rot(t).T
            return np.array([w[2, 1], w[0, 2], w[1, 0]])

        assert np.allclose(m.omega, omega(0.0), atol=1e-7)
        assert np.allclose(m.omega_dot, (omega(1e-3) - omega(-1e-3)) / 2e-3, atol=1e-4, rtol=1e-4)


def test_motion_from_sliders_inverts_motion_from_task():
    """From ṡ, s̈ the FK velocity problem gives back the task rates and accelerations."""
    rng = np.random.default_rng(6)
    for p in random_poses(ROBOT, 30, seed=6):
        v, a = rng.normal(0, [0.1, 0.5, 0.5]), rng.normal(0, [1, 5, 5])
        m = ROBOT.motion_from_task(*p, v, a)
        fk = ROBOT.forward_kinematics(ROBOT.inverse_kinematics(*p).sliders)
        back = ROBOT.motion_from_sliders(fk, m.velocity, m.acceleration)
        assert np.allclose(back.pose_dot[[2, 3, 4]], v, atol=1e-9)
        assert np.allclose(back.pose_ddot[[2, 3, 4]], a, atol=1e-8)
        assert np.allclose(back.jacobian, ROBOT.jacobian(*p), atol=1e-12)


def test_fk_reports_iterations_and_warm_start_is_faster():
    """Warm starts from the previous sample converge in fewer iterations than the cold −2π/5 guess."""
    s = ROBOT.inverse_kinematics(0.47, 0.2, -0.15).sliders
    cold = ROBOT.forward_kinematics(s)
    near = ROBOT.forward_kinematics(ROBOT.inverse_kinematics(0.4701, 0.2001, -0.1501).sliders)
    warm = ROBOT.forward_kinematics(s, near)
    assert cold.iterations >= 2 and 1 <= warm.iterations < cold.iterations
    assert cold.residual < 1e-12 and warm.residual < 1e-12
    assert ROBOT.forward_kinematics(s, warm).iterations == 0


def test_fk_tolerance_is_the_user_epsilon():
    """A loose tolerance stops earlier with a residual below it (eq. 4)."""
    s = ROBOT.inverse_kinematics(0.42, 0.3, 0.2).sliders
    loose = ROBOT.forward_kinematics(s, tol=1e-4)
    tight = ROBOT.forward_kinematics(s, tol=1e-14)
    assert loose.residual < 1e-4 and loose.iterations < tight.iterations


def test_fk_failures_are_errors_not_answers():
    """Unassemblable sliders fail to converge; a singular guess and NaN are refused clearly."""
    with pytest.raises(ConvergenceError, match="did not converge") as exc:
        ROBOT.forward_kinematics([0.1, 0.9, 0.1])
    assert exc.value.iterations == 50
    with pytest.raises(SingularityError, match="singular"):
        ROBOT.forward_kinematics(ROBOT.home.sliders, [0.0] * 3)  # horizontal rods
    with pytest.raises(KinematicsError, match=r"sliders must be finite \[m\]"):
        ROBOT.forward_kinematics([0.1, float("nan"), 0.1])
    with pytest.raises(KinematicsError, match=r"3 heights"):
        ROBOT.forward_kinematics([0.1, 0.1])
    with pytest.raises(KinematicsError, match=r"tol must be a positive"):
        ROBOT.forward_kinematics(ROBOT.home.sliders, tol=0.0)


def test_ik_refuses_unassemblable_and_non_finite_poses():
    """IK of a pose no rod can reach names the rod; NaN is refused."""
    # offset g - h = 0.09 m: little room to tilt
    short = Robot(ROBOT.params.replace(geometry={"rod_length": 0.1}, inertia={"rod_com": 0.05}))
    with pytest.raises(UnreachableError, match=r"rod 1 .* cannot reach") as exc:
        short.inverse_kinematics(0.45, 0.0, 0.6)
    assert exc.value.reason == "assembly"
    assert not short.inverse_kinematics_batch([[0.45, 0.0, 0.6]]).assembled[0]
    with pytest.raises(KinematicsError, match="must be finite"):
        ROBOT.inverse_kinematics(0.45, float("nan"), 0.0)
    with pytest.raises(UnreachableError, match="roll_range"):
        ROBOT.inverse_kinematics(0.45, 0.6, 0.0, check=True)


def test_solutions_are_read_only():
    """Solutions hand out read-only arrays so callers cannot corrupt them."""
    ik = ROBOT.inverse_kinematics(0.45, 0.1, 0.0)
    with pytest.raises(ValueError):
        ik.sliders[0] = 0.0
    fk = ROBOT.forward_kinematics(ik.sliders)
    with pytest.raises(ValueError):
        fk.rod_angles[0] = 0.0


def test_joint_samples_match_single_motion():
    """The batched task->joint conversion equals IK plus motion_from_task sample by sample."""
    rng = np.random.default_rng(8)
    p = random_poses(ROBOT, 50, seed=8)
    v, a = rng.normal(0, 0.3, (50, 3)), rng.normal(0, 3.0, (50, 3))
    js = kin.joint_samples(ROBOT.geometry, p, v, a)
    assert js.valid.all()
    for k in range(50):
        m = ROBOT.motion_from_task(*p[k], v[k], a[k])
        assert np.allclose(js.velocity[k], m.velocity, atol=1e-14)
        assert np.allclose(js.acceleration[k], m.acceleration, atol=1e-12)
        assert np.array_equal(js.sliders[k], ROBOT.inverse_kinematics(*p[k]).sliders)
    with pytest.raises(KinematicsError, match=r"shape \(N, 3\)"):
        kin.joint_samples(ROBOT.geometry, p, v[:3], a)
