"""Telemetry: the CSV form, synthetic drives, driving segments and the UDP receiver."""

from __future__ import annotations

import json
import math
import socket
import struct

import numpy as np
import pytest

from server.errors import ConfigError, ScriptError
from server.scripts.telemetry import (
    CSV_HEADER,
    SYNTHETIC_KINDS,
    Telemetry,
    TelemetryError,
    TelemetrySample,
    driving_segments_to_telemetry,
    read_telemetry_csv,
    synthetic_drive,
    write_telemetry_csv,
)
from server.scripts.udp import TelemetryReceiver, decode, encode_binary, encode_json

HEADER = ",".join(CSV_HEADER)


def _csv(tmp_path, body, header=HEADER):
    path = tmp_path / "log.csv"
    path.write_text(header + "\n" + body)
    return path


def test_csv_round_trip(tmp_path):
    """write then read gives the same log (rates converted to deg/s and back)."""
    log = synthetic_drive("lane_change", 6.0, 4)
    back = read_telemetry_csv(write_telemetry_csv(tmp_path / "x.csv", log))
    np.testing.assert_allclose(back.t, log.t, atol=1e-9)
    np.testing.assert_allclose(back.accel, log.accel, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(back.rate, log.rate, rtol=1e-8, atol=1e-9)
    assert (tmp_path / "x.csv").read_text().splitlines()[0] == HEADER


def test_csv_reads_units(tmp_path):
    """Values come back in SI: rates from deg/s to rad/s."""
    log = read_telemetry_csv(_csv(tmp_path, "0,1,2,3,90,-45\n0.5,0,0,0,0,0\n"))
    np.testing.assert_allclose(log.accel[0], [1, 2, 3])
    np.testing.assert_allclose(log.rate[0], [math.pi / 2, -math.pi / 4])
    assert log.duration == 0.5


@pytest.mark.parametrize(("body", "line", "column", "words"), [
    ("0,0,0,0,0,0\n0.1,0,abc,0,0,0\n", 3, "accel_y_mps2", "m/s²"),
    ("0,0,0,0,0,0\n0.1,0,0,0,0,nan\n", 3, "pitch_rate_dps", "deg/s"),
    ("0,0,0,0,0,0\n0.2,0,0,0,0,0\n0.2,0,0,0,0,0\n", 4, "time_s", "strictly increasing"),
    ("0,0,0,0,0,0\n0.1,0,0,0,0\n", 3, "", "5 values"),
])
def test_csv_errors_name_line_and_column(tmp_path, body, line, column, words):
    """A bad value names its line (header = 1), column and unit."""
    with pytest.raises(TelemetryError) as info:
        read_telemetry_csv(_csv(tmp_path, body))
    err = info.value
    assert err.line == line and err.column == column
    assert f"line {line}" in str(err) and words in str(err) and (column in str(err))
    assert isinstance(err, ScriptError)


def test_csv_header_must_match(tmp_path):
    """A wrong header is refused on line 1, naming the expected header."""
    with pytest.raises(TelemetryError, match="line 1") as info:
        read_telemetry_csv(_csv(tmp_path, "0,0,0,0,0,0\n", header="t,ax,ay,az,p,q"))
    assert HEADER in str(info.value)


@pytest.mark.parametrize("kind", SYNTHETIC_KINDS)
def test_synthetic_drives_are_deterministic(kind):
    """Same arguments, same log; the kind's duration and sampling as asked; it starts and ends near rest."""
    a, b = synthetic_drive(kind, 8.0, 7), synthetic_drive(kind, 8.0, 7)
    np.testing.assert_array_equal(a.accel, b.accel)
    np.testing.assert_array_equal(a.rate, b.rate)
    assert a.duration == pytest.approx(8.0) and len(a) == 801
    assert np.all(np.abs(a.accel[0]) < 0.2) and np.all(np.abs(a.accel[-1]) < 0.2)
    other = synthetic_drive(kind, 8.0, 8)
    assert not np.array_equal(a.accel, other.accel)


def test_synthetic_signs():
    """launch_braking: a_x > 0 then < 0, the body dives (pitch rate > 0) at braking; cornering right: a_y < 0."""
    log = synthetic_drive("launch_braking", 20.0, 0, noise_mps2=0.0)
    assert log.accel[:, 0].max() == pytest.approx(3.0) and log.accel[:, 0].min() == pytest.approx(-5.0)
    assert np.argmax(log.accel[:, 0]) < np.argmin(log.accel[:, 0])
    braking_onset = (log.t > 11.9) & (log.t < 12.6)
    assert np.all(log.rate[braking_onset, 1] >= 0) and log.rate[braking_onset, 1].max() > 0
    right = synthetic_drive("cornering", 10.0, 0, direction="right", lateral_mps2=3.0, noise_mps2=0.0)
    assert right.accel[:, 1].min() == pytest.approx(-3.0) and right.accel[:, 1].max() <= 1e-12


def test_synthetic_errors_name_the_key():
    """An unknown kind, key or an out-of-range value is refused with the key, unit and bounds."""
    with pytest.raises(TelemetryError, match="unknown synthetic drive"):
        synthetic_drive("drifting", 5.0)
    with pytest.raises(TelemetryError, match=r"segments\[1\]\.brake_mps2 = 50 m/s² .*\[0\.1, 12\] m/s²") as info:
        synthetic_drive("launch_braking", 5.0, where="segments[1]", brake_mps2=50)
    assert info.value.key == "segments[1].brake_mps2"
    with pytest.raises(TelemetryError, match="unknown key"):
        synthetic_drive("bumpy_road", 5.0, lateral_mps2=1.0)


def test_driving_segments(tmp_path):
    """Segments follow each other (times from 0, strictly increasing) with their spans; keys count from 1."""
    write_telemetry_csv(tmp_path / "a.csv", synthetic_drive("cornering", 4.0, 1))
    segs = [{"type": "synthetic", "kind": "launch_braking", "duration_s": 5.0},
            {"type": "telemetry", "file": "a.csv"}]
    log = driving_segments_to_telemetry(segs, tmp_path)
    assert log.t[0] == 0.0 and np.all(np.diff(log.t) > 0)
    assert len(log) == 501 + 401 and [s.label for s in log.spans] == ["1: launch_braking", "2: a.csv"]
    assert log.spans[1].t0_s == pytest.approx(5.01) and log.spans[1].t1_s == pytest.approx(9.01)
    with pytest.raises(TelemetryError) as info:
        driving_segments_to_telemetry([segs[0], {"type": "synthetic", "kind": "x"}], tmp_path)
    assert info.value.key == "segments[2].kind"
    with pytest.raises(TelemetryError, match=r"segments\[1\]\.type"):
        driving_segments_to_telemetry([{"type": "sine"}], tmp_path)


def test_telemetry_validation():
    """Time must increase; arrays must match."""
    with pytest.raises(TelemetryError, match="strictly increasing"):
        Telemetry([0.0, 0.0], np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(TelemetryError, match=r"\(2, 3\)"):
        Telemetry([0.0, 1.0], np.zeros((2, 2)), np.zeros((2, 2)))


# -- UDP ----------------------------------------------------------------------------------------
def test_udp_round_trip_json_and_binary():
    """JSON and <6d datagrams sent to 127.0.0.1 come back as the same samples, in order."""
    s1 = TelemetrySample.of(1.25, (-3.0, 0.5, 0.1), (math.radians(2.0), math.radians(-1.0)))
    s2 = TelemetrySample.of(1.26, (-2.5, 0.25, 0.0), (0.01, 0.02))
    with TelemetryReceiver(0) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        assert rx.port > 0
        tx.sendto(encode_json(s1), ("127.0.0.1", rx.port))
        tx.sendto(encode_binary(s2), ("127.0.0.1", rx.port))
        got = _poll_until(rx, 2)
    assert [g.t for g in got] == [1.25, 1.26]
    np.testing.assert_allclose(got[0].accel, s1.accel)
    np.testing.assert_allclose(got[0].rate, s1.rate)
    np.testing.assert_allclose(got[1].rate, s2.rate)
    assert rx.received == 2 and rx.malformed == 0


def _poll_until(rx, n, tries=200):
    import time

    out = []
    for _ in range(tries):
        out += rx.poll()
        if len(out) >= n:
            break
        time.sleep(0.005)
    return out


def test_udp_malformed_datagrams_are_counted_not_raised():
    """Garbage, a missing key, a non-finite value: poll returns the good samples and counts the others."""
    good = dict(zip(CSV_HEADER, [0.0, 1, 2, 3, 4, 5], strict=True))
    bad = [b"\xff\x00garbage", json.dumps({"time_s": 1.0}).encode(), json.dumps({**good, "accel_x_mps2": "x"}).encode(),
           struct.pack("<6d", 0, math.inf, 0, 0, 0, 0), json.dumps({**good, "extra": 1}).encode(), b"[1, 2]",
           json.dumps({**good, "time_s": 10**400}).encode()]
    with TelemetryReceiver(0, "localhost") as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for d in bad:
            tx.sendto(d, ("127.0.0.1", rx.port))
        tx.sendto(json.dumps(good).encode(), ("127.0.0.1", rx.port))
        got = _poll_until(rx, 1)
        for _ in range(20):
            if rx.malformed == len(bad):
                break
            got += _poll_until(rx, 0, tries=1)
    assert len(got) == 1 and rx.malformed == len(bad)
    assert rx.last_error
    rx.close()
    assert rx.poll() == []  # closed: still no exception


def test_udp_refuses_a_non_loopback_host():
    """Only loopback addresses may be bound."""
    with pytest.raises(ConfigError, match="loopback"):
        TelemetryReceiver(0, "0.0.0.0")


def test_decode_names_the_problem():
    """decode says which key is missing."""
    with pytest.raises(ConfigError, match="pitch_rate_dps"):
        decode(json.dumps({k: 0 for k in CSV_HEADER[:-1]}).encode())


def test_every_binary_datagram_decodes_even_when_it_starts_like_json():
    """A 48-byte datagram is the binary form whatever its first byte: 1 in 25 samples of a drive
    at 100 Hz start with the byte of "{" (0x7b), which a first-byte test once refused as bad JSON."""
    rng = np.random.default_rng(12)
    starts_like_json = 0
    for k in range(2000):
        s = TelemetrySample.of(k * 0.01, rng.normal(0.0, 3.0, 3), rng.normal(0.0, 0.2, 2))
        data = encode_binary(s)
        starts_like_json += data[:1] == b"{"
        back = decode(data)
        assert back.t == s.t and np.array_equal(back.accel, s.accel) and np.allclose(back.rate, s.rate, rtol=1e-15)
    assert starts_like_json > 0  # the case is exercised
