"""scripts/policy_on_funnel_seeds.py on a tiny SAC run's checkpoint: one outcome per seed, a count that matches them,
and an untrained policy that does not insert the peg."""

from __future__ import annotations

import pytest

from fixture_bench.learners.sac import SACConfig
from fixture_bench.learners.sac import train as sac_train

pytestmark = pytest.mark.timeout(240)


def test_an_untrained_checkpoint_on_the_funnel_seeds(tmp_path, load_script, capsys):
    cfg = SACConfig(num_envs=1, total_timesteps=40, learning_starts=30, batch_size=8, utd_ratio=1.0,
                    checkpoint_interval_steps=40, log_interval_steps=20, runs_dir=tmp_path, run_name="tiny",
                    env_kwargs={"max_episode_steps": 20})
    sac_train(cfg)
    capsys.readouterr()  # the run's progress lines
    mod = load_script("policy_on_funnel_seeds")
    ckpt = str(tmp_path / "tiny" / "checkpoints" / "step_00000040.pt")
    out = mod.main([ckpt, "--fixture", "optimal", "--first-seed", "1000", "--seeds", "2"])
    assert (out["k"], out["n"], out["first_success_step"]) == (0, 2, [None, None])  # 40 steps of training insert nothing
    assert out["ci95"][0] == 0.0 and 0.0 < out["ci95"][1] < 1.0
    printed = capsys.readouterr().out
    assert "seeds 1000..1001: success_once 0/2 = 0.00" in printed and "steps to success" not in printed
    with pytest.raises(SystemExit):
        mod.main([ckpt, "--seeds", "0"])
