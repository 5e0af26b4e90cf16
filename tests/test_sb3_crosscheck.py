"""The SB3 cross-check script end to end at a tiny budget: SB3's SAC trains on the card's task and the harness
evaluates it into a result file beside ours (the 40k-step runs are on the leaderboard)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from fixture_bench.harness.results import validate_result
from fixture_bench.learners.sac import SACConfig

REPO = Path(__file__).resolve().parents[1]
TINY = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"


def test_sb3_sac_tiny_run_writes_a_harness_result(tmp_path):
    cards = tmp_path / "cards"
    cards.mkdir()
    card = cards / "peg_insertion.toml"
    card.write_text((REPO / "tasks" / "peg_insertion.toml").read_text() + TINY)
    res = tmp_path / "results"
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "sb3_crosscheck.py"), "--task", str(card), "--seed", "1",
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
    assert r["training_wall_time_s"] > 0 and r["curve"][0]["episodes"] == 2
    assert (tmp_path / "models" / "peg_insertion__sb3-sac__optimal__seed1" / "model.zip").is_file()
