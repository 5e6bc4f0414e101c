"""Robot model: parameters, kinematics, workspace (dynamics and the virtual robot follow)."""

from server.model.kinematics import FKSolution, IKBatch, IKSolution, Motion, Pose
from server.model.params import RobotParams, default_robot_path, load_params
from server.model.robot import Robot, load_robot
from server.model.workspace import Reachability, WorkspaceMap

__all__ = [
    "FKSolution",
    "IKBatch",
    "IKSolution",
    "Motion",
    "Pose",
    "Reachability",
    "Robot",
    "RobotParams",
    "WorkspaceMap",
    "default_robot_path",
    "load_params",
    "load_robot",
]
