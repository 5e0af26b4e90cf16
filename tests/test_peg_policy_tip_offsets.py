"""studies/peg_policy_tip_offsets.py on a tiny SAC run's checkpoint: its numbers agree with each other and with the
peg's dense reward (1 - tanh(20 |tip - entrance|) above the hole, where the insertion term is 0), and its grasp
measure holds in free air and reads hand-made poses right."""

from __future__ import annotations

import math

import pytest
import torch

pytestmark = pytest.mark.timeout(240)


def test_tip_offsets_of_a_checkpoint_match_the_dense_reward(tiny_sac_checkpoint, load_script, capsys):
    mod = load_script("peg_policy_tip_offsets")
    rows = mod.main([str(tiny_sac_checkpoint), "--episodes", "2", "--steps", "1", "3"])
    assert [(r["seed"], r["step"]) for r in rows] == [(10000, 1), (10000, 3), (10001, 1), (10001, 3)]
    assert len(capsys.readouterr().out.splitlines()) == 1 + len(rows)
    for r in rows:
        x, y, z = r["offset_mm"]
        assert r["axis_mm"] == pytest.approx(math.hypot(x, y), abs=0.11) and r["depth_mm"] == pytest.approx(-z, abs=0.11)
        assert r["depth_mm"] < 0, "an untrained policy's peg does not start in the hole"
        assert r["reward"] == pytest.approx(1 - math.tanh(20 * math.dist((x, y, z), (0.0, 0.0, 0.0)) / 1000), abs=0.01)
        # in free air the fingers only settle (about 1-1.5 mm and 2-3 degrees under a zero action)
        assert 0 <= r["grasp_shift_mm"] < 5 and 0 <= r["grasp_tilt_deg"] < 10, r
        assert r["grasp_max_shift_mm"] >= r["grasp_shift_mm"] and r["grasp_max_tilt_deg"] >= r["grasp_tilt_deg"]
        assert r["success_once"] is False
    with pytest.raises(SystemExit):
        mod.main([str(tiny_sac_checkpoint), "--episodes", "0"])


def test_grasp_change_of_hand_made_poses(load_script):
    from mani_skill.utils.structs.pose import Pose

    mod = load_script("peg_policy_tip_offsets")
    start = Pose.create_from_pq(torch.tensor([[0.0, 0.0, 0.02]]), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    half = math.radians(30) / 2  # 30 degrees about x tilts the peg's axis (z) by 30 degrees
    now = Pose.create_from_pq(torch.tensor([[0.003, 0.0, 0.02]]), torch.tensor([[math.cos(half), math.sin(half), 0.0, 0.0]]))
    shift_mm, tilt_deg = mod._grasp_change(start, now)
    assert shift_mm == pytest.approx(3.0, abs=1e-4) and tilt_deg == pytest.approx(30.0, abs=1e-3)
    spin = Pose.create_from_pq(start.p, torch.tensor([[math.cos(half), 0.0, 0.0, math.sin(half)]]))
    assert mod._grasp_change(start, spin) == pytest.approx((0.0, 0.0), abs=1e-3), "a spin about the peg's own axis tilts nothing"
