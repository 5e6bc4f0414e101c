"""Regenerate the telemetry log the shipped ``telemetry_replay`` script replays.

``server/scripts/examples/city_drive.csv``: 20 s at 100 Hz, a launch and stop (10 s) then a
lane change to the left (10 s), drawn by the deterministic
:func:`server.scripts.telemetry.synthetic_drive` (fixed seeds), so the file is the same on
every machine. Run from the repository root::

    .venv/bin/python examples/make_example_drive.py
"""

from __future__ import annotations

from pathlib import Path

from server.scripts.telemetry import driving_segments_to_telemetry, write_telemetry_csv

OUT = Path(__file__).resolve().parent.parent / "server" / "scripts" / "examples" / "city_drive.csv"
SEGMENTS = [
    {"type": "synthetic", "kind": "launch_braking", "duration_s": 10.0, "seed": 1},
    {"type": "synthetic", "kind": "lane_change", "duration_s": 10.0, "seed": 2, "direction": "left"},
]


def main() -> None:
    log = driving_segments_to_telemetry(SEGMENTS, OUT.parent)
    write_telemetry_csv(OUT, log)
    print(f"wrote {OUT} ({len(log.t)} samples, {log.t[-1]:.2f} s)")


if __name__ == "__main__":
    main()
