"""Command protocol: validation, pickling, ids, acknowledgement or rejection with the reason."""

from __future__ import annotations

import dataclasses
import math
import pickle
import time

import pytest

from server.control.link.commands import (COMMANDS, Ack, Command, CommandChannel, EStop, Heartbeat, Home, Jog, Park, Reject,
                                     RunTrajectory, SelectController, SetGains, check)
from server.errors import CommandError


@dataclasses.dataclass(frozen=True)
class _Line:
    """A minimal picklable trajectory (duration and evaluate)."""

    duration: float = 2.0

    def evaluate(self, t):
        return t


EXAMPLES = [SelectController(name="pid"), SetGains.of({"kp": 4000.0, "kd": (10.0, 20.0, 30.0)}),
            RunTrajectory(trajectory=_Line(), description="line"), Jog(rates=(0.01, 0.0, -0.02)),
            Home(), Home(method="known_pose", confirmed=True, sliders=(0.02, 0.02, 0.02)), Park(),
            EStop(cause="operator"), Heartbeat(t=12.5)]


def test_every_command_kind_is_registered_once():
    """COMMANDS maps each kind to its class: every concrete command, each kind distinct."""
    def concrete(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from concrete(sub)

    classes = {c for c in concrete(Command) if c.__module__ == "server.control.link.commands"}
    assert set(COMMANDS.values()) == classes and len(COMMANDS) == 14
    assert all(cls.kind == kind for kind, cls in COMMANDS.items())


@pytest.mark.parametrize("command", EXAMPLES, ids=lambda c: c.kind)
def test_commands_pickle_small_and_equal(command):
    """Each command survives pickling unchanged and stays small."""
    data = pickle.dumps(command)
    assert pickle.loads(data) == command and len(data) < 600


@pytest.mark.parametrize(("make", "pattern"), [
    (lambda: SelectController(name=""), r"controller.name must be a non-empty string"),
    (lambda: SetGains.of({"kp": math.nan}), r"gains.kp must be a finite number"),
    (lambda: SetGains.of({"kp": (1.0, 2.0)}), r"gains.kp must be 3 finite numbers"),
    (lambda: SetGains.of({}), r"non-empty mapping"),
    (lambda: Jog(rates=(0.0, math.inf, 0.0)), r"jog.rates must be a finite number \[m/s, rad/s, rad/s\]"),
    (lambda: Home(method="known_pose"), r"needs confirmed=True"),
    (lambda: Home(method="index"), r"home.method must be 'hard_stop' or 'known_pose'"),
    (lambda: Home(sliders=(0.1, 0.1, 0.1)), r"only for method 'known_pose'"),
    (lambda: RunTrajectory(trajectory=object()), r"must have .duration"),
    (lambda: Heartbeat(t=math.nan), r"heartbeat.t must be a finite number \[s\]"),
])
def test_malformed_commands_are_refused_with_field_and_unit(make, pattern):
    """A malformed command raises CommandError naming the field and unit."""
    with pytest.raises(CommandError, match=pattern):
        make()


def test_check_revalidates_after_unpickling():
    """A command altered after construction (as unpickling could) is rejected by check()."""
    bad = Jog(rates=(0.0, 0.0, 0.0), id=5)
    object.__setattr__(bad, "rates", (math.nan, 0.0, 0.0))
    reply = check(pickle.loads(pickle.dumps(bad)))
    assert isinstance(reply, Reject) and reply.id == 5 and "jog.rates" in reply.reason
    assert isinstance(check("park"), Reject)


def test_channel_acks_or_rejects_each_command_with_its_id():
    """The loop drains without blocking; every command gets an Ack or a Reject with the reason, by id."""
    channel = CommandChannel()
    try:
        ids = [channel.send(Park()), channel.send(EStop()), channel.send(SelectController(name="nope"))]
        assert ids == [1, 2, 3]

        def handler(cmd):
            if isinstance(cmd, SelectController):
                return f"unknown controller {cmd.name!r}"
            if isinstance(cmd, Park):
                raise CommandError("park needs homed encoders")
            return None

        handled, deadline = 0, time.monotonic() + 10.0
        while handled < 3 and time.monotonic() < deadline:
            handled += channel.drain(handler)  # never blocks: an empty queue returns at once
            time.sleep(0.001)
        replies = {r.id: r for r in (channel.reply(timeout=5) for _ in range(3))}
        assert isinstance(replies[2], Ack) and replies[2].kind == "estop"
        assert isinstance(replies[1], Reject) and replies[1].reason == "park needs homed encoders"
        assert isinstance(replies[3], Reject) and "unknown controller 'nope'" in replies[3].reason
        assert channel.drain(handler) == 0
    finally:
        channel.close()


def test_send_keeps_given_ids_and_refuses_non_commands():
    """An id set by the caller is kept; a non-command is refused at send."""
    channel = CommandChannel()
    try:
        assert channel.send(dataclasses.replace(Park(), id=42)) == 42
        with pytest.raises(CommandError, match="not a command"):
            channel.send("park")  # type: ignore[arg-type]
    finally:
        channel.close()
