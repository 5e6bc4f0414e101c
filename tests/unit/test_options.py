"""Loop settings (server.control.link.options): every field validated at construction."""

from __future__ import annotations

import math
import pickle

import pytest

from server.control.link.options import LoopOptions
from server.errors import ConfigError
from server.model import load_params

PARAMS = load_params()


@pytest.mark.parametrize(("fields", "pattern"), [
    ({"period": -1.0}, r"LoopOptions.period = -1.0 \[s\] must be in \[0.0001, 0.1\]"),
    ({"period": math.nan}, r"LoopOptions.period = nan \[s\] must be finite, in \[0.0001, 0.1\]"),
    ({"period": 1.0}, r"LoopOptions.period = 1.0 \[s\] must be in \[0.0001, 0.1\]"),
    ({"period": 0}, r"LoopOptions.period = 0 \[s\] must be in \[0.0001, 0.1\]"),
    ({"period": 1e-300}, r"LoopOptions.period = 1e-300 \[s\] must be in \[0.0001, 0.1\]"),
    ({"period": "0.001"}, r"LoopOptions.period = '0.001' \[s\] must be a number"),
    ({"heartbeat_timeout": 0.0}, r"LoopOptions.heartbeat_timeout = 0.0 \[s\] must be in \(0, inf\]"),
    ({"heartbeat_timeout": math.nan}, r"heartbeat_timeout = nan \[s\] must be finite"),
    ({"park_speed": 0.0}, r"LoopOptions.park_speed = 0.0 \[m/s\] must be in \(0, 1\]"),
    ({"park_speed": 5.0}, r"LoopOptions.park_speed = 5.0 \[m/s\] must be in \(0, 1\]"),
    ({"park_accel": math.inf}, r"LoopOptions.park_accel = inf \[m/s\^2\] must be finite"),
    ({"park_clearance": -0.001}, r"LoopOptions.park_clearance = -0.001 \[m\] must be in \[0, 0.05\]"),
    ({"park_then": "drop"}, r"LoopOptions.park_then = 'drop' must be 'disable' or 'hold'"),
    ({"trajectory_start_tolerance": 0.0}, r"trajectory_start_tolerance = 0.0 \[m\] must be in \(0, 0.05\]"),
    ({"stop_tolerance": 1.0}, r"LoopOptions.stop_tolerance = 1.0 \[m\] must be in \[0, 0.05\]"),
    ({"capacity": 1}, r"LoopOptions.capacity = 1 must be in \[2, 4194304\]"),
    ({"capacity": 1 << 40}, r"LoopOptions.capacity = 1099511627776 must be in \[2, 4194304\]"),
    ({"capacity": 10.0}, r"LoopOptions.capacity = 10.0 must be an integer"),
    ({"priority": 0}, r"LoopOptions.priority = 0 must be in \[1, 99\]"),
    ({"priority": 100}, r"LoopOptions.priority = 100 must be in \[1, 99\]"),
    ({"cpu": -1}, r"LoopOptions.cpu = -1 must be in \[0, "),
    ({"sim_seed": -1}, r"LoopOptions.sim_seed = -1 must be in \[0, 4294967295\]"),
    ({"sim_start": (0.1, 0.1)}, r"LoopOptions.sim_start = \(0.1, 0.1\) \[m\] must be None or 3 finite"),
    ({"sim_start": (0.1, math.nan, 0.1)}, r"sim_start .* must be None or 3 finite slider heights"),
    ({"sim_options": {"substep": 4}}, r"LoopOptions.sim_options = .* unknown \['substep'\] \(valid: .*substeps"),
    ({"name": ""}, r"LoopOptions.name = '' must be 1 to 30 characters from A-Z, a-z, 0-9 and _"),
    ({"name": "a" * 31}, r"LoopOptions.name = 'a{31}' must be 1 to 30 characters"),
    ({"name": "../etc"}, r"LoopOptions.name = '../etc' must be 1 to 30 characters"),
    ({"controller": ""}, r"LoopOptions.controller = '' must be a non-empty controller name"),
    ({"gains": [1.0]}, r"LoopOptions.gains = \[1.0\] must be a mapping"),
    ({"controller_files": "x.py"}, r"LoopOptions.controller_files = 'x.py' must be a sequence of non-empty paths"),
    ({"robot_file": ""}, r"LoopOptions.robot_file = '' must be None or a non-empty path"),
    ({"realtime": 1}, r"LoopOptions.realtime = 1 must be True or False"),
])
def test_bad_field_is_refused_naming_field_unit_and_bound(fields, pattern):
    """Every out-of-bound or ill-typed field raises a ConfigError naming the field, its unit and the bound."""
    with pytest.raises(ConfigError, match=pattern):
        LoopOptions(**fields)


def test_defaults_and_valid_values_pass_and_are_normalised():
    """The defaults are valid; an int period becomes a float and a list of files a tuple; pickling keeps them."""
    o = LoopOptions(period=0.002, heartbeat_timeout=math.inf, controller_files=["a.py"], sim_start=[0.1, 0.1, 0.1],
                    sim_options={"substeps": 4}, name="prs3_ok_1")
    assert o.controller_files == ("a.py",) and o.sim_start == (0.1, 0.1, 0.1)
    assert LoopOptions(period=1e-3).period == 0.001 and isinstance(LoopOptions(park_speed=1).park_speed, float)
    assert pickle.loads(pickle.dumps(o)) == o
    LoopOptions()


@pytest.mark.parametrize(("fields", "robot", "pattern"), [
    ({"period": 0.06}, {}, r"LoopOptions.period = 0.06 \[s\] must be < hardware.watchdog = 0.05 s"),
    ({"park_speed": 0.9}, {}, r"LoopOptions.park_speed = 0.9 \[m/s\] must be <= 0.333333, the drive's top"),
    ({"park_clearance": 0.04}, {"geometry": {"stroke": [0.02, 0.05]}},
     r"park_clearance = 0.04 \[m\] must be < the stroke"),
])
def test_robot_dependent_fields_are_checked_against_the_robot(fields, robot, pattern):
    """Period against the watchdog, park speed against the drive, clearance against the stroke."""
    params = PARAMS.replace(**robot) if robot else PARAMS
    with pytest.raises(ConfigError, match=pattern):
        LoopOptions(**fields).check_robot(params)
    LoopOptions().check_robot(PARAMS)
