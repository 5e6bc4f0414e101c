"""What a command needs before the loop's thread sees it: checks that take longer than a period.

:class:`CommandIntake` runs on the command server's plans thread
(:attr:`~server.control.link.channel.CommandServer.precheck`), below the loop's priority on its
CPU: a plan in shared memory is copied into this process and every sample checked, chunk by
chunk; a gain change is judged against the stability bound. The loop's thread then checks only
what depends on the moment (state, start next to the current reference) and applies the
change with bounded-time checks.
"""

from __future__ import annotations

import weakref
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from server.control.link import commands
from server.control.link.plan_shm import PlanChunk, read_plan
from server.control.safety.plan_check import check_plan_grid, check_plan_samples
from server.control.trajectories import JointTrajectory, plan
from server.control.trajectories.sources import PlannedTrajectory, SliderGoal
from server.errors import Prs3Error

if TYPE_CHECKING:
    from server.control.runtime.loop import ControlLoop

__all__ = ["CommandIntake"]


class CommandIntake:
    """The loop's command intake: plans and gain changes checked before they are queued.

    Args:
        loop: the loop whose robot, period, limits and running law the checks use.
    """

    def __init__(self, loop: ControlLoop) -> None:
        self._loop = loop
        self._checked: weakref.WeakValueDictionary[int, JointTrajectory] = weakref.WeakValueDictionary()
        """Plans checked here, in this process, by id (a sender cannot mark one)."""

    def checked(self, joint: JointTrajectory) -> bool:
        """Whether :meth:`precheck` checked this very plan (it need not be checked again)."""
        return self._checked.get(id(joint)) is joint

    def precheck(self, item: Any, *, plan_here: bool = False) -> Any:
        """The long part of a trajectory command, done before it reaches the loop's thread.

        Called by the command server's plans thread (:attr:`CommandServer.precheck`). A
        plan in shared memory (``RunTrajectory.plan``) is copied into this process and every
        sample checked there, chunk by chunk (:func:`~server.control.link.plan_shm.read_plan`
        with :meth:`check_plan`: grid, finite numbers, soft stroke, slider speed; a 10-minute
        plan takes tens of ms, longer than the hardware watchdog allows a period), and the
        command comes back carrying the checked copy. A slider-space goal comes back as the
        trajectory the handler plays. The loop then checks only what depends on the moment
        (state, start next to the current reference). A task trajectory that is not planned
        yet is refused: planning a long one takes seconds of CPU, and the command threads run
        at a real-time priority on the loop's CPU, where that much would have the kernel
        throttle every real-time thread on it, the loop included (``sched_rt_runtime_us``).
        :meth:`LoopClient.run_trajectory` plans on the front end (``plan_here``: plan it on
        this thread, for in-process use by :meth:`ControlLoop.submit`). A gain change is judged against the
        stability bound here (a refusal searches the largest safe value: about a millisecond);
        the handler then applies it with the bounded-time check. Other commands pass unchanged.
        Returns the command or a Reject.
        """

        if isinstance(item, commands.SetGains):
            try:  # the stability bound's refusal searches the largest safe value: ~1 ms, not here in a period
                self._loop.cycle.controller.check_gains(item.as_dict())
            except Prs3Error as exc:
                return commands.Reject(item.id, item.kind, str(exc))
            return item
        if not isinstance(item, commands.RunTrajectory):
            return item
        checked = commands.check(item)
        if isinstance(checked, commands.Reject):
            return checked
        if item.goal is not None:
            return replace(item, trajectory=item.goal, goal=None)
        if item.plan:
            try:
                joint = read_plan(item.plan, check=self.check_plan)
            except Prs3Error as exc:
                return commands.Reject(item.id, item.kind, str(exc))
            self._checked[id(joint)] = joint
            return replace(item, trajectory=PlannedTrajectory(joint, item.description), plan="")
        if isinstance(item.trajectory, SliderGoal):
            return checked
        if not plan_here and not isinstance(item.trajectory, (PlannedTrajectory, JointTrajectory)):
            return commands.Reject(item.id, item.kind,
                                   f"trajectory {type(item.trajectory).__name__} is not planned: the loop takes "
                                   "planned trajectories only (LoopClient.run_trajectory plans and checks one on the "
                                   "front end, then sends it)")
        try:
            joint = self.joint_of(item.trajectory)
        except Prs3Error as exc:  # TrajectoryError names time, pose and limit
            return commands.Reject(item.id, item.kind, str(exc))
        except Exception as exc:  # an in-process object that is no trajectory: refused, not raised
            return commands.Reject(item.id, item.kind, f"trajectory could not be planned: {type(exc).__name__}: {exc}")
        why = self.check_plan(joint)
        if why:
            return commands.Reject(item.id, item.kind, why)
        self._checked[id(joint)] = joint
        return replace(item, trajectory=PlannedTrajectory(joint, item.description))

    def joint_of(self, trajectory: Any) -> JointTrajectory:
        """The joint trajectory of a planned one, or planned here (TrajectoryError names time, pose, limit)."""
        if isinstance(trajectory, PlannedTrajectory):
            return trajectory.joint
        if isinstance(trajectory, JointTrajectory):
            return trajectory
        return plan(self._loop.robot, trajectory, period=self._loop.period)

    def check_plan(self, joint: JointTrajectory | PlanChunk) -> str:
        """A planned trajectory the loop may play: its grid, and every sample
        (:func:`~server.control.safety.plan_check.check_plan_samples`: finite, soft stroke,
        slider speed and acceleration, derivatives consistent with the positions)."""
        return check_plan_grid(joint.period, self._loop.period) or check_plan_samples(
            joint.position, joint.velocity, joint.acceleration, period=self._loop.period, limits=self._loop.limits)
