"""``prs3 runs ...`` (server.cli.runs): every sub-command, text and --json, unknown ids."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.control.link.shm import RECORD_DTYPE
from server.runs import Catalog, RunMetadata, read_csv_run, read_run, write_run


@pytest.fixture
def data(tmp_path):
    """A data directory with three runs (two laws, one tagged)."""
    catalog = Catalog(tmp_path / "data")
    ids = []
    for k, (law, offset) in enumerate((("pd-gravity", 1e-3), ("pid", 2e-3), ("pd-gravity", 4e-3))):
        r = np.zeros(300, RECORD_DTYPE)
        r["t"] = np.arange(300) * 1e-3
        r["state"] = 3
        r["slider_ref"] = 0.2
        r["sliders"] = 0.2 + offset
        run_id, path = catalog.new_run_path()
        write_run(path, r, RunMetadata(controller=law, trajectory=f"sine {k}", started_unix=time.time() + k))
        ids.append(catalog.add(path, kind="motion", run_id=run_id, tags=["good"] if k == 1 else ()).id)
    catalog.close()
    return str(tmp_path / "data"), ids


def run(capsys, *argv):
    code = main(["runs", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_list_text_and_json_with_filters(data, capsys):
    """list: newest first, filters combine, --json parses."""
    d, ids = data
    code, out, _ = run(capsys, "list", "--data-dir", d)
    assert code == 0 and [line.split()[0] for line in out.splitlines()[1:]] == ids[::-1]
    code, out, _ = run(capsys, "list", "--data-dir", d, "--controller", "pd-gravity", "--json")
    assert code == 0 and [r["id"] for r in json.loads(out)["runs"]] == [ids[2], ids[0]]
    code, out, _ = run(capsys, "list", "--data-dir", d, "--tag", "good", "--json")
    assert [r["id"] for r in json.loads(out)["runs"]] == [ids[1]]
    code, out, _ = run(capsys, "list", "--data-dir", d, "--outcome", "estop")
    assert code == 0 and "no runs" in out and "matching" in out
    code, out, _ = run(capsys, "list", "--data-dir", d, "--since", "2020-01-01", "--limit", "1", "--json")
    assert len(json.loads(out)["runs"]) == 1
    code, _, err = run(capsys, "list", "--data-dir", d, "--since", "last week")
    assert code == 2 and "since" in err


def test_show_and_unknown_id(data, capsys):
    """show: the run's figures (mm) and --json; an unknown id is one line naming it, exit 1."""
    d, ids = data
    code, out, _ = run(capsys, "show", ids[1], "--data-dir", d)
    assert code == 0 and "RMS       2.0000   2.0000   2.0000" in out and "tags: good" in out
    code, out, _ = run(capsys, "show", ids[1], "--data-dir", d, "--json")
    body = json.loads(out)
    assert body["id"] == ids[1] and body["errors"]["rms"] == pytest.approx([2e-3] * 3)
    for action in (["show", "r-nope"], ["export", "r-nope", "--csv", str(d) + "/x.csv"], ["compare", ids[0], "r-nope"],
                   ["rm", "r-nope"], ["tag", "r-nope", "x"], ["note", "r-nope", "x"], ["pin", "r-nope"]):
        code, out, err = run(capsys, *action, "--data-dir", d, "--json")
        assert code == 1 and "r-nope" in err and json.loads(out)["reason"] == "not_found", action


def test_export_csv_and_parquet(data, capsys, tmp_path):
    """export --csv / --parquet write the run exactly."""
    d, ids = data
    code, out, _ = run(capsys, "export", ids[0], "--csv", str(tmp_path / "r.csv"), "--data-dir", d, "--json")
    assert code == 0 and json.loads(out)["samples"] == 300
    code, _, _ = run(capsys, "export", ids[0], "--parquet", str(tmp_path / "r.parquet"), "--data-dir", d)
    original = read_run(Catalog(d).get(ids[0]).path).records
    assert read_csv_run(tmp_path / "r.csv").records.tobytes() == original.tobytes()
    assert read_run(tmp_path / "r.parquet").records.tobytes() == original.tobytes()
    code, _, err = run(capsys, "export", ids[0], "--csv", str(tmp_path / "no" / "r.csv"), "--data-dir", d)
    assert code == 2 and "does not exist" in err


def test_compare(data, capsys):
    """compare: the table side by side; --json rows; one id is refused."""
    d, ids = data
    code, out, _ = run(capsys, "compare", ids[0], ids[2], "--data-dir", d)
    assert code == 0 and ids[0] in out and ids[2] in out
    assert next(line for line in out.splitlines() if line.startswith("RMS s3")).split()[-2:] == ["1", "4"]
    code, out, _ = run(capsys, "compare", *ids, "--data-dir", d, "--json")
    body = json.loads(out)
    assert [r["id"] for r in body["runs"]] == ids and body["rows"][0]["unit"] == "mm"
    code, _, err = run(capsys, "compare", ids[0], "--data-dir", d)
    assert code == 2 and "2 or more" in err


