"""The console's wire models: REST requests and answers, stream frames (pydantic).

Each message is defined once here and validated on the way in (FastAPI) and documented at
``/docs``. Field names carry their unit when it is not SI (``_deg``, ``_dps``, ``_hz``,
``_s``); every field says its unit in its description and in ``json_schema_extra["unit"]``,
which the 422 handler quotes (:data:`FIELD_UNITS`). Bounds that depend on the robot (the
workspace, the gains of the running law) are checked by the service, also as 422.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["CommandResult", "ConsoleStatus", "ControllerRequest", "EStopRecord", "EStopRequest", "EmptyRequest",
           "FIELD_UNITS", "GainsRequest", "HelloFrame", "HomeRequest", "JogRequest", "LeaseRequest", "LeaseState",
           "MAX_BODY_BYTES", "MAX_REPLAY_SPEED", "MIN_REPLAY_SPEED", "MismatchRequest", "MultiSineRequest",
           "PointToPointRequest", "Progress", "ReplayFrame", "ReplayRequest", "ReplaySeekRequest", "ReplaySpeedRequest",
           "RobotInfo", "RunPatch", "SampleFrame", "SineComponentRequest", "SineRequest", "SweepRequest",
           "TrajectoryPreview", "TrajectoryRequest", "TwinRequest", "Violation", "WorkspaceAnswer", "You",
           "describe_trajectory", "trajectory_key"]

MAX_BODY_BYTES = 65536
"""Largest request body accepted [bytes] (a larger one is 413 before it is parsed)."""
MAX_JOG_MPS = 0.5
"""Largest heave jog rate accepted at the edge [m/s] (the loop clips to its own jog speed)."""
MAX_JOG_DPS = 90.0
"""Largest roll/pitch jog rate accepted at the edge [deg/s] (the loop clips to its own jog speed)."""
MAX_DURATION_S = 300.0
"""Longest trajectory accepted [s]."""
MAX_FREQUENCY_HZ = 50.0
"""Highest sine frequency accepted [Hz]."""

_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


def _f(unit: str, description: str, default: Any = ..., **bounds: Any) -> Any:
    """A field with its unit in the description and the schema (``unit``)."""
    text = f"{description} [{unit}]" if unit else description
    return Field(default, description=text, json_schema_extra={"unit": unit}, **bounds)


FIELD_UNITS: dict[str, str] = {
    "heave_m": "m", "roll_deg": "deg", "pitch_deg": "deg", "duration_s": "s", "max_speed_mps": "m/s",
    "heave_mps": "m/s", "roll_dps": "deg/s", "pitch_dps": "deg/s", "frequency_hz": "Hz", "phase_deg": "deg",
    "amplitude": "m for heave, deg for roll/pitch", "offset": "m for heave, deg for roll/pitch", "cycles": "cycles",
    "gains": "the gain's unit (GET /api/controllers)", "speed": "× real time", "t_s": "s", "payload_kg": "kg",
    "friction_scale": "× the model's friction", "samples": "runs", "force_limit_n": "N",
}
"""Unit of each request field by name (quoted by the 422 messages)."""


# -- requests -------------------------------------------------------------------------------------
class EmptyRequest(BaseModel):
    """No fields (enable, disable, stop, park, reset)."""

    model_config = _STRICT


class LeaseRequest(BaseModel):
    """Acquire, renew or take over the control lease."""

    model_config = _STRICT
    name: str = Field("", max_length=64, description="the operator's display name")
    take_over: bool = Field(False, description="take the lease from its current holder")


class ControllerRequest(BaseModel):
    """Switch the control law (bumplessly, between two periods)."""

    model_config = _STRICT
    name: str = Field(..., min_length=1, max_length=64, description="registry name (GET /api/controllers)")


Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class GainsRequest(BaseModel):
    """New gains of the running law: name -> one number (every slider) or three (one per slider)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    gains: dict[str, float | Vector3] = _f("the gain's unit (GET /api/controllers)", "gain values",
                                            min_length=1, max_length=16)


