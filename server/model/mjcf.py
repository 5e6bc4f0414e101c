"""The same robot as an MJCF model for MuJoCo, the independent reference of the dynamics.

Per leg a slider body on a slide joint (armature = the drive's reflected inertia) carrying
a rod body on a hinge about −t_i (so the hinge angle is our rod angle q_i), a free-floating
platform (payload welded to it as a child body), and three ``connect`` equalities joining
the rod tips to the platform's joint sites, with a tight ``solref``/``solimp`` so that the
soft loop closure is nearly hard. Contacts are off; a motor on each slide joint applies the
slider force.

MuJoCo is a test and benchmark dependency, not a runtime one: it is imported inside the
functions that need it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from server.model import kinematics as kin
from server.model._kernels import COS, SIN
from server.model.params import RobotParams

__all__ = ["MujocoRobot", "build_mjcf"]

Array = npt.NDArray[np.float64]

# Rod inertia about its own axis: irrelevant on a hinge about −t_i, but MuJoCo needs a
# positive tensor that satisfies the triangle inequality.
_ROD_AXIAL = 1e-7


def _f(*values: float) -> str:
    return " ".join(f"{v:.17g}" for v in values)


def _full(i: np.ndarray) -> str:
    """MuJoCo ``fullinertia`` order: ixx iyy izz ixy ixz iyz."""
    return _f(i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])


def build_mjcf(params: RobotParams, *, timestep: float = 0.001, solref: tuple[float, float] = (0.002, 1.0),
               solimp: tuple[float, float, float] = (0.9999, 0.9999, 0.001)) -> str:
    """MJCF text of the robot, assembled at the home pose.

    Args:
        params: the robot file.
        timestep: MuJoCo's integration step [s].
        solref: (time constant [s], damping ratio) of the loop-closure constraints.
        solimp: impedance (d0, d_width, width [m]); d near 1 makes the constraint nearly hard.
    """
    g, ine, drv = params.geometry, params.inertia, params.drive
    home = kin.inverse_kinematics(g, g.home_heave, 0.0, 0.0)
    rod_i = ine.rod_inertia
    legs = []
    for i in range(3):
        e = np.array([COS[i], SIN[i], 0.0])
        t = np.array([-SIN[i], COS[i], 0.0])
        z = np.array([0.0, 0.0, 1.0])
        inertia = _ROD_AXIAL * np.outer(e, e) + rod_i * np.outer(t, t) + rod_i * np.outer(z, z)
        com = -ine.rod_com * e
        tip = -g.rod_length * e
        legs.append(f"""
    <body name="slider{i + 1}" pos="{_f(*(g.base_radius * e))}">
      <joint name="s{i + 1}" type="slide" axis="0 0 1" armature="{drv.reflected_inertia:.17g}" ref="0"/>
      <inertial pos="0 0 0" mass="{ine.slider_mass:.17g}" diaginertia="1e-6 1e-6 1e-6"/>
      <body name="rod{i + 1}" pos="0 0 0">
        <joint name="q{i + 1}" type="hinge" axis="{_f(*(-t))}" pos="0 0 0"/>
        <inertial pos="{_f(*com)}" mass="{ine.rod_mass:.17g}" fullinertia="{_full(inertia)}"/>
        <site name="tip{i + 1}" pos="{_f(*tip)}"/>
      </body>
    </body>""")
    plat_sites = "".join(
        f'\n      <site name="joint{i + 1}" pos="{_f(g.platform_radius * COS[i], g.platform_radius * SIN[i], 0.0)}"/>'
        for i in range(3))
    payload = ""
    if ine.payload_mass > 0.0:
        payload_inertia = _full(np.array(ine.payload_inertia))
        payload = f"""
      <body name="payload" pos="0 0 0">
        <inertial pos="{_f(*ine.payload_com)}" mass="{ine.payload_mass:.17g}" fullinertia="{payload_inertia}"/>
      </body>"""
    platform_com, platform_mass = _f(*ine.platform_com), f"{ine.platform_mass:.17g}"
    platform_inertia = _full(np.array(ine.platform_inertia))
    eq = "".join(f'\n    <connect name="leg{i + 1}" site1="tip{i + 1}" site2="joint{i + 1}" '
                 f'solref="{_f(*solref)}" solimp="{_f(*solimp)}"/>' for i in range(3))
    motors = "".join(f'\n    <motor name="m{i + 1}" joint="s{i + 1}" gear="1" ctrllimited="false"/>'
                     for i in range(3))
    return f"""<mujoco model="{params.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.17g}" gravity="0 0 {-params.gravity:.17g}" solver="Newton"
          iterations="100" tolerance="1e-12">
    <flag contact="disable"/>
  </option>
  <worldbody>{"".join(legs)}
    <body name="platform" pos="{_f(*home.pose6[:3])}">
      <freejoint name="platform"/>
      <inertial pos="{platform_com}" mass="{platform_mass}" fullinertia="{platform_inertia}"/>{plat_sites}{payload}
    </body>
  </worldbody>
  <equality>{eq}
  </equality>
  <actuator>{motors}
  </actuator>
