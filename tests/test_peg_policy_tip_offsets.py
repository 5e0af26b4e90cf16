"""scripts/peg_policy_tip_offsets.py on a tiny SAC run's checkpoint: its numbers agree with each other and with the
peg's dense reward (1 - tanh(20 |tip - entrance|) above the hole, where the insertion term is 0)."""

from __future__ import annotations

import math

import pytest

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
    with pytest.raises(SystemExit):
        mod.main([str(tiny_sac_checkpoint), "--episodes", "0"])
