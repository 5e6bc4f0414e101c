"""Vehicle telemetry: the input of the driving cue (logged CSV, synthetic drives, script segments).

Frame (README, Conventions): the occupant faces +x (towards rail 1), left is +y, up is +z.
A telemetry log holds, at times ``t`` [s], the vehicle's acceleration in that frame *without*
gravity ``accel`` (a_x, a_y, a_z) [m/s²] (braking: a_x < 0; a left turn: a_y > 0) and its
body's roll and pitch rates ``rate`` [rad/s] (roll > 0: left side up; pitch > 0: front down).

The CSV form has exactly the header :data:`CSV_HEADER`
(``time_s,accel_x_mps2,accel_y_mps2,accel_z_mps2,roll_rate_dps,pitch_rate_dps``), one sample a
line, times strictly increasing; rates in degrees per second. Errors name the file, the line,
the column and its unit (:class:`TelemetryError`).

:func:`synthetic_drive` makes deterministic example drives (``launch_braking``,
``lane_change``, ``cornering``, ``bumpy_road``; the seed draws the sensor noise and the road);
:func:`driving_segments_to_telemetry` turns a driving script's segments (``telemetry`` files
and ``synthetic`` drives) into one log.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.errors import ScriptError

__all__ = ["CSV_HEADER", "SYNTHETIC_KINDS", "Telemetry", "TelemetryError", "TelemetrySample", "TelemetrySpan",
           "driving_segments_to_telemetry", "read_telemetry_csv", "synthetic_drive", "write_telemetry_csv"]

Array = npt.NDArray[np.float64]

CSV_HEADER: tuple[str, ...] = ("time_s", "accel_x_mps2", "accel_y_mps2", "accel_z_mps2", "roll_rate_dps",
                               "pitch_rate_dps")
"""Columns of a telemetry CSV, in order (also the keys of a JSON datagram, :mod:`server.scripts.udp`)."""
_UNITS = ("s", "m/s²", "m/s²", "m/s²", "deg/s", "deg/s")
SYNTHETIC_KINDS: tuple[str, ...] = ("bumpy_road", "cornering", "lane_change", "launch_braking")
"""Kinds of :func:`synthetic_drive`."""


class TelemetryError(ScriptError):
    """A telemetry log or segment is malformed; ``line`` (1-based, CSV) and ``column`` locate it."""

    def __init__(self, message: str, *, line: int | None = None, key: str = "", column: str = "") -> None:
        super().__init__(message, line=line, key=key or column)
        self.column = column


@dataclass(frozen=True, slots=True)
class TelemetrySample:
    """One telemetry sample: time ``t`` [s], ``accel`` (3,) [m/s²] without gravity, ``rate`` (2,) roll/pitch [rad/s]."""

    t: float
    accel: Array
    rate: Array

    @classmethod
    def of(cls, t: float, accel: npt.ArrayLike, rate: npt.ArrayLike = (0.0, 0.0)) -> TelemetrySample:
        """A sample from plain numbers (SI units)."""
        a = np.array(accel, dtype=np.float64).reshape(3)
        r = np.array(rate, dtype=np.float64).reshape(2)
        a.setflags(write=False)
        r.setflags(write=False)
        return cls(float(t), a, r)

    def to_dict(self) -> dict[str, float]:
        """The CSV's keys and units (``time_s``, ``accel_*_mps2``, ``*_rate_dps``)."""
        values = (self.t, *self.accel.tolist(), *np.degrees(self.rate).tolist())
        return dict(zip(CSV_HEADER, (float(v) for v in values), strict=True))


@dataclass(frozen=True, slots=True)
class TelemetrySpan:
    """A labelled stretch of a log (a script segment): ``label``, ``t0_s``, ``t1_s`` [s]."""

    label: str
    t0_s: float
    t1_s: float


