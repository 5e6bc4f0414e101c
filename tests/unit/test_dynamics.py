"""Dynamics (server.model.dynamics): regressor, M/C/G properties, energy, base parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.errors import ConvergenceError, DynamicsError, KinematicsError
from server.model import dynamics as dyn
from server.model import load_robot
from tests.conftest import random_poses

ROBOT = load_robot()
PARAMS = ROBOT.params
PHI = dyn.standard_parameters(PARAMS)
MODEL = dyn.DynamicModel.from_params(PARAMS)
MODEL_K = dyn.DynamicModel.from_params(PARAMS, route="regressor")


def _states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n random workspace states: sliders [m], velocities [m/s], accelerations [m/s²]."""
    rng = np.random.default_rng(seed)
    s = np.asarray(ROBOT.inverse_kinematics_batch(random_poses(ROBOT, n, seed)).sliders)
    return s, rng.normal(0.0, 0.3, (n, 3)), rng.normal(0.0, 3.0, (n, 3))


S, SD, SDD = _states(40, 1)


def test_standard_parameter_names_match_the_vector():
    """Φ has one named entry per standard parameter, with the robot file's values."""
    ine = PARAMS.inertia
    assert len(dyn.STANDARD_PARAMETER_NAMES) == len(set(dyn.STANDARD_PARAMETER_NAMES)) == PHI.size == 34
    named = dict(zip(dyn.STANDARD_PARAMETER_NAMES, PHI, strict=True))
    assert named["platform.m"] == ine.platform_mass
    assert named["platform.mz"] == pytest.approx(ine.platform_mass * ine.platform_com[2])
    assert named["platform.Ixx"] == pytest.approx(0.025 + 4.0 * 0.015 ** 2)
    assert named["rod2.mx"] == pytest.approx(ine.rod_mass * ine.rod_com)
    assert named["rod3.Izz"] == pytest.approx(ine.rod_inertia + ine.rod_mass * ine.rod_com ** 2)
    assert named["drive1.Ja"] == pytest.approx(PARAMS.drive.reflected_inertia)
    assert named["drive3.fc"] == PARAMS.drive.coulomb_friction


def test_payload_merges_into_the_platform():
    """A payload adds its mass, first moment and parallel-axis inertia to the platform entries."""
    heavy = PARAMS.replace(inertia={"payload_mass": 2.0, "payload_com": [0.01, -0.02, 0.05],
                                    "payload_inertia": [0.01, 0.02, 0.015]})
    phi = dyn.standard_parameters(heavy)
    c = np.array([0.01, -0.02, 0.05])
    assert phi[0] == pytest.approx(6.0)
    np.testing.assert_allclose(phi[1:4], PHI[1:4] + 2.0 * c, atol=1e-15)
    i_o = np.diag([0.01, 0.02, 0.015]) + 2.0 * (c @ c * np.eye(3) - np.outer(c, c))
    np.testing.assert_allclose(phi[[4, 5, 6, 7, 8, 9]] - PHI[[4, 5, 6, 7, 8, 9]],
                               i_o[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], atol=1e-15)
    np.testing.assert_array_equal(phi[10:], PHI[10:])


def test_regressor_times_phi_is_inverse_dynamics():
    """K(s, ṡ, s̈)·Φ equals the Newton–Euler inverse dynamics, friction included (eq. 12)."""
    for s, sd, sdd in zip(S, SD, SDD, strict=True):
        k = dyn.regressor(PARAMS, s, sd, sdd)
        assert k.shape == (3, 34)
        np.testing.assert_allclose(k @ PHI, MODEL.inverse_dynamics(s, sd, sdd), rtol=1e-11, atol=1e-10)


def test_regressor_batch_stacks_the_single_regressors():
    """regressor_batch row block k equals regressor at state k."""
    big = dyn.regressor_batch(PARAMS, S, SD, SDD)
    assert big.shape == (3 * len(S), 34)
    for k in (0, 7, len(S) - 1):
        np.testing.assert_allclose(big[3 * k:3 * k + 3], dyn.regressor(PARAMS, S[k], SD[k], SDD[k]),
                                   rtol=1e-11, atol=1e-10)


