"""Wire format of the command socket: round trips, caps, and a decoder that only ever raises WireError."""

from __future__ import annotations

import dataclasses
import math
import pickle
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.control.link import commands
from server.control.link.wire import (
    COMMAND_CODEC,
    HEADER,
    MAX_COMMAND_FRAME,
    MAX_REASON,
    REPLY_CODEC,
    Codec,
    frame_length,
)
from server.control.trajectories.sources import SliderGoal
from server.errors import CommandError, WireError

C_TYPES = (commands.Command,)
R_TYPES = (commands.Ack, commands.Reject, commands.StatusReply)

SETTINGS = settings(derandomize=True, max_examples=300, deadline=None)

EXAMPLES = [
    commands.SelectController(name="paden-panja", id=1),
    commands.SetGains.of({"kp": 4000.0, "kd": (10.0, 20.0, 30.0)}, id=2),
    commands.RunTrajectory(plan="prs3_plan_0123456789abcdef", description="sine", id=3),
    commands.RunTrajectory(goal=SliderGoal((0.1, 0.2, 0.3), 0.5, 0.1, 0.5), description="slider move", id=4),
    commands.Jog(rates=(0.01, 0.0, -0.02), id=5),
    commands.Home(id=6),
    commands.Home(method="known_pose", confirmed=True, sliders=(0.02, 0.02, 0.02), id=7),
    commands.Park(id=8), commands.Enable(id=9), commands.Disable(id=10), commands.Stop(id=11),
    commands.EStop(cause="operator", id=12),
    commands.Reset(id=13), commands.Heartbeat(t=12.5, id=14), commands.StatusQuery(id=15),
    commands.InjectFault(fault="encoder_jump", counts=-300, channel=2, id=16),
    commands.RunTrajectory(plan="prs3_plan_0123456789abcdef", force_limit_n=80.0, id=17),
    commands.StartStream(neutral=(0.45, 0.01, -0.02), timeout_s=0.3, fade_s=1.5, bandwidth_hz=5.0, max_speed_mps=0.1,
                         id=18),
    commands.StreamPose(t=3.25, pose=(0.46, 0.02, 0.0), id=19), commands.StopStream(to_neutral=False, id=20),
    commands.SetDisturbance(forces=(50.0, 0.0, -20.0), id=21),
    commands.StartAssist(centre=(0.45, 0.0, 0.01), roll_range_rad=(-0.1, 0.1), pitch_range_rad=(-0.2, 0.15),
                         inertia_kgm2=(0.4, 0.6), damping_nms_per_rad=(15.0, 25.0), stiffness_nm_per_rad=(0.0, 5.0),
                         deadband_nm=(3.0, 3.5), max_rate_radps=0.3, max_accel_radps2=3.0, force_limit_n=120.0,
                         duration_s=60.0, id=22),
    commands.StartAssist(centre=(0.45, 0.0, 0.0), roll_range_rad=(0.0, 0.0), pitch_range_rad=(-0.1, 0.1), id=23),
    commands.StopAssist(to_centre=False, id=24),
]
FRAMES = [COMMAND_CODEC.encode(c) for c in EXAMPLES]


def payload(frame: bytes) -> bytes:
    """A frame without its 4-byte length prefix (what ``decode`` takes)."""
    return frame[4:]


def test_examples_cover_every_command():
    """The round-trip examples include every command class the socket carries."""
    assert {type(c) for c in EXAMPLES} == set(commands.COMMANDS.values()) == set(COMMAND_CODEC.classes)


@pytest.mark.parametrize("command", EXAMPLES, ids=lambda c: type(c).__name__)
def test_every_command_round_trips(command):
    """Encoding then decoding gives an equal command, and the length prefix says the frame's size."""
    frame = COMMAND_CODEC.encode(command)
    assert frame_length(frame[:4], MAX_COMMAND_FRAME) == len(frame) - 4
    assert COMMAND_CODEC.decode(payload(frame)) == command


@SETTINGS
@given(st.lists(st.floats(-1e300, 1e300), min_size=3, max_size=3), st.integers(-(1 << 63), (1 << 63) - 1),
       st.floats(-1e300, 1e300))
