"""``studies/learner_inner_calibration.py``: bad arguments are refused before any env, and a tiny round writes its
record with the optimal pose and R^f."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(240)


def _study():
    path = Path(__file__).resolve().parents[1] / "studies" / "learner_inner_calibration.py"
    spec = importlib.util.spec_from_file_location("learner_inner_calibration", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


BAD = [
    pytest.param(dict(layouts=[]), "layouts", id="no-layouts"),
    pytest.param(dict(layouts=[-1], seeds=[0]), "layouts", id="negative-layout"),
    pytest.param(dict(layouts=[1, 2], seeds=[0]), "one per layout", id="seeds-short"),
    pytest.param(dict(layouts=[1], seeds=[True]), "seeds", id="bool-seed"),
    pytest.param(dict(inner_steps=0), "inner_steps", id="zero-steps"),
    pytest.param(dict(learner="a3c"), "learner", id="unknown-learner"),
    pytest.param(dict(json_out="EXISTS"), "never overwritten", id="existing-record"),
]


@pytest.mark.parametrize("kwargs,match", BAD)
def test_bad_arguments_are_refused_before_any_env(tmp_path, kwargs, match):
    study = _study()
    if kwargs.get("json_out") == "EXISTS":
        (tmp_path / "r.json").write_text("{}")
        kwargs = {**kwargs, "json_out": tmp_path / "r.json"}
    cfg = study.CalibrationConfig(**{"json_out": tmp_path / "new.json", **kwargs})
    with pytest.raises(ValueError, match=match):
        study.main(cfg)
    assert not (tmp_path / "new.json").exists()


def test_a_tiny_round_writes_the_optimal_pose_and_its_reward(tmp_path):
    study = _study()
    out = tmp_path / "record.json"
    rows = study.main(study.CalibrationConfig(layouts=[4], seeds=[1000006], inner_steps=120, json_out=out))
    record = json.loads(out.read_text())
    assert record["study"] == "learner_inner_calibration" and record["rows"] == rows
    row = rows[0]
    assert len(row["optimal_pose_table"]) == 3 and 0.0 <= row["reward"] <= 1.0
    assert row["details"]["env_steps"] == 120 and row["episodes"] >= 1
