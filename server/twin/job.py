"""One digital-twin run: a law, its gains and a trajectory on the virtual robot, in any process.

:func:`run_twin` builds what the control loop process builds on its sim backend
(:func:`server.control.runtime.process` ``_build``: the robot file, the model file the laws
use, :class:`~server.io.sim.SimHardware` with the loop's default plant options and seed, the
law through :func:`~server.control.registry.create_controller` at the job's period, stability
guard included), and runs the loop's control path (:func:`~server.control.runtime.runner.run_closed_loop`:
read, FK, velocity, law, supervisor, write) period after period without the wall clock, the
supervisor recording each limit the law would hit instead of stopping (``on_violation="record"``).
The plant may differ from the model by a stated :class:`Mismatch` (a payload the model does
not know, scaled friction).

What the twin leaves out of a real-time run on the virtual robot: the wall clock's jitter
(the loop integrates the plant over the period it measured and picks the reference sample
by elapsed time; the twin's periods are exact) and the moment the loop's trajectory starts
within a period. On the real robot it leaves out, besides, everything the virtual robot does
not model (see :mod:`server.model.simulator`).

Cost: a period of the control path in Python (FK, velocity, law, supervisor, plant step)
takes 0.15-0.25 ms on the shared 2-core VM, so a run goes 4-7× faster than real time at
1 kHz (``prs3 bench twin``), about ten times that at the paper's 10 ms.

A :class:`TwinJob` is self-contained and picklable (file paths, not built objects), so it can
be sent to a worker process or a cluster (:class:`~server.twin.engine.TwinEngine`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from server.control.controller import JointReference
from server.errors import ConfigError
from server.model.params import PAYLOAD_HEIGHT, PAYLOAD_RADIUS, PERIOD_RANGE, RobotParams, cylinder_payload
from server.model.robot import Robot
from server.runs.metrics import ErrorFigures, error_figures

__all__ = ["MAX_TWIN_SECONDS", "Mismatch", "PAYLOAD_HEIGHT", "PAYLOAD_RADIUS", "TwinJob", "TwinResult",
           "plant_hardware", "plant_params", "run_twin", "violation_rows"]

Array = npt.NDArray[np.float64]

MAX_TWIN_SECONDS = 600.0
"""Longest trajectory a twin job runs [s] (ten minutes of robot time)."""
_PAYLOAD = (0.0, 1000.0)
"""Payload mismatch range [kg] (the robot file's mass bounds)."""
_FRICTION_SCALE = (0.0, 10.0)
"""Friction scale range [1]."""


@dataclass(frozen=True)
class Mismatch:
    """How the twin's plant differs from the model the laws use.

    Attributes:
        payload_kg: payload on the platform the model does not know [kg], a solid cylinder
            (:data:`PAYLOAD_RADIUS`, :data:`PAYLOAD_HEIGHT`); needs a robot file without a payload.
        friction_scale: the plant's viscous and Coulomb friction times this [1].
        seed: seed of the plant (encoder power-up offsets, any noise); 0 is the loop's
            ``LoopOptions.sim_seed`` default.
    """

    payload_kg: float = 0.0
    friction_scale: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, unit, (low, high) in (("payload_kg", "kg", _PAYLOAD), ("friction_scale", "1", _FRICTION_SCALE)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not low <= value <= high:
                raise ConfigError(f"mismatch {name} = {value!r} [{unit}] must be a finite number in "
                                  f"[{low:g}, {high:g}]")
            object.__setattr__(self, name, float(value))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2 ** 32:
            raise ConfigError(f"mismatch seed = {self.seed!r} must be an integer in [0, 2**32 - 1]")

    @property
    def none(self) -> bool:
        """True when the plant is the model's robot (no payload, friction as the file says)."""
        return self.payload_kg == 0.0 and self.friction_scale == 1.0

    def describe(self) -> str:
        """The mismatch in words."""
        parts = []
        if self.payload_kg:
            parts.append(f"{self.payload_kg:g} kg payload the model does not know")
        if self.friction_scale != 1.0:
            parts.append(f"friction x {self.friction_scale:g}")
        return ", ".join(parts) or "none (the plant is the robot file's)"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _matrix(value: Any, name: str, unit: str) -> Array:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"twin job {name} must be numbers (N, 3) [{unit}], got {type(value).__name__}") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 2:
        raise ConfigError(f"twin job {name} must have shape (N, 3) with N >= 2 [{unit}], got {arr.shape}")
    if not np.isfinite(arr).all():
        k = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ConfigError(f"twin job {name} must be finite [{unit}]: sample {k} is {arr[k].tolist()}")
    arr.setflags(write=False)
    return arr


def _gains(gains: Any) -> dict[str, list[float]]:
    if not isinstance(gains, Mapping) or not all(isinstance(k, str) for k in gains):
        raise ConfigError(f"twin job gains must map gain names to a number or 3 numbers, got {gains!r}")
    out: dict[str, list[float]] = {}
    for name, value in gains.items():
        if isinstance(value, (bool, str, bytes)):
            raise ConfigError(f"twin job gain '{name}' must be a number or 3 numbers, got {value!r}")
        try:
            arr = np.array(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(f"twin job gain '{name}' must be a number or 3 numbers, got {value!r}") from None
        if arr.size not in (1, 3):
            raise ConfigError(f"twin job gain '{name}' must be a number or 3 numbers, got {arr.size} values")
        out[name] = [float(v) for v in np.broadcast_to(arr, (3,))]
    return out


@dataclass(frozen=True, eq=False)
class TwinJob:
    """Everything one twin run needs, as plain values (picklable; sent to worker processes).

    Attributes:
        robot_file: robot TOML (None: the default robot).
        model_file: identified model the laws use (None: the robot file's nominal model).
        controller: registry name of the law.
        gains: its gains by name, 3 values per gain (missing ones: the law's defaults).
        position, velocity, acceleration: the joint reference q_d, q̇_d, q̈_d, (N, 3)
            [m, m/s, m/s²], one row per period.
        period: control period T [s].
        start: slider heights where the robot rests when the run starts [m] (the sliders now).
        trajectory: the trajectory in words. trajectory_key: its canonical key ("" unknown).
        mismatch: how the plant differs from the model.
        label: names the job in results and errors.
        pose_reference: the task-space reference (N, 3) [m, rad, rad] (None: not known; the
            run's ``pose_ref`` column is then NaN).
        keep_records: return every sample in :attr:`TwinResult.records` (False: an empty
            array; a sweep keeps only its figures and runs its best again with the samples).
    """

    robot_file: str | None
    model_file: str | None
    controller: str
    gains: dict[str, list[float]]
    position: Array
    velocity: Array
    acceleration: Array
    period: float
    start: Array
    trajectory: str = ""
    trajectory_key: str = ""
    mismatch: Mismatch = field(default_factory=Mismatch)
    label: str = ""
    pose_reference: Array | None = None
    keep_records: bool = True

    def __post_init__(self) -> None:
        for key in ("robot_file", "model_file"):
            value = getattr(self, key)
            if value is not None:
                if not str(value):
                    raise ConfigError(f"twin job {key} must be None or a non-empty path")
                object.__setattr__(self, key, str(value))
        if not (isinstance(self.controller, str) and self.controller):
            raise ConfigError(f"twin job controller must be a non-empty controller name, got {self.controller!r}")
        object.__setattr__(self, "gains", _gains(self.gains))
        p = self.period
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) \
                or not PERIOD_RANGE[0] <= p <= PERIOD_RANGE[1]:
            raise ConfigError(f"twin job period = {p!r} [s] must be in [{PERIOD_RANGE[0]:g}, {PERIOD_RANGE[1]:g}]")
        object.__setattr__(self, "period", float(p))
        arrays = {}
        for name, unit in (("position", "m"), ("velocity", "m/s"), ("acceleration", "m/s^2")):
            arrays[name] = _matrix(getattr(self, name), name, unit)
            object.__setattr__(self, name, arrays[name])
        n = arrays["position"].shape[0]
        if any(a.shape[0] != n for a in arrays.values()):
            raise ConfigError("twin job position, velocity and acceleration must have the same number of samples, "
                              f"got {[a.shape[0] for a in arrays.values()]}")
        if (n - 1) * self.period > MAX_TWIN_SECONDS:
            raise ConfigError(f"twin job trajectory lasts {(n - 1) * self.period:g} s, must be <= "
                              f"{MAX_TWIN_SECONDS:g} s")
        start = np.array(self.start, dtype=np.float64).reshape(-1)
        if start.shape != (3,) or not np.isfinite(start).all():
            raise ConfigError(f"twin job start must be 3 finite slider heights [m], "
                              f"got {np.ravel(self.start).tolist()}")
        start.setflags(write=False)
        object.__setattr__(self, "start", start)
        if self.pose_reference is not None:
            pose = _matrix(self.pose_reference, "pose_reference", "m, rad, rad")
            if pose.shape[0] != n:
                raise ConfigError(f"twin job pose_reference has {pose.shape[0]} samples, the joint reference {n}")
            object.__setattr__(self, "pose_reference", pose)
        if not isinstance(self.mismatch, Mismatch):
            raise ConfigError(f"twin job mismatch must be a Mismatch, got {type(self.mismatch).__name__}")

    def __len__(self) -> int:
        return int(self.position.shape[0])

    @property
    def duration(self) -> float:
        """Robot time the job covers [s]."""
        return (len(self) - 1) * self.period

    def replace(self, **changes: Any) -> TwinJob:
        """A copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_trajectory(cls, robot: Robot, motion: Any, /, *, controller: str,
                        gains: Mapping[str, Any] | None = None, start: npt.ArrayLike | None = None,
                        period: float | None = None, robot_file: str | None = None, model_file: str | None = None,
                        mismatch: Mismatch | None = None, label: str = "", trajectory: str = "",
                        trajectory_key: str = "", keep_records: bool = True) -> TwinJob:
        """The job of a task trajectory, planned here as the loop's client plans it.

        Args:
            robot: the robot of ``robot_file`` (plans the trajectory: workspace, speed checks).
            motion: a task trajectory (:class:`~server.control.trajectories.TaskTrajectory`)
                or an already planned :class:`~server.control.trajectories.JointTrajectory`
                (positional).
            controller, gains: the law and its gains.
            start: slider heights now [m] (default: the trajectory's first sample).
            period: control period [s] (default: the robot's).
            robot_file, model_file, mismatch, label, keep_records: as the fields.
            trajectory: the trajectory in words. trajectory_key: its canonical key.

        Raises:
            TrajectoryError: the trajectory leaves the workspace or is too fast (first sample named).
        """
        from server.control.trajectories import JointTrajectory, plan

        T = robot.params.control.period if period is None else float(period)
        joint = motion if isinstance(motion, JointTrajectory) else plan(robot, motion, period=T)
        if not math.isclose(joint.period, T, rel_tol=1e-9):
            raise ConfigError(f"planned trajectory period {joint.period:g} s differs from the job's period {T:g} s")
        return cls(robot_file, model_file, controller, dict(gains or {}), joint.position, joint.velocity,
                   joint.acceleration, T, joint.position[0] if start is None else np.asarray(start),
                   trajectory=trajectory, trajectory_key=trajectory_key, mismatch=mismatch or Mismatch(),
                   label=label, pose_reference=joint.task.pose, keep_records=keep_records)


@dataclass(frozen=True, eq=False)
class TwinResult:
    """What a twin run predicts.

    Attributes:
        job_label: the job's label. controller: the law's registry name.
        gains: the gains in effect (3 values each).
        errors: tracking-error figures of the paper's Tables 5-6 per joint, peak volts,
            saturation time (:func:`server.runs.metrics.error_figures` of :attr:`records`).
        peak_volts: max |V| [V]. saturated_s: time any slider saturated [s].
        violations: the first violation of each limit the law hit: ``t_s`` [s], ``limit``,
            ``axis`` (slider 0..2, -1: whole robot), ``value``, ``unit``, ``bound``, ``message``.
        wall_s: wall-clock time of the run [s] (build and run). sim_s: robot time [s].
        speed: sim_s / wall_s [× real time].
        records: every period as :data:`~server.control.link.shm.RECORD_DTYPE` records (empty
            when the job did not keep them).
        samples: periods run.
        trajectory, trajectory_key, mismatch: the job's.
    """

    job_label: str
    controller: str
    gains: dict[str, list[float]]
    errors: ErrorFigures
    peak_volts: float
    saturated_s: float
    violations: list[dict[str, Any]]
    wall_s: float
    sim_s: float
    speed: float
    records: npt.NDArray[Any]
    samples: int = 0
    trajectory: str = ""
    trajectory_key: str = ""
    mismatch: Mismatch = field(default_factory=Mismatch)
    period: float = 0.0

    @property
    def rms(self) -> float:
        """RMS tracking error over the three joints, √(mean of the joints' √(Σe²/n)²) [m]."""
        return float(math.sqrt(sum(v * v for v in self.errors.rms) / 3.0))

    def summary(self) -> dict[str, Any]:
        """The figures without the samples (JSON-able)."""
        return {"job_label": self.job_label, "controller": self.controller, "gains": self.gains,
                "errors": self.errors.to_dict(), "rms_m": self.rms, "peak_volts": self.peak_volts,
                "saturated_s": self.saturated_s, "violations": self.violations, "wall_s": self.wall_s,
                "sim_s": self.sim_s, "speed": self.speed, "samples": self.samples, "period_s": self.period,
                "trajectory": self.trajectory, "trajectory_key": self.trajectory_key,
                "mismatch": self.mismatch.to_dict()}

    def to_dict(self, *, points: int = 600) -> dict[str, Any]:
        """:meth:`summary` and, when the samples were kept, ``traces`` decimated to at most
        ``points`` samples (every k-th, the last included): ``t_s``, ``pose``, ``pose_ref``,
        ``sliders``, ``slider_ref``, ``errors`` (e per joint [m]) and ``volts``, as lists of
        rows (NaN as None)."""
        out = self.summary()
        r = self.records
        if len(r) == 0:
            out["traces"] = None
            return out
        n = len(r)
        step = max(1, math.ceil(n / max(int(points), 2)))
        idx = np.unique(np.append(np.arange(0, n, step), n - 1))
        s = r[idx]

        def rows(a: npt.NDArray[Any]) -> list[Any]:
            return [[None if not math.isfinite(v) else float(v) for v in row] for row in np.asarray(a).tolist()] \
                if a.ndim == 2 else [None if not math.isfinite(v) else float(v) for v in a.tolist()]

        out["traces"] = {"t_s": rows(s["t"]), "pose": rows(s["pose"]), "pose_ref": rows(s["pose_ref"]),
                         "sliders": rows(s["sliders"]), "slider_ref": rows(s["slider_ref"]),
                         "errors": rows(s["sliders"] - s["slider_ref"]), "volts": rows(s["volts"])}
        return out


# -- building the plant as the loop does --------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _robot(robot_file: str | None) -> Robot:
    from server.model import load_robot

    return load_robot(robot_file)


@functools.lru_cache(maxsize=8)
def _model(model_file: str | None, robot_file: str | None) -> Any:
    """The dynamic model the laws use: the model file's, else the robot file's nominal one."""
    robot = _robot(robot_file)
    if not model_file:
        return robot.dynamics
    from server.model.model_file import load_model

    return load_model(model_file, robot.params).dynamic_model(robot.params)


def plant_params(params: RobotParams, mismatch: Mismatch) -> RobotParams:
    """The parameters the twin's plant simulates: the robot file's, changed by ``mismatch``.

    Raises:
        ConfigError: a payload mismatch on a robot file that carries a payload already.
    """
    if mismatch.none:
        return params
    sections: dict[str, Any] = {}
    if mismatch.payload_kg > 0.0:
        if params.inertia.payload_mass > 0.0:
            raise ConfigError("mismatch payload_kg needs a robot file without a payload "
                              f"(inertia.payload_mass = {params.inertia.payload_mass:g} kg)")
        sections["inertia"] = cylinder_payload(mismatch.payload_kg)
    if mismatch.friction_scale != 1.0:
        d = params.drive
        sections["drive"] = {"viscous_friction": d.viscous_friction * mismatch.friction_scale,
                             "coulomb_friction": d.coulomb_friction * mismatch.friction_scale}
    return params.replace(**sections)


def plant_hardware(robot: Robot, start: npt.ArrayLike, mismatch: Mismatch | None = None) -> Any:
    """The simulated backend of the twin, built as the loop process builds its sim backend.

    ``SimHardware(robot.params, seed=LoopOptions.sim_seed, start=..., **LoopOptions.sim_options)``
    (server.control.runtime.process ``_build``, with the defaults: no force or encoder noise,
    friction with the robot file's values, a 12-bit DAC, end stops), the plant powering up at
    rest at ``start`` [m]; with a mismatch the plant simulates :func:`plant_params`.
    """
    from server.io.sim import SimHardware
    from server.model.simulator import VirtualRobot

    m = mismatch or Mismatch()
    begin = np.asarray(start, dtype=np.float64)
    if m.none:
        return SimHardware(robot.params, seed=m.seed, start=begin)
    return SimHardware(robot.params, plant=VirtualRobot(plant_params(robot.params, m), seed=m.seed), start=begin)


class _Reference:
    """(k, t) -> the job's sample k (past the end: its last position, at rest)."""

    def __init__(self, job: TwinJob) -> None:
        self.p, self.v, self.a = job.position, job.velocity, job.acceleration
        self.n = len(job)
        self.end = JointReference.hold(job.position[-1])

    def __call__(self, k: int, t: float) -> JointReference:
        if k >= self.n:
            return self.end
        return JointReference(self.p[k], self.v[k], self.a[k])


def violation_rows(log: Any) -> list[dict[str, Any]]:
    """The first violation of each limit in a closed-loop run's log (``on_violation="record"``):
    ``t_s`` [s], ``limit``, ``axis``, ``value``, ``unit``, ``bound``, ``message``."""
    seen: set[str] = set()
    out = []
    for v in log.violations:
        lim = v.violation
        if lim.limit in seen:
            continue
        seen.add(lim.limit)
        out.append({"t_s": float(v.t), "limit": lim.limit, "axis": int(lim.axis), "value": float(lim.value),
                    "unit": lim.unit, "bound": float(lim.bound), "message": v.message})
    return out


def run_twin(job: TwinJob) -> TwinResult:
    """Run ``job`` on a fresh virtual robot through the loop's control path; pure (any process).

    Raises:
        ConfigError: a robot or model file that cannot be read, a payload on a robot with one.
        ControllerError, InvalidGain: an unknown law; a gain out of bounds or beyond stability
            (gain, unit and bound named).
        HardwareError: the simulated cards failed (a plant driven out of its range).
    """
    from server.control.registry import create_controller
    from server.control.runtime.runner import run_closed_loop
    from server.experiments.output import log_records

    t0 = time.perf_counter()
    robot = _robot(job.robot_file)
    model = _model(job.model_file, job.robot_file)
    law = create_controller(job.controller, model, robot.params, job.gains, period=job.period)
    hardware = plant_hardware(robot, job.start, job.mismatch)
    gains = {k: [float(x) for x in np.asarray(v, dtype=float).reshape(-1)] for k, v in law.gains.items()}
    meta = {"controller": law.name, "robot": robot.params.name, "twin": job.label, "gains": gains}
    log = run_closed_loop(robot, hardware, law, _Reference(job), len(job), period=job.period, start=job.start,
                          meta=meta, on_violation="record")
    records = log_records(log, job.pose_reference)
    figures = error_figures(records)
    wall = time.perf_counter() - t0
    sim = len(job) * job.period
    return TwinResult(job.label, law.name, gains, figures, float(figures.peak_volts),
                      float(figures.saturated_s), violation_rows(log), wall, sim, sim / wall if wall > 0 else math.inf,
                      records if job.keep_records else records[:0], len(job), job.trajectory, job.trajectory_key,
                      job.mismatch, job.period)
