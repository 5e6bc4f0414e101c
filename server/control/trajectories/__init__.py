"""Trajectories: task-space moves, sines, holds and sequences, and their joint references."""

from server.control.trajectories.hold import Hold
from server.control.trajectories.joint import JointTrajectory, TrajectorySampler, check_workspace, plan
from server.control.trajectories.point_to_point import PointToPoint, minimum_duration
from server.control.trajectories.profiles import PROFILES, blend
from server.control.trajectories.sampled import SampledTrajectory
from server.control.trajectories.sequence import SegmentSequence
from server.control.trajectories.sine import MultiSine, Sine, SineComponent
from server.control.trajectories.task import AXES, TaskReference, TaskSamples, TaskTrajectory

__all__ = [
    "AXES",
    "Hold",
    "JointTrajectory",
    "MultiSine",
    "PROFILES",
    "PointToPoint",
    "SampledTrajectory",
    "SegmentSequence",
    "Sine",
    "SineComponent",
    "TaskReference",
    "TaskSamples",
    "TaskTrajectory",
    "TrajectorySampler",
    "blend",
    "check_workspace",
    "minimum_duration",
    "plan",
]
