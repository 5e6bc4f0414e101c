"""``prs3 ik``, ``prs3 fk`` and ``prs3 workspace`` (angles in degrees, keys ending ``_deg``)."""

from __future__ import annotations

import argparse
import math

import numpy as np

from server.cli._common import (
    ARGUMENT_ERROR,
    add_robot_argument,
    check_integer,
    check_number,
    emit,
    fail,
    load_robot_arg,
)
from server.errors import KinematicsError

__all__ = ["register"]

_MAX_STEPS = 1001
"""Largest workspace grid per axis: a million poses, about a second."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ik", help="inverse kinematics: heave/roll/pitch -> slider heights")
    add_robot_argument(p)
    p.add_argument("--heave", type=float, required=True, help="platform heave [m]")
    p.add_argument("--roll", type=float, default=0.0, help="roll [deg]")
    p.add_argument("--pitch", type=float, default=0.0, help="pitch [deg]")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_ik)

    p = sub.add_parser("fk", help="forward kinematics: slider heights -> heave/roll/pitch")
    add_robot_argument(p)
    p.add_argument("--sliders", type=float, nargs=3, required=True, metavar=("S1", "S2", "S3"),
                   help="slider heights [m]")
    p.add_argument("--tol", type=float, default=1e-12, help="Newton stop tolerance ||f|| [m] (eq. 4)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_fk)

    p = sub.add_parser("workspace", help="reachable roll-pitch map at a heave")
    add_robot_argument(p)
    p.add_argument("--heave", type=float, default=None, help="heave [m] (default: home heave)")
    p.add_argument("--steps", type=int, default=41, help=f"grid points per axis (2 to {_MAX_STEPS})")
    p.add_argument("--span", type=float, default=None,
                   help="half-width of the roll and pitch grid [deg] (default: 1.5x the workspace range)")
    p.add_argument("--mechanism", action="store_true",
                   help="ignore the configured heave/roll/pitch ranges: map the mechanism's own limits")
    p.add_argument("--json", action="store_true", help="print JSON (grid and reason per cell)")
    p.set_defaults(func=_workspace)


def _ik(args: argparse.Namespace) -> int:
    robot = load_robot_arg(args)
    roll, pitch = math.radians(args.roll), math.radians(args.pitch)
    try:
        sol = robot.inverse_kinematics(args.heave, roll, pitch)
    except KinematicsError as exc:
        return fail(str(exc), as_json=args.json, reason=getattr(exc, "reason", "error"))
    reach = robot.reachable(args.heave, roll, pitch)
    if not reach.reachable:
        return fail(reach.message, as_json=args.json, reason=reach.reason)
    payload = {
        "sliders": sol.sliders.tolist(), "x": sol.x, "y": sol.y, "yaw_deg": math.degrees(sol.yaw),
        "rod_angles_deg": np.degrees(sol.rod_angles).tolist(), "reachable": True,
        "inverse_condition": reach.inverse_condition,
    }
    s = sol.sliders
    text = (f"sliders  s1={s[0]:.6f} m  s2={s[1]:.6f} m  s3={s[2]:.6f} m\n"
            f"parasitic  x={sol.x * 1e3:.4f} mm  y={sol.y * 1e3:.4f} mm  yaw={math.degrees(sol.yaw):.4f} deg\n"
            f"rod angles  " + "  ".join(f"{math.degrees(a):.3f}" for a in sol.rod_angles) + " deg\n"
            f"reachable (1/cond {reach.inverse_condition:.3f})")
    emit(payload, as_json=args.json, text=text)
    return 0


def _fk(args: argparse.Namespace) -> int:
    robot = load_robot_arg(args)
    try:
        sol = robot.forward_kinematics(args.sliders, tol=args.tol)
    except KinematicsError as exc:
        return fail(str(exc), as_json=args.json, reason=type(exc).__name__)
    reach = robot.sliders_reachable(sol)
    if not reach.reachable:
        return fail(reach.message, as_json=args.json, reason=reach.reason)
    payload = {
        "heave": sol.heave, "roll_deg": math.degrees(sol.roll), "pitch_deg": math.degrees(sol.pitch),
        "x": sol.x, "y": sol.y, "yaw_deg": math.degrees(sol.yaw), "iterations": sol.iterations,
        "residual": sol.residual, "rod_angles_deg": np.degrees(sol.rod_angles).tolist(), "reachable": True,
    }
    text = (f"heave={sol.heave:.6f} m  roll={math.degrees(sol.roll):.4f} deg  pitch={math.degrees(sol.pitch):.4f} deg\n"
            f"parasitic  x={sol.x * 1e3:.4f} mm  y={sol.y * 1e3:.4f} mm  yaw={math.degrees(sol.yaw):.4f} deg\n"
            f"{sol.iterations} Newton iterations, ||f|| = {sol.residual:.2e} m")
    emit(payload, as_json=args.json, text=text)
    return 0


def _workspace(args: argparse.Namespace) -> int:
    from server.model.workspace import REASONS

    problem = (check_integer("--steps", args.steps, 2, _MAX_STEPS)
               or check_number("--heave", args.heave, "m", 0.0, 10.0)
               or check_number("--span", args.span, "deg", 0.0, 90.0, low_open=True))
    if problem:
        return fail(problem, as_json=args.json, reason="argument", code=ARGUMENT_ERROR)
    robot = load_robot_arg(args)
    heave = robot.geometry.home_heave if args.heave is None else args.heave
    span = None if args.span is None else (-math.radians(args.span), math.radians(args.span))
    wm = robot.workspace_map(heave, roll_range=span, pitch_range=span, steps=args.steps,
                             task_ranges=not args.mechanism)
    counts = {REASONS[int(c)]: int(n) for c, n in zip(*np.unique(wm.codes, return_counts=True), strict=True)}
    payload = {
        "heave": heave, "roll_deg": np.degrees(wm.roll).tolist(), "pitch_deg": np.degrees(wm.pitch).tolist(),
        "reachable_fraction": wm.fraction(), "counts": counts,
        "reason": [[REASONS[int(c)] for c in row] for row in wm.codes],
    }
    symbols = {"ok": "#", "heave_range": "h", "roll_range": "r", "pitch_range": "p", "assembly": "A",
               "stroke": "s", "rod_angle": "q", "joint_cone": "c", "singularity": "X", "non_finite": "?"}
    rows = ["".join(symbols[REASONS[int(c)]] for c in wm.codes[:, j]) for j in range(wm.codes.shape[1] - 1, -1, -1)]
    legend = "  ".join(f"{v}={k}" for k, v in symbols.items() if k in counts)
    text = (f"workspace at heave {heave:g} m: roll {np.degrees(wm.roll[0]):.1f}..{np.degrees(wm.roll[-1]):.1f} deg "
            f"(left to right), pitch {np.degrees(wm.pitch[-1]):.1f}..{np.degrees(wm.pitch[0]):.1f} deg "
            "(top to bottom)\n"
            + "\n".join(rows) + f"\n{legend}\nreachable: {100 * wm.fraction():.1f}%")
    emit(payload, as_json=args.json, text=text)
    return 0
