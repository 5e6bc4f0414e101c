"""The one exception tree of prs3.

Every error a user can provoke derives from :class:`Prs3Error` and from the built-in kind
it resembles, so callers may catch either (``except ValueError`` keeps working). Messages
name the field, its unit and the bound that was broken.
"""

from __future__ import annotations

__all__ = [
    "CommandError",
    "ConfigError",
    "ControllerError",
    "ConvergenceError",
    "DynamicsError",
    "HardwareError",
    "InputTypeError",
    "InvalidGain",
    "KinematicsError",
    "LeaseError",
    "LoopDeadError",
    "NotFoundError",
    "NotReadyError",
    "Prs3Error",
    "RoleError",
    "RunFileError",
    "SafetyError",
    "SceneError",
    "ScriptError",
    "SharedStateError",
    "SingularityError",
    "TokenFileError",
    "TrajectoryError",
    "UnreachableError",
    "WireError",
]


class Prs3Error(Exception):
    """Base class of every prs3 error."""


class ConfigError(Prs3Error, ValueError):
    """A robot or model file, or an option, is missing a key, has a wrong type or a value out of bounds."""


class ScriptError(ConfigError):
    """A motion script is malformed: ``line`` (1-based, None if unknown) and ``key`` (dotted,
    e.g. ``segments[2].amplitude_deg``, segments counted from 1) locate it; the message names
    the line, the key, the unit and the bound."""

    def __init__(self, message: str, *, line: int | None = None, key: str = "") -> None:
        super().__init__(message)
        self.line = line
        self.key = key


class KinematicsError(Prs3Error, ValueError):
    """A kinematic problem has no (valid) solution."""


class UnreachableError(KinematicsError):
    """A pose or slider set lies outside the workspace; ``reason`` says which limit."""

    def __init__(self, message: str, *, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


class ConvergenceError(KinematicsError):
    """The forward-kinematics Newton iteration did not reach its tolerance."""

    def __init__(self, message: str, *, iterations: int = 0, residual: float = float("nan")) -> None:
        super().__init__(message)
        self.iterations = iterations
        self.residual = residual


class SingularityError(KinematicsError):
    """The mechanism is at (or numerically too near) a singular configuration."""


class InvalidGain(Prs3Error, ValueError):
    """A controller gain is unknown, non-finite, of the wrong length or out of its bounds."""


class ControllerError(Prs3Error, ValueError):
    """A controller is unknown, cannot be loaded, or is declared or used incorrectly."""


class TrajectoryError(Prs3Error, ValueError):
    """A trajectory is ill-formed or leaves the workspace.

    ``time`` [s], ``pose`` (heave [m], roll [rad], pitch [rad]) and ``reason`` (the limit's
    short name, as in :data:`server.model.workspace.REASONS`) locate the first bad sample
    when the trajectory is unreachable; they are ``None``/empty otherwise.
    """

    def __init__(self, message: str, *, time: float | None = None,
                 pose: tuple[float, float, float] | None = None, reason: str = "") -> None:
        super().__init__(message)
        self.time = time
        self.pose = pose
        self.reason = reason


class HardwareError(Prs3Error, RuntimeError):
    """A hardware backend cannot be configured or used (missing library, device, channel)."""


class SafetyError(Prs3Error, RuntimeError):
    """The safety supervisor refused a transition; ``reason`` says why."""

    def __init__(self, message: str, *, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


class CommandError(Prs3Error, ValueError):
    """A command to the control loop is malformed (field, unit and bound named)."""


class WireError(CommandError):
    """A frame of the command socket cannot be encoded or decoded (field and bound named).

    ``id`` and ``kind`` are those of the command the frame carried when they could be read
    (-1 and ``"unknown"`` otherwise), so the rejection can be matched by the sender.
    """

    def __init__(self, message: str, *, id: int = -1, kind: str = "unknown") -> None:
        super().__init__(message)
        self.id = id
        self.kind = kind


class SharedStateError(Prs3Error, RuntimeError):
    """A shared-memory state block is missing, foreign or of another layout version."""


class LoopDeadError(SharedStateError):
    """The control loop is dead or frozen: its process is gone, or it has not published for
    longer than the client's limit (``age`` [s] since its last publish; ``pid`` its process;
    ``alive``: the process is still there, i.e. the loop is frozen or stalled, not gone)."""

    def __init__(self, message: str, *, age: float = float("inf"), pid: int = -1, alive: bool = False) -> None:
        super().__init__(message)
        self.age = age
        self.pid = pid
        self.alive = alive


class RoleError(Prs3Error, PermissionError):
    """A viewer's client was asked for what only the operator's client may do (command motion, beat)."""


class RunFileError(Prs3Error, ValueError):
    """A run file (recording) is missing, incomplete or not a prs3 recording."""


class DynamicsError(Prs3Error, ValueError):
    """A dynamics or simulator input is malformed or out of bounds (field, unit, bound named)."""


class InputTypeError(Prs3Error, TypeError):
    """A value given at an API edge has the wrong type, or a class is declared with one
    (a wire record, a run's metadata); the message names the field and the type expected."""


class NotFoundError(Prs3Error, KeyError):
    """A name (a run's field, a result's row) is not there; the message lists the valid ones."""

    def __str__(self) -> str:  # KeyError's own str() quotes its message
        return str(self.args[0]) if self.args else ""


class TokenFileError(Prs3Error, PermissionError):
    """The console's operator-token file cannot be created or read, or others may read it (path and mode named)."""


class LeaseError(Prs3Error, PermissionError):
    """Another operator holds the console's control lease (``holder``, ``name``, ``since`` [s, Unix time])."""

    def __init__(self, message: str, *, holder: str = "", name: str = "", since: float = 0.0) -> None:
        super().__init__(message)
        self.holder = holder
        self.name = name
        self.since = since


class NotReadyError(Prs3Error, RuntimeError):
    """The console's control loop is not up (starting, failed or stopping): what it is doing is named."""


class SceneError(Prs3Error, RuntimeError):
    """The console's 3D view was used before ``start()`` (or after ``stop()``), or started twice."""