def test_direct_and_regressor_routes_agree():
    """M, C, G, friction, inverse and forward dynamics are the same by both routes (eqs. 13–18)."""
    for s, sd, sdd in zip(S[:15], SD[:15], SDD[:15], strict=True):
        a, b = MODEL.terms(s, sd), MODEL_K.terms(s, sd)
        for x, y in ((a.M, b.M), (a.C, b.C), (a.G, b.G), (a.friction, b.friction), (a.coriolis, b.coriolis)):
            np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(MODEL.inverse_dynamics(s, sd, sdd), MODEL_K.inverse_dynamics(s, sd, sdd),
                                   rtol=1e-11, atol=1e-10)
        f = MODEL.inverse_dynamics(s, sd, sdd)
        np.testing.assert_allclose(MODEL_K.forward_dynamics(s, sd, f), sdd, rtol=1e-9, atol=1e-10)


def test_terms_reassemble_inverse_dynamics():
    """M·s̈ + C·ṡ + G + friction equals the inverse dynamics, and C·ṡ equals coriolis()."""
    for s, sd, sdd in zip(S, SD, SDD, strict=True):
        t = MODEL.terms(s, sd)
        np.testing.assert_allclose(t.M @ sdd + t.C @ sd + t.G + t.friction,
                                   MODEL.inverse_dynamics(s, sd, sdd), rtol=1e-11, atol=1e-10)
        np.testing.assert_allclose(t.C @ sd, t.coriolis, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(MODEL.coriolis(s, sd), t.coriolis, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(MODEL.gravity(s), t.G, rtol=1e-12)
        np.testing.assert_allclose(MODEL.mass_matrix(s), t.M, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(MODEL.friction(sd), t.friction, rtol=1e-12)


def test_mass_matrix_is_symmetric_positive_definite():
    """M(s) is symmetric and positive definite over the workspace."""
    s_all = np.asarray(ROBOT.inverse_kinematics_batch(random_poses(ROBOT, 300, 5)).sliders)
    for s in s_all:
        m = MODEL.mass_matrix(s)
        np.testing.assert_allclose(m, m.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(m)[0] > 0.0


def test_mdot_minus_2c_is_skew_symmetric():
    """Ṁ − 2C is skew-symmetric (Christoffel C), Ṁ by 4th-order central differences along ṡ."""
    h = 1e-4
    for s, sd in zip(S, SD, strict=True):
        m = [MODEL.mass_matrix(s + k * h * sd) for k in (-2, -1, 1, 2)]
        mdot = (8.0 * (m[2] - m[1]) - (m[3] - m[0])) / (12.0 * h)
        n = mdot - 2.0 * MODEL.coriolis_matrix(s, sd)
        assert np.abs(n + n.T).max() < 1e-8 * np.abs(mdot).max()
        assert np.abs(n).max() > 0.1 * np.abs(mdot).max()  # the check is not vacuous


def test_gravity_is_the_gradient_of_the_potential():
    """G = ∂V/∂s, V the gravitational potential (central differences)."""
    h = 1e-6
    for s in S[:15]:
        grad = [(MODEL.energy(s + h * e, np.zeros(3)).potential - MODEL.energy(s - h * e, np.zeros(3)).potential)
                / (2 * h) for e in np.eye(3)]
        np.testing.assert_allclose(MODEL.gravity(s), grad, rtol=1e-7, atol=1e-7)


def test_lagrange_equations_give_the_inverse_dynamics():
    """d/dt(∂T/∂ṡ) − ∂T/∂s + ∂V/∂s equals F (friction off), T = ½ṡᵀMṡ, by finite differences."""
    h = 1e-5
    for s, sd, sdd in zip(S[:15], SD[:15], SDD[:15], strict=True):
        def momentum(t, s=s, sd=sd, sdd=sdd):
            return MODEL.mass_matrix(s + sd * t + 0.5 * sdd * t * t) @ (sd + sdd * t)
        dp = (momentum(h) - momentum(-h)) / (2 * h)
        dts = [(MODEL.energy(s + h * e, sd).kinetic - MODEL.energy(s - h * e, sd).kinetic) / (2 * h)
               for e in np.eye(3)]
        f = dp - np.array(dts) + MODEL.gravity(s)
        np.testing.assert_allclose(f, MODEL.inverse_dynamics(s, sd, sdd, friction=False), rtol=1e-6, atol=1e-6)


def test_energy_balance_along_a_trajectory():
    """∫F·ṡ dt equals the change of kinetic + potential energy along a smooth trajectory (friction off)."""
    s0 = np.asarray(ROBOT.home.sliders)
    t = np.linspace(0.0, 1.0, 4001)
    w = 2 * np.pi * np.array([0.7, 1.1, 1.6])
    amp = np.array([0.03, -0.025, 0.02])
    s = s0 + amp * np.sin(np.outer(t, w))
    sd = amp * w * np.cos(np.outer(t, w))
    sdd = -amp * w ** 2 * np.sin(np.outer(t, w))
    power = np.array([MODEL.inverse_dynamics(a, b, c, friction=False) @ b for a, b, c in zip(s, sd, sdd, strict=True)])
    work = np.sum((power[1:] + power[:-1]) * 0.5 * np.diff(t))
    e0, e1 = MODEL.energy(s[0], sd[0]).total, MODEL.energy(s[-1], sd[-1]).total
    assert work == pytest.approx(e1 - e0, rel=1e-6, abs=1e-6)


def test_rigid_vertical_translation_matches_newton():
    """Equal slider accelerations at home translate the robot: ΣF = m_total·(a + g) + 3·Ja·a."""
    ine = PARAMS.inertia
    m_total = ine.platform_mass + 3 * (ine.slider_mass + ine.rod_mass)
    for a in (-4.0, 0.0, 2.5):
        f = MODEL.inverse_dynamics(ROBOT.home.sliders, np.zeros(3), np.full(3, a), friction=False)
        assert f.sum() == pytest.approx(m_total * (a + PARAMS.gravity) + 3 * PARAMS.drive.reflected_inertia * a,
                                        rel=1e-12)
        np.testing.assert_allclose(f, f.mean(), rtol=1e-9)  # symmetric legs share it


def test_friction_is_viscous_plus_coulomb():
    """friction(ṡ) = fv·ṡ + fc·sign(ṡ), zero at rest."""
    fv, fc = PARAMS.drive.viscous_friction, PARAMS.drive.coulomb_friction
    np.testing.assert_allclose(MODEL.friction([0.1, -0.2, 0.0]), [fv * 0.1 + fc, -fv * 0.2 - fc, 0.0])


def test_pose_argument_gives_the_same_answer():
    """Passing the FK solution gives the same forces as letting the model solve FK."""
    for s, sd, sdd in zip(S[:5], SD[:5], SDD[:5], strict=True):
        fk = ROBOT.forward_kinematics(s)
        np.testing.assert_allclose(MODEL.inverse_dynamics(s, sd, sdd, pose=fk), MODEL.inverse_dynamics(s, sd, sdd),
                                   rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(MODEL.terms(s, sd, pose=fk).M, MODEL.mass_matrix(s), rtol=1e-10, atol=1e-10)


def test_robot_binds_the_nominal_model():
    """robot.inverse_dynamics and robot.forward_dynamics use the robot file's parameters."""
    s, sd, sdd = S[3], SD[3], SDD[3]
    f = ROBOT.inverse_dynamics(s, sd, sdd)
    np.testing.assert_allclose(f, MODEL.inverse_dynamics(s, sd, sdd), rtol=1e-10)
    np.testing.assert_allclose(ROBOT.forward_dynamics(s, sd, f), sdd, rtol=1e-9, atol=1e-10)
    np.testing.assert_array_equal(ROBOT.dynamics.parameters, PHI)


BASE = dyn.base_parameters(PARAMS)


def test_base_parameter_count_and_combinations():
    """28 base parameters: 19 rigid-body link combinations, 3 reflected inertias, 6 friction terms."""
    assert BASE.count == 28 and BASE.transform.shape == (28, 34)
    assert sum(not n.startswith("drive") for n in BASE.names) == 19
    assert "rod1.m" not in BASE.names and "rod1.Izz" not in BASE.names
    assert BASE.descriptions[BASE.names.index("slider1.m")].startswith("slider1.m + rod1.m")
    rod = PARAMS.geometry.rod_length
    j = dyn.STANDARD_PARAMETER_NAMES.index("rod1.Izz")
    # A point mass at spherical joint 1 books to the platform as to the rod (m, m·l, m·l²).
    assert BASE.transform[BASE.names.index("platform.m"), j] == pytest.approx(1 / rod ** 2, rel=1e-9)
    assert BASE.transform[BASE.names.index("rod1.mx"), j] == pytest.approx(-1 / rod, rel=1e-9)
    sv = BASE.singular_values
    assert sv[27] > 1e6 * sv[28]  # a clear numerical rank gap


def test_base_regressor_reproduces_the_forces():
    """K_b·φ_b = K·Φ on states not used to find the base parameters."""
    s, sd, sdd = _states(30, 99)
    k = dyn.regressor_batch(PARAMS, s, sd, sdd)
    np.testing.assert_allclose(BASE.base_regressor(k) @ BASE.from_standard(PHI), k @ PHI, rtol=1e-9, atol=1e-9)


def test_model_from_base_parameters_matches_the_nominal_model():
    """A model built from φ_b = T·Φ (regressor route) has the nominal M, C, G and forces."""
    model = dyn.DynamicModel.from_base(PARAMS, BASE, BASE.from_standard(PHI))
    assert model.route == "regressor"
    for s, sd, sdd in zip(S[:10], SD[:10], SDD[:10], strict=True):
        a, b = model.terms(s, sd), MODEL.terms(s, sd)
        np.testing.assert_allclose(a.M, b.M, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(a.C, b.C, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(a.G, b.G, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(model.inverse_dynamics(s, sd, sdd), MODEL.inverse_dynamics(s, sd, sdd),
                                   rtol=1e-9, atol=1e-9)


def test_base_parameters_of_another_geometry_are_refused():
    """from_base refuses base parameters computed for a different geometry."""
    other = PARAMS.replace(geometry={"rod_length": 0.32})
    with pytest.raises(DynamicsError, match="geometry"):
        dyn.DynamicModel.from_base(other, BASE, np.zeros(BASE.count))
    with pytest.raises(DynamicsError, match="28"):
        BASE.to_standard(np.zeros(5))


def test_bad_inputs_raise_clear_errors():
    """Wrong shapes, non-finite values and unassemblable sliders raise named errors."""
    s = ROBOT.home.sliders
    with pytest.raises(DynamicsError, match=r"velocity must be 3 values \[m/s\]"):
        MODEL.inverse_dynamics(s, [0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(DynamicsError, match="finite"):
        MODEL.inverse_dynamics(s, [math.nan, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(DynamicsError, match="sliders must be finite"):
        MODEL.mass_matrix([math.inf, 0.1, 0.1])
    with pytest.raises(KinematicsError):
        MODEL.gravity([0.1, 0.1, 0.9])
    with pytest.raises(DynamicsError, match="phi must have 34"):
        dyn.DynamicModel(PARAMS.geometry, np.zeros(3))
    with pytest.raises(DynamicsError, match="route"):
        dyn.DynamicModel(PARAMS.geometry, PHI, route="fast")  # type: ignore[arg-type]
    with pytest.raises(DynamicsError, match=r"\(N, 3\)"):
        dyn.regressor_batch(PARAMS, np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((5, 3)))
    # The model keeps working after an error (its warm start is reset).
    assert MODEL.gravity(s).sum() == pytest.approx(MODEL.gravity(s).sum())


def test_convergence_error_is_a_kinematics_error():
    """An unassemblable slider set is reported by the kinematics error tree."""
    with pytest.raises(ConvergenceError):
        MODEL.inverse_dynamics([0.1, 0.1, 0.9], np.zeros(3), np.zeros(3))
