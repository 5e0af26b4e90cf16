"""The SB3 cross-check script end to end at a tiny budget: SB3's SAC trains on the card's task and the harness
evaluates it into a result file beside ours (the 40k-step runs are on the leaderboard)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fixture_bench.cards import load_card
from fixture_bench.results.store import validate_harness_result as validate_result
from fixture_bench.learners.sac import SACConfig

REPO = Path(__file__).resolve().parents[1]
TINY = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"


def test_sb3_sac_tiny_run_writes_a_harness_result(tmp_path):
    cards = tmp_path / "cards"
    cards.mkdir()
    card = cards / "peg_insertion.toml"
    card.write_text((REPO / "tasks" / "peg_insertion.toml").read_text() + TINY)
    res = tmp_path / "results"
    out = subprocess.run([sys.executable, str(REPO / "studies" / "sb3_crosscheck.py"), "--task", str(card), "--seed", "1",
                          "--total-timesteps", "1100", "--profile", "tiny", "--eval-num-envs", "1", "--results-dir", str(res),
                          "--models-dir", str(tmp_path / "models")], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    path = res / "peg_insertion" / "sb3-sac__optimal__tiny__seed1.json"
    r = validate_result(json.loads(path.read_text()), str(path))
    assert (r["learner"], r["condition"], r["env_steps"], r["finished"]) == ("sb3-sac", "optimal", 1100, False)
    hyper = r["training"]["hyperparameters"]
    assert r["training"]["library"] == "stable-baselines3" and hyper["gamma"] == 0.8
    # SB3's "auto" would start the temperature at 1.0; ours starts at SACConfig.init_alpha
    assert hyper["ent_coef"] == f"auto_{SACConfig.init_alpha}"
    # the peg card's SAC runs two updates per env step, and so does SB3's here
    assert (hyper["train_freq"], hyper["gradient_steps"]) == (1, 2)
    assert r["training_wall_time_s"] > 0 and r["curve"][0]["episodes"] == 2
    assert (tmp_path / "models" / "peg_insertion__sb3-sac__optimal__seed1" / "model.zip").is_file()


def test_sb3_hyperparameters_follow_the_card_and_the_utd_override(load_script):
    mod = load_script("sb3_crosscheck")
    peg, shallow = load_card("peg_insertion"), load_card("shallow_insertion")
    h = mod.sb3_hyperparameters(peg)
    assert (h["train_freq"], h["gradient_steps"]) == (1, int(peg.learners["sac"]["utd_ratio"]))
    assert (h["gamma"], h["batch_size"], h["policy_kwargs"]) == (SACConfig.gamma, SACConfig.batch_size, {"net_arch": [256, 256]})
    assert h["n_steps"] == SACConfig.n_step  # SB3's n-step returns (NStepReplayBuffer), as ours
    assert h["target_entropy"] == "auto" and SACConfig.target_entropy_per_dim == -1.0  # SB3's auto is -|A|, as ours
    # shallow insertion's card keeps SACConfig's 0.5: one update every 2 env steps (its committed SB3 runs)
    h = mod.sb3_hyperparameters(shallow)
    assert (h["train_freq"], h["gradient_steps"]) == (2, 1)
    h = mod.sb3_hyperparameters(peg, utd_ratio=0.5)
    assert (h["train_freq"], h["gradient_steps"]) == (2, 1)
    for bad in (0.3, 1.5, 0.0, float("nan")):
        with pytest.raises(ValueError, match="utd_ratio"):
            mod.sb3_hyperparameters(peg, utd_ratio=bad)