@dataclass(frozen=True)
class Telemetry:
    """A telemetry log: ``t`` (N,) [s] strictly increasing, ``accel`` (N, 3) [m/s²], ``rate`` (N, 2) [rad/s].

    ``spans`` name the script segments it was made of (:func:`driving_segments_to_telemetry`).
    Arrays are copied and read-only.
    """

    t: Array
    accel: Array
    rate: Array
    spans: tuple[TelemetrySpan, ...] = ()

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        n = t.shape[0]
        accel = np.array(self.accel, dtype=np.float64)
        rate = np.array(self.rate, dtype=np.float64)
        if n < 2:
            raise TelemetryError(f"a telemetry log needs at least 2 samples, got {n}")
        if accel.shape != (n, 3) or rate.shape != (n, 2):
            raise TelemetryError(f"telemetry: accel must be ({n}, 3) [m/s²] and rate ({n}, 2) [rad/s], got "
                                 f"{accel.shape} and {rate.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(accel)) and np.all(np.isfinite(rate))):
            raise TelemetryError("telemetry: t [s], accel [m/s²] and rate [rad/s] must be finite")
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0)) + 1
            raise TelemetryError(f"telemetry: time_s must be strictly increasing, sample {i} at {t[i]:g} s is not "
                                 f"after {t[i - 1]:g} s", column="time_s")
        for a in (t, accel, rate):
            a.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "accel", accel)
        object.__setattr__(self, "rate", rate)
        object.__setattr__(self, "spans", tuple(self.spans))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.t[-1] - self.t[0])

    def sample(self, i: int) -> TelemetrySample:
        """Sample ``i`` as a :class:`TelemetrySample`."""
        return TelemetrySample.of(float(self.t[i]), self.accel[i], self.rate[i])

    def samples(self) -> Iterable[TelemetrySample]:
        """Every sample, in order."""
        return (self.sample(i) for i in range(len(self)))

    def resample(self, period: float) -> Telemetry:
        """The log on the grid t0 + k·period (k = 0 … ⌊duration/period⌋), linearly interpolated."""
        if not (math.isfinite(period) and period > 0):
            raise TelemetryError(f"resample period must be a finite number > 0 [s], got {period!r}")
        n = math.floor(self.duration / period * (1 + 1e-12)) + 1
        grid = self.t[0] + np.arange(max(n, 2)) * period
        return Telemetry(grid, _interp(grid, self.t, self.accel), _interp(grid, self.t, self.rate), self.spans)


def _interp(x: Array, xp: Array, fp: Array) -> Array:
    return np.column_stack([np.interp(x, xp, fp[:, j]) for j in range(fp.shape[1])])


# -- CSV ---------------------------------------------------------------------------------------
def read_telemetry_csv(path: str | Path) -> Telemetry:
    """Read a telemetry CSV (header :data:`CSV_HEADER`; rates in deg/s; see the module docstring).

    Raises:
        TelemetryError: the file cannot be read, a wrong header, a missing or extra value, a
            value that is not a finite number, or a time not after the previous one; the
            message names the file, the line (1-based, the header is line 1), the column and its unit.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"cannot read the telemetry CSV {p}: {exc}") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or [c.strip() for c in rows[0]] != list(CSV_HEADER):
        got = ",".join(rows[0]) if rows else "(empty file)"
        raise TelemetryError(f"{p}, line 1: the header must be exactly {','.join(CSV_HEADER)}, got {got!r}", line=1)
    values: list[list[float]] = []
    last_t = -math.inf
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(CSV_HEADER):
            raise TelemetryError(f"{p}, line {lineno}: {len(row)} values, the header has {len(CSV_HEADER)} "
                                 f"({','.join(CSV_HEADER)})", line=lineno)
        numbers = []
        for cell, name, unit in zip(row, CSV_HEADER, _UNITS, strict=True):
            try:
                x = float(cell)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise TelemetryError(f"{p}, line {lineno}, column {name}: {cell.strip()!r} is not a finite number "
                                     f"[{unit}]", line=lineno, column=name)
            numbers.append(x)
        if numbers[0] <= last_t:
            raise TelemetryError(f"{p}, line {lineno}, column time_s: {numbers[0]:g} s is not after the previous "
                                 f"sample's {last_t:g} s (times must be strictly increasing)", line=lineno,
                                 column="time_s")
        last_t = numbers[0]
        values.append(numbers)
    if len(values) < 2:
        raise TelemetryError(f"{p}: a telemetry CSV needs at least 2 samples, got {len(values)}",
                             line=len(rows) or None)
    a = np.array(values)
    return Telemetry(a[:, 0], a[:, 1:4], np.radians(a[:, 4:6]))


def write_telemetry_csv(path: str | Path, telemetry: Telemetry) -> Path:
    """Write ``telemetry`` as a CSV (header :data:`CSV_HEADER`, rates in deg/s); returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    data = np.column_stack([telemetry.t, telemetry.accel, np.degrees(telemetry.rate)])
    lines = [",".join(CSV_HEADER)] + [",".join(f"{v:.9g}" for v in row) for row in data]
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


