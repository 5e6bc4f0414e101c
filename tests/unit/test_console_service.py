"""The console service's robot-file resolution for a backend override (server.console.service)."""

from __future__ import annotations

import tomllib

import pytest
import tomli_w

from server.console.config import ConsoleConfig
from server.console.service import LoopService, resolve_robot_file
from server.errors import ConfigError
from server.model.params import default_robot_path, load_params


def _comedi_file(tmp_path):
    data = tomllib.loads(default_robot_path().read_text())
    data.setdefault("hardware", {})["backend"] = "comedi"
    path = tmp_path / "real.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_no_override_keeps_the_file(tmp_path):
    """Without --backend (or with the file's own) the robot file is used as it is."""
    assert resolve_robot_file(ConsoleConfig(data_dir=str(tmp_path))) is None
    real = _comedi_file(tmp_path)
    assert resolve_robot_file(ConsoleConfig(robot_file=str(real), backend="comedi", data_dir=str(tmp_path))) \
        == str(real)


def test_sim_override_writes_the_same_robot_virtual(tmp_path):
    """--backend sim on a comedi robot file runs a copy that differs only in [hardware] backend."""
    real = _comedi_file(tmp_path)
    out = resolve_robot_file(ConsoleConfig(robot_file=str(real), backend="sim", data_dir=str(tmp_path / "d")))
    assert out is not None and out.startswith(str(tmp_path / "d"))
    assert load_params(out) == load_params(real).replace(hardware={"backend": "sim"})


def test_comedi_override_of_a_sim_file_refused(tmp_path):
    """--backend comedi on a sim robot file is refused, saying to set it in the robot file."""
    with pytest.raises(ConfigError, match=r"backend = 'sim'.*set backend = \"comedi\" there"):
        resolve_robot_file(ConsoleConfig(backend="comedi", data_dir=str(tmp_path)))


def test_estop_before_the_loop_is_up_is_accepted_and_recorded(tmp_path):
    """An e-stop while the loop is not up is accepted (nothing moves), recorded with who, and commands get 503."""
    from server.errors import NotReadyError

    service = LoopService(ConsoleConfig(data_dir=str(tmp_path), record=False))
    reply = service.estop(None, {"client": "tab", "name": "Ada", "address": "127.0.0.1"}, False)
    assert reply.accepted and "latched as soon as" in reply.message
    (entry,) = service.estops()
    assert entry["cause"] == "operator" and entry["who"]["name"] == "Ada" and entry["token"] is False
    with pytest.raises(NotReadyError, match="loop is starting"):
        service.simple("enable")