class JogRequest(BaseModel):
    """Jog rates; they act for ``jog_hold`` seconds unless renewed (dead-man); all zero stops."""

    model_config = _STRICT
    heave_mps: float = _f("m/s", "heave rate", 0.0, ge=-MAX_JOG_MPS, le=MAX_JOG_MPS)
    roll_dps: float = _f("deg/s", "roll rate", 0.0, ge=-MAX_JOG_DPS, le=MAX_JOG_DPS)
    pitch_dps: float = _f("deg/s", "pitch rate", 0.0, ge=-MAX_JOG_DPS, le=MAX_JOG_DPS)


class HomeRequest(BaseModel):
    """Home the encoders: at the hard stops, or at the known (parked) pose the operator confirms."""

    model_config = _STRICT
    method: Literal["hard_stop", "known_pose"] = Field("known_pose", description="homing method")


class EStopRequest(BaseModel):
    """Emergency stop (no token needed; never refused: any body, even none, is an e-stop)."""

    cause: str | None = Field(None, description="why (free text, cut to 96 bytes)")


class PointToPointRequest(BaseModel):
    """A straight rest-to-rest move to a pose; give ``duration_s`` or ``max_speed_mps`` (or both)."""

    model_config = _STRICT
    kind: Literal["point_to_point"]
    heave_m: float = _f("m", "goal heave (within the robot's workspace.heave_range)")
    roll_deg: float = _f("deg", "goal roll (within workspace.roll_range)")
    pitch_deg: float = _f("deg", "goal pitch (within workspace.pitch_range)")
    duration_s: float | None = _f("s", "move time", None, gt=0.0, le=MAX_DURATION_S)
    max_speed_mps: float | None = _f("m/s", "heave speed limit (angles: the same number in rad/s)", None,
                                     gt=0.0, le=1.0)


class SineRequest(BaseModel):
    """A sine on one axis about the current pose (or ``offset`` from it), for ``cycles`` cycles."""

    model_config = _STRICT
    kind: Literal["sine"]
    axis: Literal["heave", "roll", "pitch"] = Field(..., description="task axis")
    amplitude: float = _f("m for heave, deg for roll/pitch", "amplitude", gt=0.0, le=90.0)
    frequency_hz: float = _f("Hz", "frequency", gt=0.0, le=MAX_FREQUENCY_HZ)
    cycles: int = _f("cycles", "number of cycles", ge=1, le=10000)
    offset: float = _f("m for heave, deg for roll/pitch", "centre offset from the current pose on the axis", 0.0,
                       ge=-90.0, le=90.0)


class SineComponentRequest(BaseModel):
    """One component of a multi-sine."""

    model_config = _STRICT
    axis: Literal["heave", "roll", "pitch"] = Field(..., description="task axis")
    amplitude: float = _f("m for heave, deg for roll/pitch", "amplitude", gt=0.0, le=90.0)
    frequency_hz: float = _f("Hz", "frequency", gt=0.0, le=MAX_FREQUENCY_HZ)
    phase_deg: float = _f("deg", "phase", 0.0, ge=-360.0, le=360.0)


class MultiSineRequest(BaseModel):
    """A sum of sines about the current pose for ``duration_s``."""

    model_config = _STRICT
    kind: Literal["multisine"]
    components: list[SineComponentRequest] = Field(..., min_length=1, max_length=16, description="the sines")
    duration_s: float = _f("s", "length", gt=0.0, le=MAX_DURATION_S)


TrajectoryRequest = Annotated[PointToPointRequest | SineRequest | MultiSineRequest, Field(discriminator="kind")]
"""A trajectory to preview or run, discriminated by ``kind``."""


