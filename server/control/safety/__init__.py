"""Safety: the supervisor's states and transitions, the per-cycle limits, the plan check.

- :mod:`~server.control.safety.supervisor`: idle, homing, ready, running, parking, fault, estop;
  the transition table; e-stop from every state; the output gate.
- :mod:`~server.control.safety.limits`: the limits checked every cycle and the first one broken.
- :mod:`~server.control.safety.plan_check`: targets and sampled trajectories checked before
  they reach a controller.
"""

from server.control.safety.limits import LIMITS, LimitChecker, Limits, LimitSpec, Violation
from server.control.safety.plan_check import ReferenceGuard
from server.control.safety.supervisor import (OUTPUT_STATES, TRANSITIONS, UNHOMING_CAUSES, Decision, SafetyEvent,
                                              SafetyState, Supervisor)

__all__ = [
    "Decision",
    "LIMITS",
    "LimitChecker",
    "LimitSpec",
    "Limits",
    "OUTPUT_STATES",
    "ReferenceGuard",
    "SafetyEvent",
    "SafetyState",
    "Supervisor",
    "TRANSITIONS",
    "UNHOMING_CAUSES",
    "Violation",
]
