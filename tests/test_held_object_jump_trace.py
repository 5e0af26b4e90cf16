"""studies/held_object_jump_trace.py: the classes as a table, bad arguments, and two recorded wrench jumps of a
committed robustness run re-run to the recorded speed, one of each class."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(300)

RUN = Path(__file__).resolve().parents[1] / "leaderboards/results/robustness/20261225T135036Z_cpu-2core.json"


@pytest.mark.parametrize("before,after,gap,tcp,kind", [
    (8.0, 0.3, 0.0025, 0.27, "twist_snap"),
    (-12.7, -5.2, 0.0039, 0.01, "twist_snap"),
    (8.0, 0.3, 0.0005, 0.27, "other"),       # turned back, but the fingers never opened: not the pads' snap
    (3.2, -5.4, 0.0009, 0.25, "other"),      # overshoots past zero: |turn| grew
    (1.0, -1.9, 0.0, 1.31, "hand_fast"),
    (8.0, 0.3, 0.0005, 1.2, "hand_fast"),
], ids=["snap", "snap_negative_turn", "no_gap_opening", "turn_grew", "hand_fast", "hand_fast_without_opening"])
def test_classify(before, after, gap, tcp, kind, load_script):
    assert load_script("held_object_jump_trace").classify(before, after, gap, tcp) == kind


@pytest.mark.parametrize("args,message", [
    (["--run", "no/such.json"], "no such file"),
    (["--run", str(RUN), "--limit", "0"], "--limit must be >= 1, got 0"),
    (["--run", str(RUN), "--episodes", "1000"], r"--episodes \[1000\]: the run has episodes 0..999"),
], ids=["missing_file", "zero_limit", "episode_out_of_range"])
def test_bad_arguments(args, message, load_script, tmp_path):
    mod = load_script("held_object_jump_trace")
    with pytest.raises(SystemExit, match=message):
        mod.main([*args, "--json-out", str(tmp_path / "out.json")])
    assert not (tmp_path / "out.json").exists()


def test_not_a_robustness_result(load_script, tmp_path):
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"kind": "funnel"}))
    with pytest.raises(SystemExit, match="is not a robustness result"):
        load_script("held_object_jump_trace").main(["--run", str(other)])


def test_recorded_jumps_reproduce_and_classify(load_script, tmp_path):
    mod = load_script("held_object_jump_trace")
    out = tmp_path / "trace.json"
    # 127: the wrench turned 8 degrees about the TCP's z in the pinch, snapped back; 463: the hand itself at 1.3 m/s
    assert mod.main(["--run", str(RUN), "--episodes", "127", "463", "--json-out", str(out)]) == 0
    rows = {r["episode"]: r for r in json.loads(out.read_text())["rows"]}
    recorded = {v["episode"]: v["displacement_speed_m_s"] for v in json.loads(RUN.read_text())["violations"]
                if v["check"] == "physics_step_too_fast"}
    for e, kind in ((127, "twist_snap"), (463, "hand_fast")):
        r = rows[e]
        assert r["reproduced"] and r["speed_m_s"] == pytest.approx(recorded[e], abs=5e-4)
        assert r["kind"] == kind
        assert [v["check"] for v in r["violations_now"]].count("physics_step_too_fast") == 1
    assert rows[127]["gap_opened_before_m"] > 0.001 and abs(rows[127]["turn_in_grasp_after_deg"][2]) < 1.0
    assert rows[463]["tcp_speed_m_s"] > 1.0
