"""Safety: the supervisor's states and transitions, the per-cycle limits, the plan check.

- :mod:`~server.control.safety.supervisor`: idle, homing, ready, running, parking, fault, estop;
  the transition table; e-stop from every state; the output gate.
- :mod:`~server.control.safety.limits`: the limits checked every cycle and the first one broken.
- :mod:`~server.control.safety.instability`: the growing-oscillation detector behind the
  ``instability`` limit.
- :mod:`~server.control.safety.plan_check`: the one check of a planned trajectory's samples
  (finite, soft stroke, speed, acceleration, derivatives consistent with the positions), and
  its task-level sibling for target poses and sampled poses.
"""

from server.control.safety.instability import InstabilityDetector
from server.control.safety.limits import LIMITS, LimitChecker, Limits, LimitSpec, Violation
from server.control.safety.plan_check import check_plan_grid, check_plan_samples, check_target, check_task_samples
from server.control.safety.supervisor import (
                                              OUTPUT_STATES,
                                              TRANSITIONS,
                                              UNHOMING_CAUSES,
                                              Decision,
                                              SafetyEvent,
                                              SafetyState,
                                              Supervisor,
)

__all__ = [
    "Decision",
    "InstabilityDetector",
    "LIMITS",
    "LimitChecker",
    "LimitSpec",
    "Limits",
    "OUTPUT_STATES",
    "SafetyEvent",
    "SafetyState",
    "Supervisor",
    "TRANSITIONS",
    "UNHOMING_CAUSES",
    "Violation",
    "check_plan_grid",
    "check_plan_samples",
    "check_target",
    "check_task_samples",
]