def test_numbers_round_trip_exactly(rates, ident, t):
    """Any float a command accepts and any 64-bit id cross the wire bit for bit."""
    jog = commands.Jog(rates=tuple(rates), id=ident)
    beat = commands.Heartbeat(t=t, id=ident)
    assert COMMAND_CODEC.decode(payload(COMMAND_CODEC.encode(jog))) == jog
    assert COMMAND_CODEC.decode(payload(COMMAND_CODEC.encode(beat))) == beat


def test_replies_round_trip_and_reasons_are_cut_with_a_marker():
    """Ack and Reject round trip; a long reason arrives cut to MAX_REASON bytes and says so."""
    for reply in (commands.Ack(3, "enable"), commands.Ack(4, "controller", "switched bumplessly"),
                  commands.Reject(5, "jog", "state idle")):
        assert REPLY_CODEC.decode(payload(REPLY_CODEC.encode(reply))) == reply
    long = REPLY_CODEC.decode(payload(REPLY_CODEC.encode(commands.Reject(6, "gains", "é" * 1500))))
    assert len(long.reason.encode()) <= MAX_REASON and "cut to" in long.reason and long.reason.startswith("é")


@SETTINGS
@given(st.binary(max_size=600))
def test_random_bytes_decode_to_a_command_or_a_wire_error(data):
    """Arbitrary payloads decode to a command / a reply or raise WireError, never anything else."""
    for codec, kinds in ((COMMAND_CODEC, C_TYPES), (REPLY_CODEC, R_TYPES)):
        try:
            decoded = codec.decode(data)
        except WireError:
            continue
        assert isinstance(decoded, kinds), decoded


@SETTINGS
@given(st.sampled_from(FRAMES), st.data())
def test_truncated_or_garbled_frames_never_raise_anything_else(frame, data):
    """A valid frame cut short always fails with WireError; one with bytes changed fails with it or decodes."""
    body = payload(frame)
    cut = data.draw(st.integers(0, len(body) - 1))
    with pytest.raises(WireError):
        COMMAND_CODEC.decode(body[:cut])
    garbled = bytearray(body)
    for _ in range(data.draw(st.integers(1, 4))):
        garbled[data.draw(st.integers(0, len(body) - 1))] = data.draw(st.integers(0, 255))
    try:
        decoded = COMMAND_CODEC.decode(bytes(garbled))
    except WireError:
        return
    assert isinstance(decoded, commands.Command)


@SETTINGS
@given(st.integers(0, (1 << 32) - 1))
def test_frame_lengths_outside_the_cap_are_refused(n):
    """frame_length accepts exactly 2 <= L <= cap, so no buffer beyond the cap is ever asked for."""
    header = struct.pack("<I", n)
    if 2 <= n <= MAX_COMMAND_FRAME:
        assert frame_length(header, MAX_COMMAND_FRAME) == n
    else:
        with pytest.raises(WireError, match="outside"):
            frame_length(header, MAX_COMMAND_FRAME)


def test_a_pickle_is_not_a_frame():
    """A pickled command (the old protocol) decodes to no command: WireError."""
    blob = pickle.dumps(commands.Enable(id=1))
    with pytest.raises(WireError):
        COMMAND_CODEC.decode(blob[4:])


def test_decoding_runs_the_constructor_and_keeps_the_id():
    """A frame with a NaN jog rate is rejected by Jog's own validation; the error carries id and kind."""
    body = struct.pack("<Hq3d", COMMAND_CODEC.code(commands.Jog), 77, math.nan, 0.0, 0.0)
    with pytest.raises(WireError, match=r"jog\.rates") as err:
        COMMAND_CODEC.decode(body)
    assert (err.value.id, err.value.kind) == (77, "jog")


