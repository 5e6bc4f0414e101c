"""Command protocol: validation that cannot crash, ids, e-stop never refused, answers, status and sample values."""

from __future__ import annotations

import dataclasses
import math
import pickle
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.control.link import commands
from server.control.link.commands import (
    COMMANDS,
    Ack,
    Command,
    CommandChannel,
    EStop,
    Heartbeat,
    Home,
    Jog,
    Park,
    Reject,
    RunTrajectory,
    SelectController,
    SetGains,
    StatusReply,
    check,
)
from server.control.link.options import LoopOptions
from server.control.link.sample import Sample
from server.control.link.shm import RECORD_DTYPE
from server.control.link.status import LoopStatus
from server.control.runtime.loop import ControlLoop
from server.control.safety.supervisor import SafetyState
from server.control.trajectories.sources import SliderGoal
from server.errors import CommandError
from server.io.homing import parked_sliders
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()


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
    assert set(COMMANDS.values()) == classes and len(COMMANDS) == 20
    assert all(cls.kind == kind for kind, cls in COMMANDS.items())


@pytest.mark.parametrize("command", EXAMPLES, ids=lambda c: c.kind)
def test_commands_pickle_small_and_equal(command):
    """Each command survives pickling unchanged and stays small."""
    data = pickle.dumps(command)
    assert pickle.loads(data) == command and len(data) < 600


@pytest.mark.parametrize(("make", "pattern"), [
    (lambda: SelectController(name=""), r"controller.name must be a non-empty string"),
    (lambda: SelectController(name=None), r"controller.name must be a non-empty string"),  # type: ignore[arg-type]
    (lambda: SetGains.of({"kp": True}), r"gains.kp must be 3 numbers \[gain unit\] .*got True"),
    (lambda: SetGains.of({"kp": 10 ** 400}), r"gains.kp must be a number .* within ±1e\+300, got an integer of"),
    (lambda: SetGains.of({"kp": (1.0, 2.0)}), r"gains.kp must be 3 numbers"),  # type: ignore[dict-item]
    (lambda: SetGains.of({}), r"non-empty mapping"),
    (lambda: Jog(rates=(0.0, math.inf, 0.0)), r"jog.rates must be a finite number \[m/s, rad/s, rad/s\]"),
    (lambda: Jog(rates=(10 ** 400, 0.0, 0.0)), r"jog.rates must be a finite number .* within ±1e\+300"),
    (lambda: Heartbeat(t=10 ** 400), r"heartbeat.t must be a finite number \[s\] within ±1e\+300"),
    (lambda: Home(method="known_pose"), r"needs confirmed=True"),
    (lambda: Home(method="index"), r"home.method must be one of 'hard_stop', 'known_pose'"),  # type: ignore[arg-type]
    (lambda: Home(method=np.array(["hard_stop", "known_pose"])), r"home.method must be one of"),  # type: ignore[arg-type]
    (lambda: Home(sliders=(0.1, 0.1, 0.1)), r"only for method 'known_pose'"),
    (lambda: RunTrajectory(trajectory=object()), r"must have .duration"),
    (lambda: Heartbeat(t=math.nan), r"heartbeat.t must be a finite number \[s\]"),
    (lambda: Park(id=1 << 70), r"park.id must be an integer"),
    (lambda: Park(id=True), r"park.id must be an integer"),
])
def test_malformed_commands_are_refused_with_field_and_unit(make, pattern):
    """A malformed command raises CommandError naming the field and unit."""
    with pytest.raises(CommandError, match=pattern):
        make()


def test_a_huge_value_is_never_echoed_whole():
    """A 1 MB name is refused with a short message (the answer never carries the value back)."""
    with pytest.raises(CommandError) as info:
        SelectController(name="x" * 1_000_000)
    assert len(str(info.value)) < 300


def test_gain_values_are_left_to_the_law_except_their_form():
    """SetGains takes NaN/inf (the running law refuses them with the gain's unit) but not bools or text."""
    assert SetGains.of({"kp": math.nan}).as_dict()["kp"][0] != 0.0
    assert SetGains.of({"kp": np.array([1.0, 2.0, 3.0])}).as_dict() == {"kp": (1.0, 2.0, 3.0)}
    with pytest.raises(CommandError, match=r"gains\.kp"):
        SetGains.of({"kp": "1.0"})


