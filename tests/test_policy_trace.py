"""scripts/policy_trace.py on a tiny SAC run's checkpoint: every step of every episode traced, the summary's medians
and percentiles those of the traces, the TCP's height that of the env, and a missing info key named with the allowed
ones."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(240)


def test_policy_trace_of_an_untrained_checkpoint(tiny_sac_checkpoint, load_script, capsys, tmp_path):
    mod = load_script("policy_trace")
    out_file = tmp_path / "trace.json"
    args = [str(tiny_sac_checkpoint), "--fixture", "optimal", "--keys", "reference_distance", "--episodes", "3",
            "--steps", "100", "1", "50", "--out", str(out_file)]
    out = mod.main(args)
    episodes = out["episodes"]
    assert [ep["seed"] for ep in episodes] == [10000, 10001, 10002]
    assert all(len(ep["steps"]) == 100 and ep["first_success"] is None for ep in episodes)  # the card's 100 steps
    assert all(len(s["action"]) == 3 and all(abs(x) <= 1 for x in s["action"]) for ep in episodes for s in ep["steps"])
    assert [r["step"] for r in out["summary"]] == [1, 50, 100]
    for r in out["summary"]:
        for key in ("reference_distance", mod.TCP_KEY):
            values = [ep["steps"][r["step"] - 1][key] for ep in episodes]
            assert r[key] == pytest.approx(tuple(np.percentile(values, [50, 10, 90])))
            assert r[key][1] <= r[key][0] <= r[key][2]
        assert r["episodes"] == 3
    # the peg starts above the box: the TCP is higher than the hole's entrance at the first step
    assert all(ep["steps"][0][mod.TCP_KEY] > 0 for ep in episodes)
    # distances move: the trace is of steps, not of one state repeated
    assert len({s["reference_distance"] for s in episodes[0]["steps"]}) > 10
    printed = capsys.readouterr().out
    assert "success_once 0/3" in printed and "reference_distance median [p10, p90]" in printed
    assert json.loads(out_file.read_text())["summary"] == json.loads(json.dumps(out["summary"]))
    with pytest.raises(FileExistsError):
        mod.main(args)  # the JSON is not silently overwritten
    with pytest.raises(ValueError, match=r"no per-step info \['bolt_angle_deg'\]; its scalar entries: .*reference_distance"):
        mod.main([str(tiny_sac_checkpoint), "--keys", "bolt_angle_deg", "--episodes", "1"])
    with pytest.raises(SystemExit):
        mod.main([str(tiny_sac_checkpoint), "--keys", "reference_distance", "--steps", "0"])
