"""An in-process control loop on the virtual robot, homed, enabled and READY at the home pose
(``ControlLoop.submit`` and ``run_for`` on a fake clock: no process, no sleeping)."""

from __future__ import annotations

import math
from typing import Any

from server.control.link import commands
from server.control.link.options import LoopOptions
from server.control.runtime.loop import ControlLoop
from server.control.safety.supervisor import SafetyState
from server.control.trajectories.sources import SliderGoal
from server.io.homing import parked_sliders
from server.io.sim import SimHardware
from server.model import Robot


def ready_loop(robot: Robot, **options: Any) -> ControlLoop:
    """A loop started at the parked pose, homed there, enabled and moved home; READY.
    ``options``: LoopOptions fields (the heartbeat never times out unless one is given)."""
    hw = SimHardware(robot.params, seed=3, start=parked_sliders(robot.params))
    loop = ControlLoop(robot, hw, LoopOptions(**{"heartbeat_timeout": math.inf, **options}))
    loop.start()
    loop.run_for(30)
    home = tuple(float(v) for v in robot.home.sliders)
    for c in (commands.Home(method="known_pose", confirmed=True), commands.Enable(),
              commands.RunTrajectory(trajectory=SliderGoal(home, 0.5, 0.1, 0.5))):  # type: ignore[arg-type]
        assert loop.submit(c).accepted
    loop.run_for(3000)
    assert loop.supervisor.state is SafetyState.READY
    return loop