@pytest.mark.parametrize("cause", ["", None, "x" * 65, "é" * 200, 10 ** 5000, ["list"], b"bytes"],
                         ids=["empty", "none", "65-chars", "multibyte", "huge-int", "list", "bytes"])
def test_an_estop_is_never_refused_for_its_cause(cause):
    """Any cause becomes text of at most 96 UTF-8 bytes ("" and None: "operator"); the command validates."""
    stop = EStop(cause=cause)
    assert isinstance(stop.cause, str) and 0 < len(stop.cause.encode()) <= commands.ESTOP_CAUSE_BYTES
    assert stop.cause == "operator" or cause not in ("", None)
    assert check(stop) == stop


def test_an_estop_decoded_with_hostile_fields_still_passes_check():
    """An EStop whose fields skipped the constructor (cause None, id beyond int64) is carried out, id -1."""
    raw = object.__new__(EStop)
    object.__setattr__(raw, "cause", None)
    object.__setattr__(raw, "id", 1 << 80)
    checked = check(raw)
    assert isinstance(checked, EStop) and checked.cause == "operator" and checked.id == -1


def test_check_revalidates_after_unpickling():
    """A command altered after construction (as unpickling could) is rejected by check()."""
    bad = Jog(rates=(0.0, 0.0, 0.0), id=5)
    object.__setattr__(bad, "rates", (math.nan, 0.0, 0.0))
    reply = check(pickle.loads(pickle.dumps(bad)))
    assert isinstance(reply, Reject) and reply.id == 5 and "jog.rates" in reply.reason
    assert isinstance(check("park"), Reject)


def test_answers_are_cut_to_a_cap():
    """A rejection's reason and an Ack's message are cut to 2048 characters."""
    assert len(Reject(1, "jog", "x" * 100_000).reason) == 2048 and len(Ack(1, "jog", "y" * 5000).message) == 2048


def test_channel_acks_or_rejects_each_command_with_its_id():
    """The loop drains without blocking; every command gets an Ack or a Reject with the reason, by id."""
    channel = CommandChannel()
    try:
        ids = [channel.send(Park()), channel.send(EStop()), channel.send(SelectController(name="nope")),
               channel.send(Heartbeat(t=1.0))]
        assert ids == [1, 2, 3, 4]

        def handler(cmd):
            if isinstance(cmd, SelectController):
                return f"unknown controller {cmd.name!r}"
            if isinstance(cmd, Park):
                raise CommandError("park needs homed encoders")
            if isinstance(cmd, Heartbeat):
                raise ZeroDivisionError("a handler bug")
            return None

        handled, deadline = 0, time.monotonic() + 10.0
        while handled < 4 and time.monotonic() < deadline:
            handled += channel.drain(handler)  # never blocks: an empty queue returns at once
            time.sleep(0.001)
        replies = {r.id: r for r in (channel.reply(timeout=5) for _ in range(4))}
        assert isinstance(replies[2], Ack) and replies[2].kind == "estop"
        assert isinstance(replies[1], Reject) and replies[1].reason == "park needs homed encoders"
        assert isinstance(replies[3], Reject) and "unknown controller 'nope'" in replies[3].reason
        assert isinstance(replies[4], Reject) and "internal error: ZeroDivisionError" in replies[4].reason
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


# -- hostile fields through the loop ------------------------------------------------------------

HOSTILE = [None, "", 10 ** 400, -(10 ** 400), math.nan, math.inf, -1, True, [1, 2, 3], (1.0, 2.0), "x" * 1_000_000,
           ((1, (2, (3,))),), {"a": 1}, b"\x00" * 10, object(), np.array([1.0, 2.0, 3.0]), (math.nan,) * 3,
           ("kp", (1.0, 2.0, 3.0)), (("kp", "x"),), ((10 ** 400, (1, 2, 3)),), 1 << 63]


def _loop() -> ControlLoop:
    loop = ControlLoop(ROBOT, SimHardware(ROBOT.params, seed=3, start=parked_sliders(ROBOT.params)),
                       LoopOptions(heartbeat_timeout=math.inf, test_hooks=True))
    loop.start()
    loop.run_for(5)
    return loop


