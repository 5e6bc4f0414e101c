"""The console's contracts (server.control.link.schema): exported schema in sync, strict parsing, round trips."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from server.control.link import commands, schema
from server.control.link.options import LoopOptions
from server.control.link.sample import Sample
from server.control.link.shm import RECORD_DTYPE
from server.control.runtime.loop import ControlLoop
from server.errors import CommandError
from server.io.homing import parked_sliders
from server.io.sim import SimHardware
from server.model import load_robot

ROBOT = load_robot()


def test_exported_schema_matches_the_server_byte_for_byte(tmp_path):
    """web/schema/*.json equal what export_schema writes now (rerun `python -m server.control.link.schema`)."""
    written = schema.export_schema(tmp_path)
    exported = sorted(p.name for p in schema.SCHEMA_DIR.glob("*.json"))
    assert exported == sorted(p.name for p in written), "web/schema/ holds other files than export_schema writes"
    for path in written:
        assert (schema.SCHEMA_DIR / path.name).read_bytes() == path.read_bytes(), (
            f"web/schema/{path.name} is stale: run `python -m server.control.link.schema`")


def test_command_schema_is_a_union_discriminated_by_kind():
    """One variant per console command, tagged by its kind; RunTrajectory is not a console command."""
    s = schema.schemas()["command"]
    assert set(s["discriminator"]["mapping"]) == {c.kind for c in schema.CONSOLE_COMMANDS}
    assert commands.RunTrajectory not in schema.CONSOLE_COMMANDS
    assert len(schema.CONSOLE_COMMANDS) == len(commands.COMMANDS) - 1


@pytest.mark.parametrize("command", [
    commands.Jog(rates=(0.01, 0.0, -0.02), id=3), commands.SetGains.of({"kp": 2000.0}),
    commands.Home(method="known_pose", confirmed=True, sliders=(0.02, 0.02, 0.02)),
    commands.SelectController(name="pid"), commands.InjectFault(fault="read"), commands.Park(),
    commands.Heartbeat(t=1.5), commands.EStop(cause="console")], ids=lambda c: c.kind)
def test_console_json_parses_into_the_same_command(command):
    """A command written as the console's JSON (kind + fields) parses back into an equal dataclass."""
    import dataclasses

    text = json.dumps({"kind": command.kind, **dataclasses.asdict(command)})
    assert schema.parse_command(text) == command
    assert schema.parse_command(json.loads(text)) == command


@pytest.mark.parametrize(("text", "pattern"), [
    ('{"kind": "controller"}', r"controller\.name: Field required"),
    ('{"kind": "jog", "rates": [true, 0, 0]}', r"jog\.rates\.0: Input should be a valid number"),
    ('{"kind": "jog", "rates": ["1", 0, 0]}', r"jog\.rates\.0"),
    ('{"kind": "jog", "rates": [0, 0]}', r"jog\.rates\.2: Field required"),
    ('{"kind": "jog", "rates": [0, 0, 0], "speed": 1}', r"jog\.speed: Extra inputs are not permitted"),
    ('{"kind": "home", "method": [1, 2, 3]}', r"home\.method: Input should be 'hard_stop' or 'known_pose'"),
    ('{"kind": "home", "method": "known_pose"}', r"needs confirmed=True"),
    ('{"kind": "heartbeat", "t": 1e400}', r"heartbeat\.t: Input should be a finite number"),
    ('{"kind": "trajectory", "plan": "x"}', r"does not match any of the expected tags"),
    ('{"kind": "gains", "gains": [["kp", [1, 2, 3]], ["k p", [1, 2, 3]]]}', r"gain name 'k p' must be an identifier"),
    ("not json", r"Invalid JSON"),
])
def test_bad_console_json_is_refused_with_the_field_named(text, pattern):
    """Wrong type, missing or extra field, unknown kind, bad JSON: a CommandError naming the field."""
    with pytest.raises(CommandError, match=pattern):
        schema.parse_command(text)


@pytest.mark.parametrize("text", ['{"kind": "estop"}', '{"kind": "estop", "cause": ""}',
                                  '{"kind": "estop", "cause": null}', '{"kind": "estop", "cause": 5, "id": 1e400}',
                                  '{"kind": "estop", "extra": [1]}'])
def test_an_estop_from_the_console_is_never_refused(text):
    """An e-stop parses whatever its other fields hold (cause coerced to text)."""
    stop = schema.parse_command(text)
    assert isinstance(stop, commands.EStop) and stop.cause


def test_status_and_sample_validate_against_their_schema():
    """A loop's LoopStatus JSON and a Sample validate with their adapters and give the same values back."""
    loop = ControlLoop(ROBOT, SimHardware(ROBOT.params, seed=0, start=parked_sliders(ROBOT.params)),
                       LoopOptions(heartbeat_timeout=math.inf))
    loop.start()
    loop.run_for(10)
    status = loop.status()
    assert schema.STATUS_ADAPTER.validate_json(status.to_json()) == status
    assert json.loads(schema.STATUS_ADAPTER.dump_json(status)) == json.loads(status.to_json())
    reply = json.loads(schema.reply_json(loop.submit(commands.StatusQuery(id=4))))
    assert schema.REPLY_ADAPTER.validate_python(reply).status.controller == status.controller
    assert schema.REPLY_ADAPTER.validate_json(schema.reply_json(commands.Reject(1, "jog", "no"))).reason == "no"
    rec = np.zeros(1, RECORD_DTYPE)[0]
    rec["state"], rec["flags"] = 2, 0b10
    sample = Sample.from_record(rec)
    assert schema.SAMPLE_ADAPTER.validate_json(schema.SAMPLE_ADAPTER.dump_json(sample)) == sample


def test_the_loop_process_does_not_import_pydantic():
    """The loop's modules (process, loop, handlers, socket, commands, status) import no pydantic."""
    code = ("import sys, server.control.runtime.process, server.control.runtime.loop, server.control.link.channel, "
            "server.control.runtime.handlers, server.control.link.status, server.control.link.sample; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pydantic', 'pydantic_core')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
