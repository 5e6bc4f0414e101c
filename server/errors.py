"""The one exception tree of prs3.

Every error a user can provoke derives from :class:`Prs3Error` and from the built-in kind
it resembles, so callers may catch either (``except ValueError`` keeps working). Messages
name the field, its unit and the bound that was broken.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "ControllerError",
    "ConvergenceError",
    "DynamicsError",
    "InvalidGain",
    "KinematicsError",
    "Prs3Error",
    "SingularityError",
    "TrajectoryError",
    "UnreachableError",
]


class Prs3Error(Exception):
    """Base class of every prs3 error."""


class ConfigError(Prs3Error, ValueError):
    """A robot or model file is missing a key, has a wrong type or a value out of bounds."""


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


class SharedStateError(Prs3Error, RuntimeError):
    """A shared-memory state block is missing, foreign or of another layout version."""


class RunFileError(Prs3Error, ValueError):
    """A run file (recording) is missing, incomplete or not a prs3 recording."""


class DynamicsError(Prs3Error, ValueError):
    """A dynamics or simulator input is malformed or out of bounds (field, unit, bound named)."""
