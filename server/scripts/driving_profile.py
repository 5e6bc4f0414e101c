"""Driving profiles: the classical washout's parameters, validated, saved and listed.

A profile is a driving script's ``[parameters]`` table, or a TOML file of the same keys under
``<data dir>/profiles/driving/<name>.toml`` (:func:`save_profile`, :func:`load_profile`,
:func:`list_profiles`; the data directory is :func:`server.runs.paths.default_data_dir`).
Keys carry their unit (README, Conventions): ``heave_limit_m``, ``tilt_rate_limit_dps``, ...;
:data:`PROFILE_KEYS` lists each with its unit, bounds and meaning. A missing key takes the
base profile's value (:data:`DEFAULT_PROFILE`, or the saved profile named by ``profile``).

The defaults work on the default robot: the limits (``*_limit_*``) are upper bounds only, the
washout uses the smaller of them and the reach the workspace leaves about the neutral pose
(:func:`server.scripts.washout.workspace_limits`).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import tomli_w

from server.errors import ConfigError, NotFoundError, ScriptError
from server.runs.paths import default_data_dir

__all__ = ["DEFAULT_PROFILE", "DrivingProfile", "PROFILES_SUBDIR", "PROFILE_KEYS", "list_profiles", "load_profile",
           "profiles_dir", "save_profile"]

PROFILES_SUBDIR = "profiles/driving"
"""Directory of the saved driving profiles in the data directory."""

PROFILE_KEYS: dict[str, tuple[str, float, float, str]] = {
    # key: (unit, low, high, meaning); booleans have unit "bool"
    "heave_gain": ("-", 0.0, 5.0, "scale of the vertical acceleration into the heave washout"),
    "heave_limit_m": ("m", 1e-4, 1.0, "largest heave excursion about neutral (the workspace may allow less)"),
    "heave_invert": ("bool", 0, 1, "reverse the heave cue"),
    "heave_isolate": ("bool", 0, 1, "cue only the isolated axes (tuning one axis at a time)"),
    "heave_hp_hz": ("Hz", 0.01, 10.0, "natural frequency of the 2nd-order heave high-pass"),
    "heave_hp_damping": ("-", 0.1, 3.0, "damping ratio of the heave high-pass"),
    "heave_return_hz": ("Hz", 0.001, 5.0, "break frequency of the 1st-order return-to-neutral high-pass"),
    "roll_gain": ("-", 0.0, 5.0, "scale of the lateral acceleration and the roll rate"),
    "roll_limit_deg": ("deg", 0.01, 60.0, "largest roll about neutral (the workspace may allow less)"),
    "roll_invert": ("bool", 0, 1, "reverse the roll cue"),
    "roll_isolate": ("bool", 0, 1, "cue only the isolated axes"),
    "pitch_gain": ("-", 0.0, 5.0, "scale of the longitudinal acceleration and the pitch rate"),
    "pitch_limit_deg": ("deg", 0.01, 60.0, "largest pitch about neutral (the workspace may allow less)"),
    "pitch_invert": ("bool", 0, 1, "reverse the pitch cue"),
    "pitch_isolate": ("bool", 0, 1, "cue only the isolated axes"),
    "tilt_lp_hz": ("Hz", 0.01, 10.0, "natural frequency of the 2nd-order tilt-coordination low-pass"),
    "tilt_lp_damping": ("-", 0.1, 3.0, "damping ratio of the tilt low-pass"),
    "tilt_rate_limit_dps": ("deg/s", 0.1, 30.0, "tilt-coordination rate limit (below the perception threshold)"),
    "onset_gain": ("-", 0.0, 5.0, "scale of the roll and pitch rates into the onset cues"),
    "onset_hp_hz": ("Hz", 0.001, 10.0, "break frequency of the 1st-order onset high-pass"),
    "saturation_knee": ("-", 0.0, 0.95, "share of each limit below which the output is linear"),
    "workspace_margin": ("-", 0.5, 1.0, "share of the computed workspace reach the cue may use"),
    "false_cue_guard": ("bool", 0, 1, "keep the heave washout from crossing neutral against its stimulus"),
    "false_cue_heave_m": ("m", 1e-5, 0.05, "largest heave against the stimulus the guard lets through"),
    "false_cue_threshold_mps2": ("m/s²", 0.0, 5.0, "vertical acceleration above which the stimulus has a sign"),
    "spike_accel_mps2": ("m/s²", 1.0, 1e4, "an acceleration component above this is a spike (crash, respawn)"),
    "spike_jerk_mps3": ("m/s³", 10.0, 1e7, "an acceleration change faster than this is a spike"),
    "spike_rate_dps": ("deg/s", 1.0, 1e5, "a roll or pitch rate above this is a spike"),
}
"""Every profile key: (unit, lower bound, upper bound, meaning)."""

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


@dataclass(frozen=True)
class DrivingProfile:
    """The classical washout's parameters, in the file's units (keys and bounds: :data:`PROFILE_KEYS`).

    The defaults were chosen with ``prs3 script compare`` (the vestibular score) on the shipped
    city drive and the synthetic launch-and-braking, lane change, cornering and bumpy road (seed
    1): roll and pitch at half scale with a 1.5 Hz tilt low-pass score 6.90 in total, against
    7.35 at full scale with 0.5 Hz and 8.96 for no motion, and beat no motion on every one of the
    five logs (full scale did worse than no motion on the city drive and the lane change: its
    false cues cost more than its true ones gave).
    """

    heave_gain: float = 1.0
    heave_limit_m: float = 0.1
    heave_invert: bool = False
    heave_isolate: bool = False
    heave_hp_hz: float = 0.6
    heave_hp_damping: float = 1.0
    heave_return_hz: float = 0.08
    roll_gain: float = 0.5
    roll_limit_deg: float = 20.0
    roll_invert: bool = False
    roll_isolate: bool = False
    pitch_gain: float = 0.5
    pitch_limit_deg: float = 20.0
    pitch_invert: bool = False
    pitch_isolate: bool = False
    tilt_lp_hz: float = 1.5
    tilt_lp_damping: float = 1.0
    tilt_rate_limit_dps: float = 3.0
    onset_gain: float = 1.0
    onset_hp_hz: float = 0.1
    saturation_knee: float = 0.7
    workspace_margin: float = 0.95
    false_cue_guard: bool = True
    false_cue_heave_m: float = 0.002
    false_cue_threshold_mps2: float = 0.1
    spike_accel_mps2: float = 30.0
    spike_jerk_mps3: float = 2000.0
    spike_rate_dps: float = 300.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _check(f.name, getattr(self, f.name), "")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "parameters", *,
                  base: DrivingProfile | None = None, data_dir: str | Path | None = None) -> DrivingProfile:
        """A profile from a mapping of :data:`PROFILE_KEYS` (missing keys from ``base``).

        ``profile = "<name>"`` in the mapping takes the saved profile of that name (in
        ``data_dir``) as the base; ``"default"`` is :data:`DEFAULT_PROFILE`.

        Raises:
            ScriptError: an unknown key, a wrong type or a value out of bounds; ``key`` is
                ``<where>.<name>`` and the message names the unit and the bounds.
        """
        if not isinstance(d, Mapping):
            raise ScriptError(f"{where or 'profile'}: a driving profile must be a table of keys, got {d!r}", key=where)
        start = base or DEFAULT_PROFILE
        values = dict(d)
        if "profile" in values:
            name = values.pop("profile")
            if name != "default":
                try:
                    start = load_profile(name, data_dir)
                except (ConfigError, NotFoundError) as exc:
                    raise ScriptError(f"{_at(where, 'profile')}: {exc}", key=_at(where, "profile")) from None
        known = {f.name for f in fields(cls)}
        for key, value in values.items():
            if key not in known:
                raise ScriptError(f"{_at(where, key)}: unknown key; a driving profile has profile, "
                                  f"{', '.join(sorted(known))}", key=_at(where, key))
            _check(key, value, where)
        changes: dict[str, Any] = {k: (bool(v) if PROFILE_KEYS[k][0] == "bool" else float(v))
                                   for k, v in values.items()}
        return replace(start, **changes)

    def to_dict(self) -> dict[str, float | bool]:
        """Every key and its value (the file form, :data:`PROFILE_KEYS` units)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _at(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _check(key: str, value: Any, where: str) -> None:
    unit, low, high, _ = PROFILE_KEYS[key]
    at = _at(where, key)
    if unit == "bool":
        if not isinstance(value, bool):
            raise ScriptError(f"{at}: must be true or false, got {value!r}", key=at)
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScriptError(f"{at}: must be a finite number [{unit}] in [{low:g}, {high:g}], got {value!r}", key=at)
    if not low <= value <= high:
        raise ScriptError(f"{at} = {value:g} {unit} is out of bounds: it must be in [{low:g}, {high:g}] {unit}",
                          key=at)


DEFAULT_PROFILE = DrivingProfile()
"""The default driving profile (every key at its default; works on the default robot)."""


# -- saved profiles -------------------------------------------------------------------------------
def profiles_dir(data_dir: str | Path | None = None) -> Path:
    """``<data dir>/profiles/driving`` (None: :func:`server.runs.paths.default_data_dir`)."""
    return (default_data_dir() if data_dir is None else Path(data_dir)) / PROFILES_SUBDIR


def _path(name: Any, data_dir: str | Path | None) -> Path:
    if not (isinstance(name, str) and _NAME.fullmatch(name)):
        raise ConfigError(f"a profile name must be 1-64 letters, digits, '_', '-' or '.', starting with a letter or "
                          f"digit, got {name!r}")
    return profiles_dir(data_dir) / f"{name}.toml"


def save_profile(name: str, profile: DrivingProfile, data_dir: str | Path | None = None) -> Path:
    """Write ``profile`` as ``<data dir>/profiles/driving/<name>.toml`` (replacing one of that name); its path."""
    path = _path(name, data_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = f"# prs3 driving profile {name!r} (keys and units: server.scripts.driving_profile.PROFILE_KEYS)\n"
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(text + tomli_w.dumps(profile.to_dict()), encoding="utf-8")
    tmp.replace(path)
    return path


def load_profile(name: str, data_dir: str | Path | None = None) -> DrivingProfile:
    """The saved profile ``name`` (missing keys at their defaults).

    Raises:
        NotFoundError: no such profile (the saved ones are listed).
        ConfigError: the file is not valid TOML, or a key is unknown or out of bounds.
    """
    path = _path(name, data_dir)
    if not path.is_file():
        saved = list_profiles(data_dir)
        raise NotFoundError(f"no driving profile {name!r} in {path.parent}; saved: {', '.join(saved) or 'none'}")
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read the driving profile {path}: {exc}") from None
    if "profile" in table:
        raise ConfigError(f"{path}: a saved profile holds the keys themselves, not profile = {table['profile']!r}")
    try:
        return DrivingProfile.from_dict(table, where="", base=DEFAULT_PROFILE)
    except ScriptError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def list_profiles(data_dir: str | Path | None = None) -> list[str]:
    """Names of the saved driving profiles, sorted."""
    d = profiles_dir(data_dir)
    return sorted(p.stem for p in d.glob("*.toml") if _NAME.fullmatch(p.stem)) if d.is_dir() else []
