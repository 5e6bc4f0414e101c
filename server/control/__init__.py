"""Control: the laws and, in subpackages, everything that runs them.

Flat in this package, the control laws and their interface: :mod:`~server.control.controller`
(the interface, joint state and reference types), :mod:`~server.control.gains`,
:mod:`~server.control.integrator`, :mod:`~server.control.velocity` (rate estimate),
:mod:`~server.control.cycle` (one period: FK, velocity, law, volts), the paper's nine laws (§4) in
:mod:`~server.control.passivity` and :mod:`~server.control.inverse_dynamics`, and
:mod:`~server.control.registry` (built-in and plug-in laws by name).

Subpackages, each importing only the ones before it:

- :mod:`server.control.trajectories`: task and joint trajectories, their planning, the loop's
  reference sources and the jog limiter;
- :mod:`server.control.safety`: the supervisor, the per-cycle limits, the plan check;
- :mod:`server.control.link`: what front ends use: commands, the command socket, the shared
  state, the loop's options, its launcher and :class:`~server.control.link.client.LoopClient`;
- :mod:`server.control.runtime`: the real-time loop, its command handlers, timing, real-time
  setup, the loop process and offline closed-loop runs.
"""

from server.control.controller import (
                                       Controller,
                                       DynamicTermsLike,
                                       FrictionCompensation,
                                       JointReference,
                                       JointState,
                                       LawOutput,
                                       ModelTerms,
)
from server.control.cycle import ControlCycle, ControlOutput, CycleResult
from server.control.gains import GainSet, GainSpec
from server.control.integrator import Integrator
from server.control.inverse_dynamics import InverseDynamics, InverseDynamicsIntegral, InverseDynamicsTracking
from server.control.passivity import PDG, PDG0, PID, PadenPanja, SadeghHorowitz, SlotineLi
from server.control.registry import (
                                       BUILTIN_CONTROLLERS,
                                       ENTRY_POINT_GROUP,
                                       available_controllers,
                                       check_controller_class,
                                       create_controller,
                                       load_controller_file,
)

__all__ = [
    "BUILTIN_CONTROLLERS",
    "ControlCycle",
    "ControlOutput",
    "Controller",
    "CycleResult",
    "DynamicTermsLike",
    "ENTRY_POINT_GROUP",
    "FrictionCompensation",
    "GainSet",
    "GainSpec",
    "Integrator",
    "InverseDynamics",
    "InverseDynamicsIntegral",
    "InverseDynamicsTracking",
    "JointReference",
    "JointState",
    "LawOutput",
    "ModelTerms",
    "PDG",
    "PDG0",
    "PID",
    "PadenPanja",
    "SadeghHorowitz",
    "SlotineLi",
    "available_controllers",
    "check_controller_class",
    "create_controller",
    "load_controller_file",
]
