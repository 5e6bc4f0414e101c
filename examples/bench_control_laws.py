"""Cost of one ``Controller.update`` per built-in law (median and p99, never asserted).

    /work/venv/bin/python examples/bench_control_laws.py [--n 20000] [--json]

"law alone" uses a model whose terms are precomputed (no model cost), so it measures the
control law, the output limit and the gain/offset bookkeeping; "with model" uses the
nominal DynamicModel (server.model.dynamics) given the FK pose, as the loop does.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from server.bench._stats import time_calls
from server.control import BUILTIN_CONTROLLERS, JointReference, JointState
from server.model import load_robot


class _Frozen:
    """Model terms computed once: isolates the law's own cost."""

    def __init__(self, model, sliders, velocity, pose):
        self._t = model.terms(sliders, velocity, pose=pose)
        self._g = np.array(self._t.G)
        self._f = np.array(self._t.friction)

    def terms(self, sliders, velocity, *, pose=None):
        return self._t

    def gravity(self, sliders, *, pose=None):
        return self._g

    def friction(self, velocity):
        return self._f


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from server.model.dynamics import DynamicModel

    robot = load_robot()
    model = DynamicModel.from_params(robot.params)
    ik = robot.inverse_kinematics(0.46, 0.05, -0.03)
    pose = robot.forward_kinematics(ik.sliders)
    sd = np.array([0.02, -0.01, 0.015])
    state = JointState(pose.sliders, sd, pose)
    ref = JointReference(ik.sliders + 1e-3, sd * 0.9, np.array([0.1, -0.2, 0.05]))
    rows = []
    for cls in BUILTIN_CONTROLLERS:
        row = {"controller": cls.name}
        for label, m in (("law_alone", _Frozen(model, pose.sliders, sd, pose)), ("with_model", model)):
            law = cls(m, robot.params)
            stats = time_calls(lambda k, law=law: law.update(k * 1e-3, 1e-3, state, ref), args.n, warmup=500)
            row[label] = {"median_us": round(stats.median_us, 2), "p99_us": round(stats.p99_us, 2)}
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'controller':<28}{'law alone median/p99 [us]':>28}{'with model median/p99 [us]':>30}")
    for r in rows:
        a, b = r["law_alone"], r["with_model"]
        print(f"{r['controller']:<28}{a['median_us']:>14.2f} /{a['p99_us']:>8.2f}"
              f"{b['median_us']:>17.2f} /{b['p99_us']:>8.2f}")


if __name__ == "__main__":
    main()