# -- synthetic drives ---------------------------------------------------------------------------
# name: (default, unit, low, high) — shared by every kind, then each kind's own
_COMMON: dict[str, tuple[float, str, float, float]] = {
    "duration_s": (20.0, "s", 2.0, 3600.0),
    "rate_hz": (100.0, "Hz", 10.0, 1000.0),
    "noise_mps2": (0.02, "m/s²", 0.0, 2.0),
}
_KIND_PARAMS: dict[str, dict[str, tuple[float, str, float, float]]] = {
    "launch_braking": {"accel_mps2": (3.0, "m/s²", 0.1, 10.0), "brake_mps2": (5.0, "m/s²", 0.1, 12.0)},
    "lane_change": {"lateral_mps2": (3.0, "m/s²", 0.1, 10.0), "maneuver_s": (4.0, "s", 1.0, 30.0)},
    "cornering": {"lateral_mps2": (4.0, "m/s²", 0.1, 10.0)},
    "bumpy_road": {"bump_mps2": (1.5, "m/s²", 0.0, 10.0), "bump_hz": (6.0, "Hz", 0.5, 20.0)},
}
_DIRECTIONS = ("left", "right")
_PITCH_PER_ACCEL = math.radians(0.4)
"""Body pitch of the car per longitudinal acceleration [rad per m/s²] (dive under braking: pitch > 0)."""
_ROLL_PER_ACCEL = math.radians(0.5)
"""Body roll per lateral acceleration [rad per m/s²] (leans out of a left turn: left side up, roll > 0)."""


def _ramp(t: Array, t0: float, rise: float) -> Array:
    """0 before t0, a raised-cosine rise to 1 over ``rise`` [s], then 1 (jerk-free at both ends)."""
    x = np.clip((t - t0) / rise, 0.0, 1.0)
    return np.asarray(0.5 - 0.5 * np.cos(math.pi * x), dtype=np.float64)


def _pulse(t: Array, t0: float, t1: float, rise: float) -> Array:
    """1 between t0 and t1 with raised-cosine edges of ``rise`` [s]."""
    return _ramp(t, t0, rise) - _ramp(t, t1 - rise, rise)