def trajectory_key(request: BaseModel) -> str:
    """The catalog's key of a trajectory request: :func:`server.runs.catalog.trajectory_key` of its
    JSON dump (defaults filled in; canonical JSON with sorted keys, hashed).

    Two requests with the same fields have the same key, so the catalog finds the earlier runs
    of "the same trajectory" by it, real and twin (it is relative to the pose it starts from,
    as the request is).
    """
    from server.runs.catalog import trajectory_key as catalog_key

    return catalog_key(request.model_dump(mode="json"))


def describe_trajectory(request: BaseModel) -> str:
    """A trajectory request in words, its kind and every parameter given (the catalog's
    ``trajectory`` of a real run and of its twin run alike)."""
    dump = request.model_dump(mode="json")
    kind = dump.pop("kind", "trajectory")
    parts = []
    for key, value in dump.items():
        if value is None:
            continue
        if isinstance(value, list):
            value = "[" + "; ".join(" ".join(f"{k}={v}" for k, v in c.items()) if isinstance(c, dict) else str(c)
                                    for c in value) + "]"
        parts.append(f"{key}={value}")
    return f"console {kind}" + (f": {', '.join(parts)}" if parts else "")


# -- runs, replay, twin ---------------------------------------------------------------------------
MIN_REPLAY_SPEED = 0.1
"""Slowest replay [× real time]."""
MAX_REPLAY_SPEED = 10.0
"""Fastest replay [× real time]."""
_TAGS = Annotated[list[Annotated[str, Field(min_length=1, max_length=40)]], Field(max_length=16)]


class RunPatch(BaseModel):
    """New tags, note or pin of a catalogued run (a field left out stays as it is)."""

    model_config = _STRICT
    tags: _TAGS | None = Field(None, description="the run's tags (replace the old ones)")
    note: str | None = Field(None, max_length=4000, description="free text")
    pinned: bool | None = Field(None, description="a pinned run is never removed by the retention")


class ReplayRequest(BaseModel):
    """Replay a recorded run in the 3D view (beside the live robot)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    id: str = Field(..., min_length=1, max_length=64, description="the run's catalog id")
    speed: float = _f("× real time", "replay speed", 1.0, ge=MIN_REPLAY_SPEED, le=MAX_REPLAY_SPEED)
    t_s: float = _f("s", "start at this time from the run's first sample", 0.0, ge=0.0)
    play: bool = Field(True, description="start playing at once (False: paused at t_s)")


class ReplaySeekRequest(BaseModel):
    """Move the replay to a time (it keeps playing or pausing)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    t_s: float = _f("s", "time from the run's first sample", ge=0.0)


class ReplaySpeedRequest(BaseModel):
    """Optional body of play: a new speed."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    speed: float | None = _f("× real time", "replay speed", None, ge=MIN_REPLAY_SPEED, le=MAX_REPLAY_SPEED)


class MismatchRequest(BaseModel):
    """How the twin's plant differs from the model the laws use."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    payload_kg: float = _f("kg", "extra payload on the platform", 0.0, ge=0.0, le=50.0)
    friction_scale: float = _f("× the model's friction", "friction factor", 1.0, ge=0.0, le=10.0)
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the twin's noise")


_GAINS = dict[str, float | Vector3]


class TwinRequest(BaseModel):
    """A trajectory to try on the digital twin, from the robot's present sliders."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    controller: str | None = Field(None, min_length=1, max_length=64,
                                   description="law (None: the one in charge)")
    gains: _GAINS | None = _f("the gain's unit (GET /api/controllers)",
                              "gains (None: the running law's, or the proposed law's defaults)", None, max_length=16)
    trajectory: TrajectoryRequest
    mismatch: MismatchRequest | None = None


class SweepRequest(BaseModel):
    """A grid or random search over one law's gains on the twin, ranked by an objective."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    controller: str = Field(..., min_length=1, max_length=64, description="law whose gains are swept")
    trajectory: TrajectoryRequest
    gains: _GAINS | None = _f("the gain's unit (GET /api/controllers)",
                              "the gains not swept (None: the law's defaults)", None, max_length=16)
    grid: dict[str, Annotated[list[float], Field(min_length=1, max_length=64)]] | None = _f(
        "the gain's unit (GET /api/controllers)", "gain -> values (every combination runs)", None, max_length=8)
    random: dict[str, Annotated[list[float], Field(min_length=2, max_length=2)]] | None = _f(
        "the gain's unit (GET /api/controllers)", "gain -> [low, high] (log-uniform)", None, max_length=8)
    samples: int = _f("runs", "random samples", 16, ge=1, le=1000)
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the random search")
    objective: Literal["rms", "peak_volts", "saturation"] = Field("rms", description="what is ranked (lowest first)")
    mismatch: MismatchRequest | None = None


