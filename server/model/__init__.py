"""Robot model: parameters, kinematics, workspace, dynamics and the virtual robot."""

from server.model.dynamics import (
    STANDARD_PARAMETER_NAMES,
    BaseParameters,
    DynamicModel,
    DynamicTerms,
    Energy,
    base_parameters,
    regressor,
    regressor_batch,
    standard_parameters,
)
from server.model.kinematics import FKSolution, IKBatch, IKSolution, Motion, Pose
from server.model.params import RobotParams, default_robot_path, load_params
from server.model.robot import Robot, load_robot
from server.model.simulator import SimState, VirtualRobot
from server.model.workspace import Reachability, WorkspaceMap

__all__ = [
    "BaseParameters",
    "DynamicModel",
    "DynamicTerms",
    "Energy",
    "FKSolution",
    "IKBatch",
    "IKSolution",
    "Motion",
    "Pose",
    "Reachability",
    "Robot",
    "RobotParams",
    "STANDARD_PARAMETER_NAMES",
    "SimState",
    "VirtualRobot",
    "WorkspaceMap",
    "base_parameters",
    "default_robot_path",
    "load_params",
    "load_robot",
    "regressor",
    "regressor_batch",
    "standard_parameters",
]