def _check(params: Mapping[str, Any], kind: str, where: str) -> dict[str, Any]:
    spec = {**_COMMON, **_KIND_PARAMS[kind]}
    extra = {"seed", "direction"} if kind in ("lane_change", "cornering") else {"seed"}
    out: dict[str, Any] = {name: d[0] for name, d in spec.items()}
    out["seed"], out["direction"] = 0, "left"
    for key, value in params.items():
        at = f"{where}.{key}" if where else key
        if key == "seed":
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
                raise TelemetryError(f"{at}: seed must be an integer in [0, 2^32), got {value!r}", key=at)
            out["seed"] = int(value)
        elif key == "direction" and key in extra:
            if value not in _DIRECTIONS:
                raise TelemetryError(f"{at}: direction must be one of {', '.join(_DIRECTIONS)}, got {value!r}",
                                     key=at)
            out["direction"] = value
        elif key in spec:
            _, unit, low, high = spec[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TelemetryError(f"{at}: must be a finite number [{unit}] in [{low:g}, {high:g}], got {value!r}",
                                     key=at)
            if not low <= value <= high:
                raise TelemetryError(f"{at} = {value:g} {unit} must be in [{low:g}, {high:g}] {unit}", key=at)
            out[key] = float(value)
        else:
            valid = sorted([*spec, *extra])
            raise TelemetryError(f"{at}: unknown key for a {kind} drive; its keys are {', '.join(valid)}", key=at)
    return out


def synthetic_drive(kind: str, duration_s: float | None = None, seed: int = 0, *, where: str = "",
                    **params: Any) -> Telemetry:
    """A deterministic example drive of ``kind`` (:data:`SYNTHETIC_KINDS`) lasting ``duration_s`` [s].

    - ``launch_braking``: rest, accelerate at ``accel_mps2`` (3), cruise, brake at ``brake_mps2`` (5), rest;
    - ``lane_change``: a full sine of lateral acceleration ``lateral_mps2`` (3) over ``maneuver_s`` (4 s),
      towards ``direction`` ("left": a_y > 0 first) then back, in the middle of the drive;
    - ``cornering``: steady cornering at ``lateral_mps2`` (4) to ``direction``, entered and left in 2 s;
    - ``bumpy_road``: constant speed over a rough road, vertical acceleration of rms ``bump_mps2``
      (1.5) centred on ``bump_hz`` (6 Hz), and its body roll and pitch.

    Every edge is a raised cosine (no jerk step). The body roll and pitch rates follow from a
    quasi-static suspension (0.4°/(m/s²) of dive under braking, 0.5°/(m/s²) of roll out of a turn).
    ``seed`` draws the road and the sensor noise (``noise_mps2``, 0.02 m/s² rms); ``rate_hz``
    (100) the sampling. The same arguments give the same log.

    Raises:
        TelemetryError: an unknown kind or key, or a value out of bounds (named with ``where``).
    """
    at = f"{where}.kind" if where else "kind"
    if kind not in SYNTHETIC_KINDS:
        raise TelemetryError(f"{at}: unknown synthetic drive {kind!r}; the kinds are {', '.join(SYNTHETIC_KINDS)}",
                             key=at)
    given = dict(params)
    if duration_s is not None:
        given["duration_s"] = duration_s
    given["seed"] = seed if "seed" not in given else given["seed"]
    p = _check(given, kind, where)
    rng = np.random.default_rng(p["seed"])
    n = round(p["duration_s"] * p["rate_hz"]) + 1
    t = np.arange(n) / p["rate_hz"]
    T = p["duration_s"]
    accel = np.zeros((n, 3))
    side = 1.0 if p["direction"] == "left" else -1.0
    if kind == "launch_braking":
        rise = min(0.6, 0.05 * T)
        accel[:, 0] = p["accel_mps2"] * _pulse(t, 0.1 * T, 0.45 * T, rise) \
            - p["brake_mps2"] * _pulse(t, 0.6 * T, 0.85 * T, rise)
    elif kind == "lane_change":
        m = min(p["maneuver_s"], 0.8 * T)
        t0 = 0.5 * (T - m)
        inside = (t >= t0) & (t <= t0 + m)
        accel[inside, 1] = side * p["lateral_mps2"] * np.sin(2 * math.pi * (t[inside] - t0) / m) ** 3
    elif kind == "cornering":
        rise = min(2.0, 0.2 * T)
        accel[:, 1] = side * p["lateral_mps2"] * _pulse(t, 0.1 * T, 0.9 * T, rise)
    else:  # bumpy_road: white noise band-passed around bump_hz, faded in and out
        from scipy import signal

        w = rng.standard_normal(n)
        band = (0.5 * p["bump_hz"], min(2.0 * p["bump_hz"], 0.45 * p["rate_hz"]))
        sos = signal.butter(2, band, btype="bandpass", fs=p["rate_hz"], output="sos")
        road = signal.sosfiltfilt(sos, w)
        road *= p["bump_mps2"] / max(float(np.std(road)), 1e-12)
        accel[:, 2] = road * _pulse(t, 0.05 * T, 0.95 * T, min(1.0, 0.1 * T))
    dt = 1.0 / p["rate_hz"]
    rate = np.column_stack([_ROLL_PER_ACCEL * np.gradient(accel[:, 1], dt),
                            -_PITCH_PER_ACCEL * np.gradient(accel[:, 0], dt)])
    if kind == "bumpy_road":  # the wheels on each side meet different bumps: roll and pitch from the road
        rate += np.column_stack([np.gradient(0.1 * _ROLL_PER_ACCEL * np.roll(accel[:, 2], 7), dt),
                                 np.gradient(0.1 * _PITCH_PER_ACCEL * np.roll(accel[:, 2], 13), dt)])
    if p["noise_mps2"] > 0:
        accel += p["noise_mps2"] * rng.standard_normal((n, 3))
    return Telemetry(t, accel, rate, (TelemetrySpan(kind, 0.0, float(t[-1])),))


# -- script segments ----------------------------------------------------------------------------
def driving_segments_to_telemetry(segments: Sequence[Mapping[str, Any]], base_dir: str | Path) -> Telemetry:
    """One log from a driving script's segments, one after the other (times from 0).

    Segment types: ``telemetry`` (``file``: a CSV relative to ``base_dir``) and ``synthetic``
    (``kind`` of :data:`SYNTHETIC_KINDS` plus its keys, see :func:`synthetic_drive`). Each
    segment's log starts where the previous one ended (one sample period later); the result's
    ``spans`` give each segment's label and times. Keys in errors count segments from 1
    (``segments[2].kind``), as the script format does.

    Raises:
        TelemetryError: no segment, an unknown type or key, a bad value, an unreadable CSV.
    """
    if not segments:
        raise TelemetryError("a driving script needs at least one segment (telemetry or synthetic)", key="segments")
    base = Path(base_dir)
    ts: list[Array] = []
    accels: list[Array] = []
    rates: list[Array] = []
    spans: list[TelemetrySpan] = []
    offset = 0.0
    for i, seg in enumerate(segments, start=1):
        where = f"segments[{i}]"
        kind = seg.get("type")
        if kind == "telemetry":
            unknown = sorted(set(seg) - {"type", "file", "label"})
            if unknown:
                raise TelemetryError(f"{where}.{unknown[0]}: unknown key; a telemetry segment has file (and label)",
                                     key=f"{where}.{unknown[0]}")
            file = seg.get("file")
            if not (isinstance(file, str) and file):
                raise TelemetryError(f"{where}.file: a telemetry segment needs file = \"<CSV>\" (relative to the "
                                     f"script), got {file!r}", key=f"{where}.file")
            log = read_telemetry_csv(base / file)
            label = str(seg.get("label") or file)
        elif kind == "synthetic":
            params = {k: v for k, v in seg.items() if k not in ("type", "kind", "label")}
            log = synthetic_drive(seg.get("kind", ""), where=where, **params)
            label = str(seg.get("label") or seg.get("kind"))
        else:
            raise TelemetryError(f"{where}.type: unknown driving segment type {kind!r}; the types are synthetic, "
                                 f"telemetry", key=f"{where}.type")
        t = log.t - log.t[0]
        step = float(np.median(np.diff(t)))
        start = offset if not ts else offset + step
        ts.append(t + start)
        accels.append(log.accel)
        rates.append(log.rate)
        spans.append(TelemetrySpan(f"{i}: {label}", start, float(start + t[-1])))
        offset = float(start + t[-1])
    return Telemetry(np.concatenate(ts), np.concatenate(accels), np.concatenate(rates), tuple(spans))