# -- answers --------------------------------------------------------------------------------------
class CommandResult(BaseModel):
    """The loop's answer to a command (a refusal is HTTP 409 with the loop's reason instead)."""

    accepted: bool = Field(..., description="the loop accepted the command")
    kind: str = Field(..., description="the command's kind")
    message: str = Field("", description="how it was carried out")


class LeaseState(BaseModel):
    """Who holds the control lease."""

    holder: str = Field(..., description="client id (X-Prs3-Client)")
    name: str = Field(..., description="display name (X-Prs3-Name)")
    since: float = Field(..., description="held since [s, Unix time]")
    expires_in_s: float = Field(..., description="free after this much silence [s]")


class Progress(BaseModel):
    """The loop's start-up progress."""

    stage: str = Field(..., description="what it does now")
    done: int = Field(..., description="steps done (e.g. kernels compiled)")
    total: int = Field(..., description="steps known (0: unknown)")
    message: str = Field(..., description="in words")
    elapsed_s: float = Field(..., description="since the start [s]")


class You(BaseModel):
    """What the asking client may do."""

    operator: bool = Field(..., description="the request carried the operator token")
    holds_lease: bool = Field(..., description="this client holds the control lease")


class EStopRecord(BaseModel):
    """One e-stop: when, who pressed it and why."""

    t: float = Field(..., description="when [s, Unix time]")
    who: dict[str, Any] = Field(..., description="client id, name, remote address")
    cause: str = Field(..., description="why")
    token: bool = Field(..., description="the request carried the operator token")


class ConsoleStatus(BaseModel):
    """The console's state: start-up phase, the loop's own status, the lease, recent e-stops."""

    phase: Literal["starting", "ready", "failed", "stopping"] = Field(..., description="console phase")
    progress: Progress
    error: str = Field("", description="why the start failed (phase 'failed')")
    loop: dict[str, Any] | None = Field(None, description="the loop's LoopStatus (web/schema/loop_status.schema.json)")
    lease: LeaseState | None = None
    you: You
    estops: list[EStopRecord] = Field(default_factory=list, description="the latest e-stops, oldest first")
    recording: str = Field("", description="the run file being recorded ('' if none)")
    stalled: str = Field("", description="why the loop is stalled now: alive but not answering or publishing "
                         "('' if it is not; the console fails if a stall lasts 5 s)")


class Violation(BaseModel):
    """Where a previewed trajectory breaks a limit."""

    t_s: float = Field(..., description="time of the first bad sample [s]")
    axis: str = Field(..., description="the limit's short name (heave_range, stroke, speed, ...)")
    value: float | None = Field(None, description="the offending value (unit as the message says)")
    bound: str = Field("", description="the bound")
    message: str = Field(..., description="in words: field, unit and bound")


class TrajectoryPreview(BaseModel):
    """A trajectory sampled for display (<= 600 points) and checked against the workspace and speed."""

    ok: bool = Field(..., description="it would be accepted")
    duration_s: float = Field(..., description="length [s]")
    t_s: list[float] = Field(..., description="sample times [s]")
    heave_m: list[float] = Field(..., description="heave [m]")
    roll_deg: list[float] = Field(..., description="roll [deg]")
    pitch_deg: list[float] = Field(..., description="pitch [deg]")
    peak_slider_speed_mps: float | None = Field(..., description="fastest slider speed [m/s] (None: the "
                                                                 "trajectory leaves the workspace)")
    violations: list[Violation] = Field(default_factory=list)


