"""The virtual robot: forward dynamics, drive chain and encoders, one compiled call a period.

:class:`VirtualRobot` integrates M(s)·s̈ = F − C·ṡ − G − friction + end stops (paper eq. 11)
in the minimal coordinates s by RK4 substeps within each control period (sample and hold
of the commanded volts). The pose comes from the exact FK at every derivative evaluation,
so the loop closure holds to the FK tolerance and never drifts (no constraint
stabilisation needed). Everything — DAC, amplifier, friction, stops, sensors — comes from
the robot file; the options below switch parts off or add noise. Seeded and deterministic.

The robot file's ``[sim]`` section (:class:`~server.model.params.Sim`) adds what real drives
and mechanisms add to the model: the amplifier's current loop and back-EMF, a two-mass
transmission (screw stiffness, damping, backlash; the encoders on the motor side), Stribeck
friction varying per slider and along the stroke, cogging, a payload the model does not
know and sensor noise (the control path's latency is the backend's, server.io.sim). With
every effect off the plant runs the ideal kernel (:func:`_sim_kernels.step`); with any on,
:func:`_sim_kernels.step_effects` (its equations in that module).

Holding brakes (:meth:`VirtualRobot.set_brakes`) act like a friction lock on each slider:
an engaged brake adds its holding force to the static and the Coulomb friction, so a moving
slider is braked and a slider at rest stays stuck until the force on it exceeds the static
friction plus the holding force (the same stick–slip machinery as the friction itself).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from server.errors import DynamicsError
from server.model import _dynamics_kernels as dynamics_kernels
from server.model import _dynamics_terms as terms
from server.model import _sim_kernels as kernels
from server.model import kinematics as kin
from server.model.dynamics import DynamicModel, Energy, platform_parameters, standard_parameters
from server.model.params import RobotParams, Sim, cylinder_payload

__all__ = ["SimState", "VirtualRobot"]

Array = npt.NDArray[np.float64]

_NOISE_BLOCK = 4096  # control periods of pre-drawn normals (one RNG call per block)
_F64 = np.dtype(np.float64)


def _compiled(kernel: Any, *args: Any) -> Callable[..., Any]:
    """The machine-code entry point of a numba kernel for the types of ``args``.

    Calling a numba dispatcher resolves the type of every argument and looks up the
    matching compiled version on each call: ~0.75 us for the 13 arguments of the period
    kernel, more than a tenth of the whole period. The entry point skips that (it only
    unboxes), so callers must pass exactly these types (same dtypes, dimensions and
    contiguity). Compiles, or loads from the disk cache, on first use.
    """
    sig = tuple(numba.typeof(a) for a in args)
    kernel.compile(sig)
    return kernel.get_overload(sig)


@dataclass(frozen=True, slots=True)
class SimState:
    """True state of the virtual robot (what no sensor sees directly).

    Attributes:
        time: simulated time since reset [s].
        sliders, velocity: slider heights s [m] and velocity ṡ [m/s].
        pose: exact FK solution at s (pose, parasitic motions, rod angles, joints).
        forces: slider forces of the drives over the last period, noise and disturbance
            included [N]; with the plant effects, the motors' force over the last substep
            (mean current, noise included, not the disturbance).
        dac_volts: the DAC's output over the last period [V].
        stuck: sliders held by static friction.
        motor_sliders, motor_velocity: the motor sides s_m [m] and ṡ_m [m/s] in slider
            metres (what the encoders read; equal to the sliders on a rigid transmission).
        current: motor currents at the end of the period [A] (behind the command by the
            current loop's lag, limited by the back-EMF).
    """

    time: float
    sliders: Array
    velocity: Array
    pose: kin.FKSolution
    forces: Array
    dac_volts: Array
    stuck: tuple[bool, bool, bool]
    motor_sliders: Array
    motor_velocity: Array
    current: Array


def _ro(a: np.ndarray) -> Array:
    a.setflags(write=False)
    return a


def _effects_on(sim: Sim) -> bool:
    """Whether ``sim`` asks for anything the ideal kernel does not model (noise and the payload
    it does; the latency is the backend's)."""
    return bool(sim.current_bandwidth or sim.no_load_speed or sim.screw_stiffness or sim.stribeck_speed
                or tuple(sim.friction_scale) != (1.0, 1.0, 1.0) or sim.friction_ripple or sim.cogging_torque)


def _nonneg(value: float, name: str, unit: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise DynamicsError(f"{name} must be finite and >= 0 [{unit}], got {value!r}")
    return v


class VirtualRobot:
    """Simulated 3-PRS with its drive and sensor chain.

    Args:
        params: the robot file (geometry, inertia, drive, friction, DAC, encoders, gravity).
        seed: seeds encoder offsets and noise; the same seed and commands give the same run.
        substeps: RK4 substeps per control period (>= 2; 2 gives a 0.5 ms step at 1 kHz,
            energy conserved to ~1e-8 over 10 s, see the tests). A two-mass transmission
            (``params.sim.screw_stiffness``) raises it to keep h·ω_r ≤ 0.9 (its resonance
            ω_r at home): 2 at 1 ms, 17 at 10 ms for the prototype.
        friction: viscous + Coulomb friction with stick–slip (off: frictionless, the
            Stribeck curve, scale and ripple of ``params.sim`` too).
        static_friction: breakaway force [N] of a stuck slider (default:
            ``params.sim.breakaway_friction``, or the Coulomb friction when that is 0).
        end_stops: spring–damper stops at ``geometry.stroke``.
        stop_stiffness: [N/m]. stop_damping: [N·s/m] (0: elastic stops).
        quantize_dac: round the command to the DAC's codes (off: only clip to its range).
        force_noise: white force noise on each slider, standard deviation [N] (default:
            ``params.sim.force_noise``).
        force_noise_relative: drive-force noise as a fraction of the force (std; default:
            ``params.sim.force_noise_relative``).
        encoder_noise: measurement noise on the encoder reading [counts] (std, before
            quantisation; default: ``params.sim.encoder_noise``).
        encoder_offsets: counter values at power-up (default: random, as on real cards).

    Raises:
        DynamicsError: an option out of bounds (named, with its unit).
    """

    def __init__(self, params: RobotParams, *, seed: int = 0, substeps: int = 2,
                 friction: bool = True, static_friction: float | None = None,
                 end_stops: bool = True, stop_stiffness: float = 1e6, stop_damping: float = 2e3,
                 quantize_dac: bool = True, force_noise: float | None = None,
                 force_noise_relative: float | None = None, encoder_noise: float | None = None,
                 encoder_offsets: npt.ArrayLike | None = None) -> None:
        if not (isinstance(substeps, int) and 2 <= substeps <= 1000):
            raise DynamicsError(f"substeps must be an integer in [2, 1000], got {substeps!r}")
        drv, geo, plant = params.drive, params.geometry, params.sim
        fc = drv.coulomb_friction
        if static_friction is None:
            fs = plant.breakaway_friction or fc
        else:
            fs = _nonneg(static_friction, "static_friction", "N")
        if fs < fc:
            raise DynamicsError(f"static_friction = {fs:g} N must be >= drive.coulomb_friction = {fc:g} N")
        self.params = params
        self._rng = np.random.default_rng(seed)
        self._phi = np.array(standard_parameters(params))
        self._phi_bare = self._phi.copy()
        ine = params.inertia
        if ine.payload_mass > 0.0:
            self._phi_bare[:10] -= platform_parameters(ine.payload_mass, ine.payload_com, ine.payload_inertia)
        if plant.payload_mass > 0.0:  # the payload the model does not know stays on through set_payload
            hidden = cylinder_payload(plant.payload_mass)
            extra = platform_parameters(plant.payload_mass, hidden["payload_com"], hidden["payload_inertia"])
            self._phi[:10] += extra
            self._phi_bare[:10] += extra
        self._effects = _effects_on(plant)
        self._two_mass = plant.screw_stiffness > 0.0
        self._m_motor = drv.reflected_inertia
        if self._two_mass:  # the rotor is the motor side's mass, not the mechanism's
            for i in range(3):
                self._phi[dynamics_kernels.DRV0 + 3 * i] = 0.0
                self._phi_bare[dynamics_kernels.DRV0 + 3 * i] = 0.0
        sp = np.zeros(kernels.NSP)
        sp[:6] = [geo.base_radius, geo.platform_radius, geo.rod_length, params.gravity, 1e-12, 50]
        peak = min(drv.amplifier_peak_current, drv.motor_peak_torque / drv.torque_constant)
        sp[kernels.SP_DAC_LO], sp[kernels.SP_DAC_HI] = drv.dac_range
        sp[kernels.SP_DAC_CODES] = float(1 << drv.dac_bits)
        sp[kernels.SP_AMP_GAIN], sp[kernels.SP_I_PEAK] = drv.amplifier_gain, peak
        sp[kernels.SP_F_PER_A] = 2.0 * math.pi / drv.screw_lead * drv.torque_constant
        sp[kernels.SP_FS], sp[kernels.SP_FRICTION] = fs, float(bool(friction))
        sp[kernels.SP_STROKE_LO], sp[kernels.SP_STROKE_HI] = geo.stroke
        sp[kernels.SP_K_STOP] = _nonneg(stop_stiffness, "stop_stiffness", "N/m")
        sp[kernels.SP_C_STOP] = _nonneg(stop_damping, "stop_damping", "N*s/m")
        sp[kernels.SP_STOPS] = float(bool(end_stops))
        sp[kernels.SP_NSUB] = substeps
        rel = plant.force_noise_relative if force_noise_relative is None else force_noise_relative
        sp[kernels.SP_NOISE_REL] = _nonneg(rel, "force_noise_relative", "1")
        sp[kernels.SP_NOISE_ABS] = _nonneg(plant.force_noise if force_noise is None else force_noise,
                                           "force_noise", "N")
        sp[kernels.SP_QUANTIZE] = float(bool(quantize_dac))
        sp[kernels.SP_CPM] = drv.counts_per_metre
        sp[kernels.SP_ENC_NOISE] = _nonneg(plant.encoder_noise if encoder_noise is None else encoder_noise,
                                           "encoder_noise", "counts")
        self._set_effects(sp, params)
        self._sp = sp
        self._friction = bool(friction)
        self._fs = fs
        self._brake_force = 0.0
        self._noisy = bool(sp[kernels.SP_NOISE_REL] or sp[kernels.SP_NOISE_ABS] or sp[kernels.SP_ENC_NOISE])
        self._noise = np.zeros((_NOISE_BLOCK, 9))
        self._noise_row = _NOISE_BLOCK
        bits = drv.encoder_counter_bits
        self._bits = bits
        self._mask = np.int64(-1) if bits == 64 else np.int64((1 << bits) - 1)
        self._fixed_offsets = None if encoder_offsets is None else np.asarray(encoder_offsets, dtype=np.int64)
        if self._fixed_offsets is not None and self._fixed_offsets.shape != (3,):
            raise DynamicsError(f"encoder_offsets must be 3 counter values, got shape {self._fixed_offsets.shape}")
        self._x = np.zeros(kernels.NX)
        self._scratch = np.zeros((3, kernels.NX))  # rows 0-1 substep saves, 2 the period start
        self._kin = np.zeros((dynamics_kernels.NK, 6))
        dynamics_kernels.init_kin(self._kin)
        self._vel = np.zeros((dynamics_kernels.NV, 3))
        self._acc = np.zeros((4, 3))
        self._mm = np.zeros((3, 4))
        self._rk = np.zeros((21, 3))
        self._iw = np.zeros(kernels.NI, dtype=np.int64)
        self._iw[kernels.I_MASK] = self._mask
        self._counts = self._iw[kernels.I_COUNTS:kernels.I_COUNTS + 3]
        self._offsets = self._iw[kernels.I_OFFSETS:kernels.I_OFFSETS + 3]
        self._wide = bits == 64
        self._quiet = np.zeros(9)  # the noise row of a noiseless period
        # The per-period kernel with the work blocks bound (they are only changed in place).
        kernel = kernels.step_effects if self._effects else kernels.step
        self._kernel = functools.partial(_compiled(kernel, self._x, self._sp, self._phi, self._kin,
                                                   self._vel, self._acc, self._mm, self._rk,
                                                   self._scratch, self._iw, self._quiet, self._quiet, 0.0),
                                         self._x, self._sp, self._phi, self._kin, self._vel,
                                         self._acc, self._mm, self._rk, self._scratch, self._iw)
        self.reset()

    def _set_effects(self, sp: Array, params: RobotParams) -> None:
        """The entries of sp for ``params.sim``'s effects (:mod:`_sim_kernels`, step_effects)."""
        plant, drv = params.sim, params.drive
        rad_per_m = 2.0 * math.pi / drv.screw_lead
        sp[kernels.SP_LAG] = 2.0 * math.pi * plant.current_bandwidth
        sp[kernels.SP_W0] = plant.no_load_speed
        sp[kernels.SP_RAD_PER_M] = rad_per_m
        sp[kernels.SP_K_T], sp[kernels.SP_C_T] = plant.screw_stiffness, plant.screw_damping
        sp[kernels.SP_HALF_PLAY] = 0.5 * plant.backlash
        sp[kernels.SP_M_MOTOR] = self._m_motor
        sp[kernels.SP_VS] = plant.stribeck_speed
        sp[kernels.SP_FSCALE:kernels.SP_FSCALE + 3] = plant.friction_scale
        sp[kernels.SP_RIPPLE] = plant.friction_ripple
        sp[kernels.SP_RIPPLE_K] = 2.0 * math.pi / plant.friction_ripple_wavelength
        sp[kernels.SP_COG_F] = rad_per_m * plant.cogging_torque
        sp[kernels.SP_COG_N] = plant.cogging_cycles
        sp[kernels.SP_HMAX] = _resonance_substep(params, self._m_motor)

    def __repr__(self) -> str:
        return f"VirtualRobot({self.params.name!r}, t={self.time:.6g} s)"

    # -- state ----------------------------------------------------------------------------
    def reset(self, sliders: npt.ArrayLike | None = None, *, pose: tuple[float, float, float] | None = None,
              velocity: npt.ArrayLike = (0.0, 0.0, 0.0), motor: npt.ArrayLike | None = None) -> None:
        """Power up at a state: slider heights [m] or a pose (heave [m], roll, pitch [rad]).

        Default: the home pose at rest, the motor sides at the sliders (``motor``: their
        positions [m], two-mass transmission only) moving with them, no current. Encoder
        counters restart from new power-up offsets; time restarts at 0. A slider at rest
        starts stuck when friction is on.

        Raises:
            DynamicsError: both or a malformed state; KinematicsError: not assemblable.
        """
        if sliders is not None and pose is not None:
            raise DynamicsError("give sliders or pose, not both")
        geo = self.params.geometry
        if pose is not None:
            s = np.array(kin.inverse_kinematics(geo, *pose).sliders)
        elif sliders is not None:
            s = np.array(sliders, dtype=np.float64).reshape(-1)
        else:
            s = np.array(kin.inverse_kinematics(geo, geo.home_heave, 0.0, 0.0).sliders)
        sd = np.array(velocity, dtype=np.float64).reshape(-1)
        if s.shape != (3,) or sd.shape != (3,) or not (np.all(np.isfinite(s)) and np.all(np.isfinite(sd))):
            raise DynamicsError(f"sliders [m] and velocity [m/s] must be 3 finite values, got {s}, {sd}")
        sm = s if motor is None else np.array(motor, dtype=np.float64).reshape(-1)
        if motor is not None and not self._two_mass:
            raise DynamicsError("motor positions need a two-mass transmission (sim.screw_stiffness > 0 [N/m])")
        if sm.shape != (3,) or not np.all(np.isfinite(sm)):
            raise DynamicsError(f"motor positions [m] must be 3 finite values, got {sm}")
        fk = kin.forward_kinematics(geo, s)
        x = self._x
        x[:] = 0.0
        x[kernels.X_S:kernels.X_S + 3] = s
        x[kernels.X_SD:kernels.X_SD + 3] = sd
        x[kernels.X_Q:kernels.X_Q + 3] = fk.rod_angles
        x[kernels.X_SM:kernels.X_SM + 3] = sm
        x[kernels.X_SMD:kernels.X_SMD + 3] = sd
        if self._sp[kernels.SP_FRICTION]:
            x[kernels.X_STUCK:kernels.X_STUCK + 3] = (sd == 0.0)
            x[kernels.X_DIR:kernels.X_DIR + 3] = np.sign(sd)
        if self._fixed_offsets is not None:
            self._offsets[:] = self._fixed_offsets
        else:
            top = 1 << min(self._bits, 62)
            self._offsets[:] = self._rng.integers(0, top, size=3, dtype=np.int64)
        read = kernels.motor_encoders if self._effects else kernels.encoders
        read(x, self._sp, np.zeros(9), self._counts, self._offsets, self._mask)

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return float(self._x[kernels.X_T])

    @property
    def true_state(self) -> SimState:
        """Sliders, velocities, exact pose, forces, DAC output, stick state, motor sides, currents."""
        x, sp = self._x, self._sp
        s = x[kernels.X_S:kernels.X_S + 3].copy()
        fk = kin.forward_kinematics(self.params.geometry, s, x[kernels.X_Q:kernels.X_Q + 3].copy())
        k = kernels.X_STUCK
        stuck = (bool(x[k]), bool(x[k + 1]), bool(x[k + 2]))
        vout = x[kernels.X_VOUT:kernels.X_VOUT + 3].copy()
        if self._effects:
            motor, motor_v = x[kernels.X_SM:kernels.X_SM + 3].copy(), x[kernels.X_SMD:kernels.X_SMD + 3].copy()
            current = x[kernels.X_I:kernels.X_I + 3].copy()
        else:  # the ideal kernel: rigid transmission, the current follows the command at once
            motor, motor_v = s.copy(), x[kernels.X_SD:kernels.X_SD + 3].copy()
            peak = sp[kernels.SP_I_PEAK]
            current = np.clip(vout * sp[kernels.SP_AMP_GAIN], -peak, peak)
        return SimState(float(x[kernels.X_T]), _ro(s), _ro(x[kernels.X_SD:kernels.X_SD + 3].copy()), fk,
                        _ro(x[kernels.X_F:kernels.X_F + 3].copy()), _ro(vout), stuck,
                        _ro(motor), _ro(motor_v), _ro(current))

    @property
    def parameters(self) -> Array:
        """The standard parameters Φ being simulated (payloads merged, the model's hidden one
        too), read-only copy; with a two-mass transmission, those of the rigid robot (the
        motor side's mass as the drive inertia)."""
        phi = self._phi.copy()
        if self._two_mass:
            phi[dynamics_kernels.DRV0:dynamics_kernels.DRV0 + 9:3] = self._m_motor
        return _ro(phi)

    def energy(self) -> Energy:
        """Kinetic and potential energy [J]; the potential includes the end stops' springs.

        With the effects: the motor sides' kinetic energy ½·m_m·ṡ_m², the transmission's
        spring ½·k·dz(s_m − s)² and the cogging potential (T_c/n)·cos(n·θ_m + 2π i/3).
        """
        out = np.empty(2)
        q = self._x[kernels.X_Q:kernels.X_Q + 3].copy()
        st = terms.energy(self._x[kernels.X_S:kernels.X_S + 3], q, self._x[kernels.X_SD:kernels.X_SD + 3], self._sp[:6],
                          self._phi, self._kin, self._vel, self._acc, self._mm, out)
        if st:
            raise DynamicsError(f"energy: the state cannot be evaluated (status {st})")
        stops = kernels.stop_energy(self._x[kernels.X_S:kernels.X_S + 3], self._sp)
        if not self._effects:
            return Energy(float(out[0]), float(out[1]) + stops)
        kinetic, potential = self._effects_energy()
        return Energy(float(out[0]) + kinetic, float(out[1]) + stops + potential)

    def _effects_energy(self) -> tuple[float, float]:
        """(motor-side kinetic, spring + cogging potential) [J] of the effects."""
        x, sp = self._x, self._sp
        sm, vm, s = x[kernels.X_SM:kernels.X_SM + 3], x[kernels.X_SMD:kernels.X_SMD + 3], x[kernels.X_S:kernels.X_S + 3]
        kinetic = potential = 0.0
        if self._two_mass:
            kinetic = 0.5 * self._m_motor * float(vm @ vm)
            b = sp[kernels.SP_HALF_PLAY]
            stretch = np.maximum(np.abs(sm - s) - b, 0.0)
            potential += 0.5 * sp[kernels.SP_K_T] * float(stretch @ stretch)
        if sp[kernels.SP_COG_F]:
            n = sp[kernels.SP_COG_N]
            torque = sp[kernels.SP_COG_F] / sp[kernels.SP_RAD_PER_M]
            phase = n * sp[kernels.SP_RAD_PER_M] * sm + kernels._TWO_PI_3 * np.arange(3)
            potential += float(np.sum(torque / n * np.cos(phase)))
        return kinetic, potential

    # -- the control period ---------------------------------------------------------------
    def step(self, volts: npt.ArrayLike, dt_control: float) -> None:
        """Hold ``volts`` (3 commands [V]) on the DAC for one control period [s] and integrate.

        The command is clipped and quantised by the DAC, the current clipped at the
        amplifier's peak; a non-finite command is treated as 0 V (the card cannot output it).

        Raises:
            DynamicsError: a bad period, or the mechanism left its assembly region (then the
                state is left at the start of the period).
        """
        v = volts
        # The compiled kernel is called without numba's type dispatch (see _compiled), so
        # anything but a contiguous float64 array of 3 is converted first; the common case
        # is only checked (each check here costs as much as a few hundred flops).
        if not (type(v) is np.ndarray and v.dtype is _F64 and v.shape == (3,) and v.strides == (8,)):
            v = np.array(volts, dtype=np.float64)  # a fresh contiguous copy
            if v.shape != (3,):
                raise DynamicsError(f"volts must be 3 commands [V], got shape {v.shape}")
        if not (0.0 < dt_control <= 1.0):
            raise DynamicsError(f"dt_control must be in (0, 1] [s], got {dt_control!r}")
        if self._noisy:
            if self._noise_row >= _NOISE_BLOCK:
                self._noise = self._rng.standard_normal((_NOISE_BLOCK, 9))
                self._noise_row = 0
            noise = self._noise[self._noise_row]
            self._noise_row += 1
        else:
            noise = self._quiet
        if self._kernel(v, noise, float(dt_control)):
            x = self._x  # the kernel restored the state of the period start
            s = x[kernels.X_S:kernels.X_S + 3]
            raise DynamicsError(f"simulation left the assembly region at t = {x[kernels.X_T]:.6g} s "
                                f"(sliders {s.tolist()} m): the rods cannot reach the platform")

    def read_encoders(self) -> npt.NDArray[np.int64]:
        """Raw counter values as the counter card reports them (wrap at its width)."""
        out = self._counts.copy()
        return out.view(np.uint64) if self._wide else out

    # -- run-time changes -----------------------------------------------------------------
    def set_payload(self, mass: float, com: npt.ArrayLike = (0.0, 0.0, 0.0),
                    inertia: npt.ArrayLike = ((0.0, 0.0, 0.0),) * 3) -> None:
        """Replace the payload on the platform: mass [kg], COM [m] and inertia about it [kg·m²]
        in platform axes. The slider velocities are kept (the change is instantaneous)."""
        m = _nonneg(mass, "payload mass", "kg")
        c = np.asarray(com, dtype=np.float64)
        i_c = np.asarray(inertia, dtype=np.float64)
        if i_c.shape == (3,):
            i_c = np.diag(i_c)
        if c.shape != (3,) or i_c.shape != (3, 3) or not (np.all(np.isfinite(c)) and np.all(np.isfinite(i_c))):
            raise DynamicsError("payload com must be 3 finite values [m] and inertia a 3x3 or diagonal [kg*m^2]")
        if not np.allclose(i_c, i_c.T, atol=1e-12) or np.linalg.eigvalsh(i_c)[0] < -1e-12:
            raise DynamicsError("payload inertia must be symmetric positive semi-definite [kg*m^2]")
        phi = self._phi_bare.copy()
        phi[:10] += platform_parameters(m, c, i_c)
        self._phi[:] = phi
        if self._brake_force > 0.0:
            self._apply_brakes()

    @property
    def brakes_engaged(self) -> bool:
        """Whether the holding brakes grip the sliders."""
        return self._brake_force > 0.0

    def set_brakes(self, engaged: bool, holding_force: float = 0.0) -> None:
        """Engage the holding brakes with ``holding_force`` per slider [N], or release them.

        Raises:
            DynamicsError: an engaged brake without a positive finite holding force.
        """
        force = _nonneg(holding_force, "holding_force", "N") if engaged else 0.0
        if engaged and force == 0.0:
            raise DynamicsError("an engaged brake needs holding_force > 0 [N]")
        if force == self._brake_force:
            return
        self._brake_force = force
        self._apply_brakes()

    def _apply_brakes(self) -> None:
        """Friction entries of sp and Φ for the brake state (the kernel reads them each period)."""
        sp, phi, bare, fb, x = self._sp, self._phi, self._phi_bare, self._brake_force, self._x
        on, friction = fb > 0.0, self._friction
        sp[kernels.SP_BRAKE] = fb
        sp[kernels.SP_FRICTION] = float(friction or on)
        sp[kernels.SP_FS] = (self._fs if friction or not on else 0.0) + fb
        for i in range(3):
            fv, fc = dynamics_kernels.DRV0 + 3 * i + 1, dynamics_kernels.DRV0 + 3 * i + 2
            phi[fv] = 0.0 if on and not friction else bare[fv]
            phi[fc] = (0.0 if on and not friction else bare[fc]) + fb
            if not friction:  # frictionless between brakings: every slider slips
                x[kernels.X_STUCK + i] = 0.0
                v = x[kernels.X_SD + i]
                x[kernels.X_DIR + i] = 1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0

    def set_disturbance(self, forces: npt.ArrayLike) -> None:
        """Constant external force on each slider [N] (added to the drives) until changed."""
        f = np.asarray(forces, dtype=np.float64)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise DynamicsError(f"disturbance must be 3 finite forces [N], got {forces!r}")
        self._sp[kernels.SP_DIST:kernels.SP_DIST + 3] = f


_RESONANCE_STEP = 0.9
"""Largest h·ω_r of a substep [rad]: RKN's error on an undamped resonance is then < 0.5 % a cycle
(measured: 2 % after 4.6 cycles against 20× finer steps, tests/unit/test_sim_effects.py); 0.5
would cost a third substep at 1 kHz for the prototype, and its damping (ζ ≈ 0.1) dominates."""


def _resonance(params: RobotParams, m_motor: float) -> float:
    """Highest two-mass resonance ω_r [rad/s] at home: √ of the largest eigenvalue of
    k·(M_m⁻¹ + M(s)⁻¹), M(s) the mechanism's mass matrix without the rotors (0: rigid)."""
    k = params.sim.screw_stiffness
    if k <= 0.0:
        return 0.0
    geo = params.geometry
    home = kin.inverse_kinematics(geo, geo.home_heave, 0.0, 0.0).sliders
    mech = np.asarray(DynamicModel.from_params(params).mass_matrix(home)) - m_motor * np.eye(3)
    return float(math.sqrt(np.linalg.eigvals(k * (np.eye(3) / m_motor + np.linalg.inv(mech))).real.max()))


def _resonance_substep(params: RobotParams, m_motor: float) -> float:
    """Longest substep [s] that resolves a two-mass transmission (0: rigid, any).

    h·ω_r ≤ _RESONANCE_STEP (ω_r at home, :func:`_resonance`; it varies by ~3 % over the
    workspace) and h·c·(1/m_m + 1/m_slider) ≤ 0.5 (the damper's fastest rate, a bound: the
    mechanism only adds mass to the slider), inside RKN's stability region.
    """
    if params.sim.screw_stiffness <= 0.0:
        return 0.0
    rate = params.sim.screw_damping * (1.0 / m_motor + 1.0 / params.inertia.slider_mass)
    return min(_RESONANCE_STEP / _resonance(params, m_motor), 0.5 / rate if rate > 0.0 else math.inf)