def test_literals_strings_and_flags_are_checked_while_decoding():
    """A bad Literal, invalid UTF-8, a bool byte of 2 and trailing bytes each name their problem."""
    code = COMMAND_CODEC.code(commands.Home)

    def home(method: bytes, tail: bytes) -> bytes:
        return struct.pack("<HqH", code, 9, len(method)) + method + tail

    with pytest.raises(WireError, match=r"home\.method must be one of"):
        COMMAND_CODEC.decode(home(b"teleport", b"\x00\x00"))
    with pytest.raises(WireError, match="not valid UTF-8"):
        COMMAND_CODEC.decode(home(b"\xff\xfe", b"\x00\x00"))
    with pytest.raises(WireError, match=r"home\.confirmed must be 0 or 1"):
        COMMAND_CODEC.decode(home(b"hard_stop", b"\x00\x02"))
    with pytest.raises(WireError, match="trailing"):
        COMMAND_CODEC.decode(home(b"hard_stop", b"\x00\x00\x00"))
    many = struct.pack("<HqB", COMMAND_CODEC.code(commands.SetGains), 1, 200)
    with pytest.raises(WireError, match="cap of 16"):
        COMMAND_CODEC.decode(many)


def test_unknown_kind_codes_are_refused():
    """A kind code of no command (or a reply's code sent as a command) is a WireError."""
    reply_code = REPLY_CODEC.code(commands.Ack)
    with pytest.raises(WireError, match="unknown kind code"):
        COMMAND_CODEC.decode(struct.pack("<Hq", reply_code, 1) + b"\x00\x00")


def test_in_process_trajectory_objects_cannot_cross_the_socket():
    """A RunTrajectory carrying a Python object is refused on encoding with the way to send a plan."""
    with pytest.raises(WireError, match=r"not planned.*LoopClient\.run_trajectory"):
        COMMAND_CODEC.encode(commands.RunTrajectory(trajectory=SliderGoal((0.1, 0.1, 0.1))))


@dataclasses.dataclass(frozen=True)
class _Probe:
    """A dataclass for the generic codec: every field type the wire knows."""

    n: int
    x: float
    flag: bool
    text: str
    vec: tuple[float, float, float]
    maybe: tuple[float, float, float] | None
    pairs: tuple[tuple[str, tuple[float, float, float]], ...]


@dataclasses.dataclass(frozen=True)
class _ProbeV2(_Probe):
    """_Probe with one field more (a command that grew a field)."""

    extra: int = 0


PROBE = _Probe(1, 2.5, True, "ü", (1.0, 2.0, 3.0), None, (("kp", (1.0, 1.0, 1.0)),))


def test_the_codec_follows_the_dataclass_fields():
    """Any dataclass of supported fields round trips; one more field changes the kind code."""
    codec = Codec([_Probe, _ProbeV2], max_frame=512, max_string=32)
    assert codec.decode(payload(codec.encode(PROBE))) == PROBE
    v2 = _ProbeV2(**dataclasses.asdict(PROBE), extra=5)
    assert dataclasses.replace(codec.decode(payload(codec.encode(v2))), maybe=None) == v2
    assert codec.code(_Probe) != codec.code(_ProbeV2)


def test_encoding_refuses_what_does_not_fit_with_the_field_named():
    """10**400, a float beyond range, an over-long string and an over-long frame are refused by name."""
    codec = Codec([_Probe], max_frame=64, max_string=8)
    with pytest.raises(WireError, match=r"\.n = 401-digit integer is outside the 64-bit range"):
        codec.encode(dataclasses.replace(PROBE, n=10**400))
    with pytest.raises(WireError, match=r"\.x = .*beyond the float range"):
        codec.encode(dataclasses.replace(PROBE, x=10**400))
    with pytest.raises(WireError, match=r"\.text is 9 bytes of UTF-8, more than the cap of 8"):
        codec.encode(dataclasses.replace(PROBE, text="123456789"))
    with pytest.raises(WireError, match="exceeds the cap of 64 bytes"):
        codec.encode(dataclasses.replace(PROBE, maybe=(1.0, 2.0, 3.0), pairs=(("kp", (1.0, 1.0, 1.0)),) * 3))


def test_wire_error_is_a_command_error():
    """WireError is in the prs3 tree and a ValueError (callers catching CommandError see it)."""
    assert issubclass(WireError, CommandError) and issubclass(WireError, ValueError)
    assert HEADER.size == 6