class RobotInfo(BaseModel):
    """The robot: parameters (as `prs3 config --json`), home pose and limits."""

    params: dict[str, Any] = Field(..., description="every parameter, SI units, TOML key names")
    home: list[float] = Field(..., description="home pose heave [m], roll [rad], pitch [rad]")
    home_sliders: list[float] = Field(..., description="slider heights at home [m]")
    stroke: list[float] = Field(..., description="slider stroke [m, m]")
    max_slider_speed: float = Field(..., description="top slider speed [m/s]")
    dac_range: float = Field(..., description="DAC output magnitude: the volts span ±dac_range [V]")
    dac_limits: list[float] = Field(..., description="DAC output range, lowest and highest [V, V]")
    period: float = Field(..., description="control period [s]")
    backend: str = Field(..., description="hardware backend (sim or comedi)")


class WorkspaceAnswer(BaseModel):
    """Reachable roll–pitch grid at one heave."""

    heave: float = Field(..., description="heave [m]")
    roll_deg: list[float] = Field(..., description="grid rolls [deg]")
    pitch_deg: list[float] = Field(..., description="grid pitches [deg]")
    reachable: list[list[bool]] = Field(..., description="reachable[i][j] for (roll_deg[i], pitch_deg[j])")
    limit: list[list[str]] = Field(..., description="the limit that stops each pose ('ok' if reachable)")


# -- stream frames ------------------------------------------------------------------------------
class HelloFrame(BaseModel):
    """First frame of the stream."""

    type: Literal["hello"] = "hello"
    stream_rate: float = Field(..., description="sample frames per second [Hz]")
    period: float | None = Field(None, description="control period [s] (None while the loop starts)")


class ReplayFrame(BaseModel):
    """Where the replay is (at most 10 frames a second while one is loaded, one when it stops)."""

    type: Literal["replay"] = "replay"
    id: str = Field(..., description="the replayed run ('' once stopped)")
    state: Literal["playing", "paused", "ended", "stopped"] = Field(..., description="replay state")
    t_s: float = Field(..., description="position from the run's first sample [s]")
    duration_s: float = Field(..., description="length of the run [s]")
    speed: float = Field(..., description="replay speed [× real time]")
    played_s: float = Field(..., description="replay-clock time spent playing since the last start or seek [s]")
    trajectory_start_s: float | None = Field(None, description="where the trajectory starts in the run [s]")


class SampleFrame(BaseModel):
    """The newest loop sample, once per stream tick (decimated on the server)."""

    type: Literal["sample"] = "sample"
    index: int = Field(..., description="sample number since the loop started")
    t: float = Field(..., description="loop time [s]")
    published: float = Field(..., description="wall-clock time the loop published it [s, Unix time]")
    pose: list[float] = Field(..., description="measured heave [m], roll [rad], pitch [rad]")
    pose_ref: list[float] = Field(..., description="reference heave [m], roll [rad], pitch [rad]")
    sliders: list[float] = Field(..., description="slider heights [m]")
    slider_ref: list[float] = Field(..., description="slider references [m]")
    errors: list[float] = Field(..., description="sliders - slider_ref [m]")
    velocity: list[float] = Field(..., description="slider velocities [m/s]")
    volts: list[float] = Field(..., description="DAC outputs [V]")
    state: str = Field(..., description="safety state")
    controller: str = Field(..., description="law in charge")
    flags: int = Field(..., description="raw flag bits")
    saturated: list[bool] = Field(..., description="slider i's drive saturated")
    late_cycle: bool = Field(..., description="the cycle overran")
