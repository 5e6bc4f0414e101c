"""The real loop process refuses what would endanger the robot: destabilising gains, plans whose derivatives
contradict their positions, absurd robot files — each with its reason, the loop alive and in the right state."""

from __future__ import annotations

import dataclasses
import os
import re
import uuid
from pathlib import Path

import numpy as np
import pytest

from server.control.link import commands
from server.control.link.channel import CommandClient
from server.control.link.client import LoopClient, running_pid
from server.control.link.options import LoopOptions
from server.control.link.plan_shm import write_plan
from server.control.safety.supervisor import SafetyState
from server.control.trajectories import PointToPoint, plan
from server.errors import ConfigError
from server.model import load_robot
from server.model.params import default_robot_path

ROBOT = load_robot()


@pytest.fixture(scope="module")
def client():
    c = LoopClient.start(LoopOptions(name=f"t_{uuid.uuid4().hex[:8]}", heartbeat_timeout=2.0))
    c.home()
    c.enable()
    c.move_sliders(ROBOT.home.sliders, duration=0.5, max_speed=0.1)
    c.wait_state("ready", 10)
    yield c
    c.stop()


def test_a_destabilising_gain_is_refused_with_the_largest_stable_value(client):
    """kp = 1e8 and kd = 1e6 on PD+G: refused naming the largest stable value at the loop's period; gains unchanged."""
    before = client.status().gains
    for gains, name in (({"kp": 1e8}, "kp"), ({"kd": 1e6}, "kd")):
        reply = client.set_gains(gains)
        assert not reply.accepted
        match = re.search(r"gain '(\w+)'.*largest stable value ([0-9.e+]+) at period ([0-9.e-]+) s", reply.reason)
        assert match and match.group(1) == name, reply.reason
        assert float(match.group(2)) < next(iter(gains.values())) and float(match.group(3)) == client.period
    assert client.status().gains == before
    assert client.safety_state() is SafetyState.READY
    stable = float(match.group(2)) * 0.5
    assert client.set_gains({name: stable}).accepted  # half the bound: accepted


def test_a_plan_whose_velocity_contradicts_its_positions_is_refused(client):
    """A hand-made plan with velocities twice the positions' derivative is refused naming a sample; nothing moves."""
    z = ROBOT.params.geometry.home_heave
    joint = plan(ROBOT, PointToPoint((z, 0.0, 0.0), (z + 0.01, 0.0, 0.0), 1.0), period=client.period)
    forged = dataclasses.replace(joint, velocity=joint.velocity * 2.0)
    link = CommandClient(client.name, timeout=10.0)
    try:
        with write_plan(forged) as segment:
            reply = link.request(commands.RunTrajectory(plan=segment.name, description="forged", id=7))
    finally:
        link.close()
    assert not reply.accepted and "sample" in reply.reason and "velocity" in reply.reason, reply.reason
    assert client.safety_state() is SafetyState.READY
    with write_plan(joint) as segment:  # the honest plan of the same move is played
        link = CommandClient(client.name, timeout=10.0)
        try:
            honest = link.request(commands.RunTrajectory(plan=segment.name, description="honest", id=8))
        finally:
            link.close()
    assert honest.accepted, honest
    client.wait_state("ready", 5)


@pytest.mark.parametrize("edit,pattern", [
    (("period = ", "period = 1e-09"), r"control\.period.*\[s\]"),
    (("# watchdog = ", "watchdog = 1e9"), r"hardware\.watchdog.*\[s\]"),
    (("platform_mass = ", "platform_mass = 1e300"), r"platform_mass.*\[kg\]"),
])
def test_an_absurd_robot_file_is_refused_before_any_process_starts(tmp_path, edit, pattern):
    """A robot file with an absurd period, watchdog or mass: ConfigError naming key and unit, and no loop process."""
    text = Path(default_robot_path()).read_text()
    key, new = edit
    lines = [new if line.strip().startswith(key) else line for line in text.splitlines()]
    assert lines != text.splitlines(), f"no line starts with {key!r}"
    robot_file = tmp_path / "absurd.toml"
    robot_file.write_text("\n".join(lines) + "\n")
    name = f"t_{uuid.uuid4().hex[:8]}"
    children = _children()
    with pytest.raises(ConfigError, match=pattern):
        LoopClient.start(LoopOptions(name=name, robot_file=str(robot_file)))
    assert running_pid(name) is None and _children() == children


@pytest.mark.parametrize("period", [-1.0, float("nan"), 1.0, 0.0])
def test_absurd_loop_options_are_refused_naming_the_field(period):
    """LoopOptions(period=-1 | nan | 1.0 | 0) is refused at once, naming the field and its unit."""
    with pytest.raises(ConfigError, match=r"period.*\[s\]"):
        LoopOptions(name="t_options", period=period)


def _children() -> set[int]:
    """Process ids whose parent is this process."""
    me = os.getpid()
    out = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == me:
                out.add(int(entry))
    return out


def test_children_scan_sees_a_child():
    """The /proc scan used above does find a child process (the check is not vacuous)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        assert proc.pid in _children()
    finally:
        proc.kill()
        proc.wait()
    assert np.isfinite(ROBOT.params.control.period)