LOOP = _loop()


def _valid(cls: type[Command]) -> Command:
    """A well-formed command of each type (RunTrajectory in-process)."""
    return {SelectController: lambda: SelectController(name="pid"), SetGains: lambda: SetGains.of({"kp": 1000.0}),
            RunTrajectory: lambda: RunTrajectory(trajectory=_Line()), Jog: lambda: Jog(rates=(0.0, 0.0, 0.0)),
            Heartbeat: lambda: Heartbeat(t=1.0),
            commands.InjectFault: lambda: commands.InjectFault(fault="none"),
            commands.StartStream: lambda: commands.StartStream(neutral=(0.45, 0.0, 0.0)),
            commands.StreamPose: lambda: commands.StreamPose(t=1.0, pose=(0.45, 0.0, 0.0)),
            commands.SetDisturbance: lambda: commands.SetDisturbance(forces=(0.0, 0.0, 0.0)),
            commands.StartAssist: lambda: commands.StartAssist(centre=(0.45, 0.0, 0.0), roll_range_rad=(-0.1, 0.1),
                                                               pitch_range_rad=(-0.1, 0.1))}.get(cls, cls)()


def _forged(cls: type[Command], field: str, value: object) -> Command:
    """What a decoder that skips the constructor could hand over: a valid command with one field replaced."""
    base = _valid(cls)
    cmd = object.__new__(cls)
    for f in dataclasses.fields(cls):
        object.__setattr__(cmd, f.name, getattr(base, f.name))
    object.__setattr__(cmd, field, value)
    return cmd


FIELDS = [(cls, f.name) for cls in COMMANDS.values() for f in dataclasses.fields(cls)]


def _back_to_ready(loop: ControlLoop) -> None:
    """Wherever a command left the loop, bring it back to ready (holding where it is)."""
    for _ in range(4):
        state = loop.supervisor.state
        if state is SafetyState.READY:
            return
        if state in (SafetyState.RUNNING, SafetyState.PARKING):
            loop.submit(commands.Stop()) if state is SafetyState.RUNNING else loop.run_for(1)
        elif state in (SafetyState.FAULT, SafetyState.ESTOP):
            loop.submit(commands.InjectFault(fault="none"))
            loop.submit(commands.Reset())
        elif state is SafetyState.HOMING:
            loop.submit(EStop())
        elif state is SafetyState.IDLE:
            loop.submit(Home(method="known_pose", confirmed=True, sliders=tuple(loop.hw.positions)))
            loop.submit(commands.Enable())
        loop.run_for(1)


def _answer_hostile(loop: ControlLoop, cls: type[Command], field: str, value: object) -> object:
    cmd = _forged(cls, field, value)
    checked = check(cmd)
    if isinstance(checked, Reject):
        assert field in checked.reason or cls is RunTrajectory, checked.reason
        assert len(checked.reason) < 600
    reply = loop.submit(cmd)
    assert isinstance(reply, (Ack, Reject, StatusReply)), reply
    if isinstance(reply, Reject):
        assert isinstance(reply.reason, str) and isinstance(reply.id, int) and -(1 << 63) <= reply.id < 1 << 63
    loop.run_for(1)
    return reply


@pytest.mark.parametrize("start", ["idle", "ready"])
def test_no_field_value_of_any_command_can_raise_out_of_the_loop(start):
    """Every command type with each field set to each hostile value, in idle and in ready: check() and
    ControlLoop.submit answer (an Ack, a StatusReply or a Reject naming the field), never raise."""
    loop = _loop()
    for cls, field in FIELDS:
        for value in HOSTILE:
            if start == "ready":
                _back_to_ready(loop)
            _answer_hostile(loop, cls, field, value)
    assert isinstance(loop.submit(commands.StatusQuery()), StatusReply)


VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20) | st.binary(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.tuples(inner, inner) | st.tuples(inner, inner, inner),
    max_leaves=8)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.sampled_from(FIELDS), VALUES)
