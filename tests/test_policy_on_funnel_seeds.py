"""studies/policy_on_funnel_seeds.py on a tiny SAC run's checkpoint: one outcome per seed, a count that matches them,
and an untrained policy that does not insert the peg."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.timeout(240)


def test_an_untrained_checkpoint_on_the_funnel_seeds(tiny_sac_checkpoint, load_script, capsys):
    mod = load_script("policy_on_funnel_seeds")
    ckpt = str(tiny_sac_checkpoint)
    out = mod.main([ckpt, "--fixture", "optimal", "--first-seed", "1000", "--seeds", "2"])
    assert (out["k"], out["n"], out["first_success_step"]) == (0, 2, [None, None])  # 40 steps of training insert nothing
    assert out["ci95"][0] == 0.0 and 0.0 < out["ci95"][1] < 1.0
    printed = capsys.readouterr().out
    assert "seeds 1000..1001: success_once 0/2 = 0.00" in printed and "steps to success" not in printed
    with pytest.raises(SystemExit):
        mod.main([ckpt, "--seeds", "0"])
