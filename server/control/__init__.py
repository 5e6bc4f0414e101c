"""Control: the controller interface, the paper's nine laws (§4), the registry, trajectories."""

from server.control.controller import (ControlOutput, Controller, DynamicTermsLike, FrictionCompensation,
                                       JointReference, JointState, ModelTerms)
from server.control.gains import GainSet, GainSpec
from server.control.integrator import Integrator
from server.control.inverse_dynamics import InverseDynamics, InverseDynamicsIntegral, InverseDynamicsTracking
from server.control.passivity import PDG, PDG0, PID, PadenPanja, SadeghHorowitz, SlotineLi
from server.control.registry import (BUILTIN_CONTROLLERS, ENTRY_POINT_GROUP, available_controllers,
                                     check_controller_class, create_controller, load_controller_file)

__all__ = [
    "BUILTIN_CONTROLLERS",
    "ControlOutput",
    "Controller",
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