def test_generated_field_values_never_raise_out_of_the_loop(target, value):
    """Generated values of any type and nesting in any field of any command: always an answer, never an exception."""
    reply = _answer_hostile(LOOP, *target, value)
    assert isinstance(reply, (Ack, Reject, StatusReply))
    if LOOP.supervisor.state in (SafetyState.ESTOP, SafetyState.FAULT):
        LOOP.submit(commands.InjectFault(fault="none"))
        LOOP.submit(commands.Reset())


def test_a_handler_bug_is_answered_and_logged_not_raised(monkeypatch, caplog):
    """An exception no handler foresaw becomes "internal error in <handler>: <type>: <message>"."""
    from server.control.runtime import handlers

    def broken(loop, cmd):
        raise KeyError("boom")

    loop = _loop()
    monkeypatch.setattr(handlers, "HANDLERS", {**handlers.HANDLERS, commands.Park: broken})
    with caplog.at_level("ERROR", logger="prs3.loop"):
        reply = loop.submit(Park())
    assert isinstance(reply, Reject) and reply.reason == "internal error in broken: KeyError: \"'boom'\""
    assert any(r.exc_info for r in caplog.records)


def test_only_heartbeats_count_as_signs_of_life():
    """A status query or any other command does not keep the loop from parking; a Heartbeat does."""
    loop = _loop()
    loop.run_for(10)
    before = loop._last_beat_t
    loop.submit(commands.StatusQuery())
    loop.submit(SelectController(name="nope"))
    assert loop._last_beat_t == before
    loop.submit(Heartbeat(t=1.0))
    assert loop._last_beat_t == loop.t


def test_a_jog_beyond_max_speed_says_which_rates_were_limited():
    """jog(1e6 m/s): accepted, and the Ack names the limited axis and max_speed."""
    loop = _loop()
    assert loop.submit(Home(method="known_pose", confirmed=True)).accepted
    assert loop.submit(commands.Enable()).accepted
    assert loop.submit(RunTrajectory(trajectory=SliderGoal(tuple(ROBOT.home.sliders), 0.5, 0.1, 0.5))).accepted
    loop.run_for(3000)
    assert loop.supervisor.state is SafetyState.READY, loop.supervisor.cause
    reply = loop.submit(Jog(rates=(1e6, 0.0, 0.0)))
    assert isinstance(reply, Ack) and "limited to max_speed" in reply.message and "heave 1e+06 m/s to 0.02 m/s" \
        in reply.message and "roll" not in reply.message
    assert loop.submit(Jog(rates=(0.001, 0.0, 0.0))).message == ""


# -- typed status and sample ---------------------------------------------------------------------

def test_status_is_a_typed_value_that_round_trips_through_json():
    """ControlLoop.status() is a LoopStatus; to_json/from_json give it back equal; the reply carries it."""
    loop = _loop()
    status = loop.status()
    assert isinstance(status, LoopStatus) and status.state is SafetyState.IDLE and status.period == pytest.approx(1e-3)
    assert LoopStatus.from_json(status.to_json()) == status
    assert status.to_dict()["state"] == "idle" and status.timing.cycles == 5
    assert set(status.timing.stages) >= {"read", "control", "total"} and "jitter_p99_us" in status.timing.flat()
    reply = loop.submit(commands.StatusQuery(id=9))
    assert isinstance(reply, StatusReply) and reply.id == 9 and reply.accepted and reply.status.controller


def test_sample_decodes_every_record_field_and_the_flags():
    """Sample.from_record: each field typed (3-vectors as tuples, state as SafetyState), flags decoded."""
    rec = np.zeros(1, RECORD_DTYPE)[0]
    rec["index"], rec["t"], rec["state"], rec["flags"] = 7, 0.25, SafetyState.RUNNING.code, 0b1000_0101
    rec["volts"] = (1.0, -2.0, 3.0)
    sample = Sample.from_record(rec)
    assert sample.index == 7 and sample.t == 0.25 and sample.state is SafetyState.RUNNING
    assert sample.volts == (1.0, -2.0, 3.0) and isinstance(sample.volts, tuple)
    assert sample.saturated == (True, False, True) and sample.late_cycle and sample.flags == 0b1000_0101
    assert {f.name for f in dataclasses.fields(Sample)} >= set(RECORD_DTYPE.names)