</mujoco>
"""


@dataclass
class MujocoRobot:
    """A MuJoCo model of the robot with helpers to set a state from our kinematics.

    Attributes:
        params: the robot file.
        model, data: the ``mujoco.MjModel`` / ``mujoco.MjData``.
    """

    params: RobotParams
    model: Any
    data: Any

    @classmethod
    def build(cls, params: RobotParams, **options: Any) -> MujocoRobot:
        """Compile :func:`build_mjcf` (options passed on)."""
        import mujoco

        model = mujoco.MjModel.from_xml_string(build_mjcf(params, **options))
        return cls(params, model, mujoco.MjData(model))

    @property
    def slider_dofs(self) -> np.ndarray:
        return np.array([self.model.joint(f"s{i + 1}").dofadr[0] for i in range(3)])

    def set_state(self, sliders: npt.ArrayLike, velocity: npt.ArrayLike = (0.0, 0.0, 0.0)) -> kin.Motion:
        """qpos/qvel consistent with the loop closure: our FK and exact velocities (kinematics)."""
        import mujoco

        geometry = self.params.geometry
        fk = kin.forward_kinematics(geometry, sliders)
        motion = kin.motion_from_sliders(geometry, fk.pose6, fk.sliders, velocity)
        m, d = self.model, self.data
        r = _rotation(fk)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, r.reshape(-1))
        for i in range(3):
            d.qpos[m.joint(f"s{i + 1}").qposadr[0]] = fk.sliders[i]
            d.qpos[m.joint(f"q{i + 1}").qposadr[0]] = fk.rod_angles[i]
            d.qvel[m.joint(f"s{i + 1}").dofadr[0]] = motion.velocity[i]
            d.qvel[m.joint(f"q{i + 1}").dofadr[0]] = motion.rod_rates[i]
        adr, dof = m.joint("platform").qposadr[0], m.joint("platform").dofadr[0]
        d.qpos[adr:adr + 3] = fk.pose6[:3]
        d.qpos[adr + 3:adr + 7] = quat
        # Free joint: linear velocity of the body origin in world axes, angular in body axes.
        d.qvel[dof:dof + 3] = motion.pose_dot[:3]
        d.qvel[dof + 3:dof + 6] = r.T @ motion.omega
        d.qacc_warmstart[:] = 0.0
        return motion

    def slider_accelerations(self, forces: npt.ArrayLike) -> Array:
        """s̈ [m/s²] MuJoCo computes (mj_forward) under slider forces [N] at the set state."""
        import mujoco

        self.data.ctrl[:3] = np.asarray(forces, dtype=float)
        mujoco.mj_forward(self.model, self.data)
        return self.data.qacc[self.slider_dofs].copy()

    def gravity_forces(self) -> Array:
        """Slider forces [N] that give zero slider acceleration at the set state (at rest: G).

        MuJoCo's forward dynamics with only equality constraints is affine in the applied
        forces, so three unit probes and the zero-force response determine it.
        """
        a0 = self.slider_accelerations(np.zeros(3))
        cols = [self.slider_accelerations(e) - a0 for e in np.eye(3)]
        return np.asarray(np.linalg.solve(np.column_stack(cols), -a0), dtype=np.float64)

    def closure_error(self) -> float:
        """Largest distance between a rod tip and its platform joint [m]."""
        import mujoco

        mujoco.mj_kinematics(self.model, self.data)
        gaps = [np.linalg.norm(self.data.site(f"tip{i + 1}").xpos - self.data.site(f"joint{i + 1}").xpos)
                for i in range(3)]
        return float(max(gaps))


def _rotation(fk: kin.FKSolution) -> Array:
    from server.model._kernels import rotation

    return np.asarray(rotation(fk.roll, fk.pitch, fk.yaw))
