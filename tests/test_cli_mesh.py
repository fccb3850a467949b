"""lom mesh: a pose log becomes an animation under the limits the API keeps."""

import json

from pygltflib import GLTF2
from typer.testing import CliRunner

from api.cli import app

runner = CliRunner()


def _log(tmp_path, *samples):
    path = tmp_path / "poses.jsonl"
    path.write_text("".join(json.dumps(s) + "\n" for s in samples))
    return path


def test_a_log_within_the_limits_is_animated(cli_db, tmp_path):
    assert runner.invoke(app, ["seed", "elma"]).exit_code == 0
    log = _log(
        tmp_path,
        {"t": 0.5, "node": "elma-leg-l1", "joints": {"alpha": 10}},
        {"t": 0.0, "node": "elma-leg-l1", "joints": {"alpha": -10}},
    )
    out = tmp_path / "walk.glb"
    made = runner.invoke(app, ["mesh", "animate", str(log), "--out", str(out)])
    assert made.exit_code == 0, made.output
    assert GLTF2.load_binary(str(out)).animations


def test_a_joint_past_its_limit_is_refused_as_the_api_refuses_it(cli_db, tmp_path):
    assert runner.invoke(app, ["seed", "elma"]).exit_code == 0
    log = _log(
        tmp_path,
        {"t": 0.0, "node": "elma-leg-l1", "joints": {"alpha": 0}},
        {"t": 0.1, "node": "elma-leg-l1", "joints": {"alpha": 90}},
    )
    out = tmp_path / "walk.glb"
    refused = runner.invoke(app, ["mesh", "animate", str(log), "--out", str(out)])
    assert refused.exit_code == 1
    assert "samples[1].joints.alpha" in refused.output
    assert not out.exists()