def test_tag_note_pin_unpin_rm(data, capsys):
    """tag adds (and --remove removes) tags, note sets the note, pin/unpin, rm removes row and file."""
    d, ids = data
    code, out, _ = run(capsys, "tag", ids[0], "a", "b", "--data-dir", d, "--json")
    assert code == 0 and json.loads(out)["tags"] == ["a", "b"]
    code, out, _ = run(capsys, "tag", ids[0], "a", "--remove", "--data-dir", d, "--json")
    assert json.loads(out)["tags"] == ["b"]
    code, out, _ = run(capsys, "note", ids[0], "kp too high", "--data-dir", d, "--json")
    assert json.loads(out)["note"] == "kp too high"
    code, out, _ = run(capsys, "pin", ids[0], "--data-dir", d, "--json")
    assert json.loads(out)["pinned"] is True
    code, out, _ = run(capsys, "unpin", ids[0], "--data-dir", d, "--json")
    assert json.loads(out)["pinned"] is False
    path = Catalog(d).get(ids[1]).path
    code, out, _ = run(capsys, "rm", ids[1], ids[2], "--data-dir", d, "--json")
    assert code == 0 and json.loads(out)["removed"] == [ids[1], ids[2]]
    code, out, _ = run(capsys, "list", "--data-dir", d, "--json")
    assert [r["id"] for r in json.loads(out)["runs"]] == [ids[0]]
    assert not Path(path).exists()


def test_data_dir_defaults_to_the_environment(data, capsys, monkeypatch):
    """Without --data-dir the catalog of $PRS3_DATA_DIR is read."""
    d, ids = data
    monkeypatch.setenv("PRS3_DATA_DIR", d)
    code, out, _ = run(capsys, "list", "--json")
    assert code == 0 and json.loads(out)["catalog"].startswith(d)
    assert [r["id"] for r in json.loads(out)["runs"]] == ids[::-1]


def test_experiment_runs_go_into_the_catalog(tmp_path, capsys):
    """prs3 experiment adds its logs (kind experiment, tagged, one trajectory key for every law)."""
    d = str(tmp_path / "data")
    code = main(["experiment", "tracking", "--model-source", "nominal", "--duration", "0.3", "--controllers",
                 "pd-g,pid", "--out", str(tmp_path / "out"), "--data-dir", d, "--json"])
    body = json.loads(capsys.readouterr().out)
    assert code == 0 and len(body["catalog"]) == 2
    entries = [Catalog(d).get(i) for i in body["catalog"]]
    assert {e.kind for e in entries} == {"experiment"} and {e.controller for e in entries} == {"pd-g", "pid"}
    assert entries[0].tags == ("experiment:tracking",) and entries[0].errors is not None
    assert entries[0].trajectory_key and entries[0].trajectory_key == entries[1].trajectory_key
    assert sorted(e.path for e in entries) == sorted(body["files"]["logs"])


def test_identification_runs_go_into_the_catalog(tmp_path):
    """prs3 identify's excitation and validation runs become run files of kind identification."""
    import argparse

    from server.cli.identify import _catalogue
    from server.control.runtime.runner import RunLog

    n = 200
    z = np.zeros((n, 3))
    log = RunLog(t=np.arange(n) * 1e-3, reference=z + 0.2, reference_velocity=z, sliders=z + 0.2001, velocity=z,
                 pose=z, forces=z, volts=z, saturated=np.zeros((n, 3), bool), counts=np.zeros((n, 3), np.int64),
                 fk_iterations=np.zeros(n, np.int64), compute_us=np.zeros(n), controller="Paden-Panja",
                 period=1e-3, meta={"controller": "paden-panja"})

    class Result:
        def __init__(self) -> None:
            self.runs = {"excitation": log, "validation": log}
            self.settings = {"seed": 0, "periods": 1, "harmonics": 6, "base_frequency_hz": 0.4, "period_s": 1e-3}

    d = str(tmp_path / "data")
    ids, problem = _catalogue(argparse.Namespace(data_dir=d), Result(), tmp_path / "model.toml")
    assert problem == "" and len(ids) == 2
    entries = [Catalog(d).get(i) for i in ids]
    assert [e.kind for e in entries] == ["identification"] * 2 and entries[0].samples == n
    assert "excitation" in entries[0].trajectory and entries[0].trajectory_key != entries[1].trajectory_key
    assert entries[0].errors.rms == pytest.approx((1e-4,) * 3)
