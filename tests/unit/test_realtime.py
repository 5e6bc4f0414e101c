"""Process-level real-time helpers (server.control.runtime.realtime), each in a child process of its own."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import json
    import numpy as np
    from server.control.runtime.realtime import release_code_pages, resident_memory
    from server.model import load_robot

    robot = load_robot()                      # numba loads its kernels: LLVM's code becomes resident
    sliders = robot.inverse_kinematics(0.45, 0.05, -0.03).sliders
    before = robot.forward_kinematics(sliders)
    rss0 = resident_memory()
    freed = release_code_pages()
    rss1 = resident_memory()
    after = robot.forward_kinematics(sliders)  # code faults back in; the same answer
    same = [before.heave, before.roll, before.pitch] == [after.heave, after.roll, after.pitch]
    print(json.dumps({"freed": freed, "file0": rss0["file"], "file1": rss1["file"], "anon0": rss0["anon"],
                      "anon1": rss1["anon"], "same": same, "heave": after.heave}))
""")


def test_release_code_pages_frees_start_up_code_and_everything_still_runs():
    """Read-only library pages are dropped (file-backed RSS falls), no private page is touched
    (anonymous RSS unchanged), and compiled kernels give the same answers afterwards."""
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["same"] and abs(r["heave"] - 0.45) < 1e-9
    assert r["freed"] > 10.0 and r["file1"] < r["file0"] - 10.0, r
    assert abs(r["anon1"] - r["anon0"]) < 2.0, r
