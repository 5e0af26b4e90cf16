"""Outside code running the tasks and entering the leaderboard: ``gym.make("fixture_bench:<ID>")`` in a process that
never imported fixture-bench (gymnasium's module:ID form, as ManiSkill's own baselines call ``gym.make(env_id)``),
the observations an outside policy is given, and ``examples/sb3_sac.py`` trained at a tiny budget, entered with
``fixture-bench evaluate --policy`` and shown as an *outside* row of a leaderboard (docs/submit.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fixture_bench.cards import load_card
from fixture_bench.results.store import validate_harness_result as validate_result

pytestmark = pytest.mark.timeout(300)
REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}

FRESH = r"""
import sys
import gymnasium as gym
assert "fixture_bench" not in sys.modules
env = gym.make("fixture_bench:FixturePegInsertion-v2", num_envs=1, obs_mode="state", sim_backend="physx_cpu",
               render_backend="cpu", fixture="optimal")
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
import json
import fixture_bench
print(json.dumps({"obs_shape": list(obs.shape), "imported": "fixture_bench" in sys.modules,
                  "unregistered": [i for i in fixture_bench.TASK_IDS if i not in gym.registry]}))
"""


def test_gym_make_with_the_module_prefix_in_a_fresh_process():
    # gymnasium imports the module before the ID: nothing of ours was imported, and every task is registered after
    out = subprocess.run([sys.executable, "-c", FRESH], capture_output=True, text=True, timeout=240, env=ENV, cwd="/")
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["obs_shape"][0] == 1 and got["imported"] and got["unregistered"] == []


def test_maniskills_own_demo_script_runs_a_task_by_its_prefixed_id():
    # ManiSkill's random-action demo calls gym.make(args.env_id, ...) and has never heard of fixture-bench
    out = subprocess.run([sys.executable, "-m", "mani_skill.examples.demo_random_action", "-e",
                          "fixture_bench:FixturePegInsertion-v2", "-b", "cpu", "-rb", "cpu", "-o", "state",
                          "--render-mode", "none", "-s", "0"], capture_output=True, text=True, timeout=240, env=ENV, cwd="/")
    assert out.returncode == 0, out.stderr[-3000:]
    # it stepped random actions until the episode ended: the task's 100-step time limit
    assert "Action space Box(-1.0, 1.0, (3,), float32)" in out.stdout
    steps = out.stdout.count("truncated tensor(")
    assert steps == load_card("peg_insertion").max_episode_steps and out.stdout.count("truncated tensor([True])") == 1


def test_a_numpy_policy_sees_make_single_env_observations():
    # the interface docs/submit.md promises: each row of the batch is make_single_env's observation of that episode
    from fixture_bench.harness.evaluate import CheckedPolicy, Evaluator
    from fixture_bench.vector.single_env import make_single_env

    card = load_card("peg_insertion")
    seen = []
    env = make_single_env(card.env_id, obs_mode="state", max_episode_steps=card.max_episode_steps,
                          **card.condition_kwargs("optimal"))
    try:
        single, _ = env.reset(seed=card.evaluation_seeds[0])
        act_dim, = env.action_space.shape
    finally:
        env.close()

    def policy(obs):
        seen.append(obs.copy())
        return np.zeros((obs.shape[0], act_dim), np.float32)

    with Evaluator(card, "optimal", num_envs=1) as ev:
        assert ev.envs.single_action_space.shape == (act_dim,)
        ev.run(CheckedPolicy(policy, "numpy", act_dim, "test"), 1)
    assert seen[0].dtype == np.float32 and seen[0].shape == (1, *single.shape)
    np.testing.assert_allclose(seen[0][0], single, rtol=1e-6, atol=1e-6)


TINY = '\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = "final"\n'


def test_sb3_sac_example_trains_enters_and_shows_on_a_leaderboard(tmp_path):
    pytest.importorskip("stable_baselines3", reason="examples/sb3_sac.py needs stable-baselines3 (the dev extra)")
    from fixture_bench.harness import leaderboard

    # the peg card with a checkpoint every 200 steps: 400 steps of training give 2 checkpoints
    card_path = tmp_path / "peg_insertion.toml"
    card_path.write_text((REPO / "tasks" / "peg_insertion.toml").read_text()
                         .replace("checkpoint_interval_steps = 500", "checkpoint_interval_steps = 200") + TINY)
    out = subprocess.run([sys.executable, "examples/sb3_sac.py", "--task", str(card_path), "--seed", "1",
                          "--total-timesteps", "400", "--out-dir", str(tmp_path / "runs")],
                         capture_output=True, text=True, timeout=240, env=ENV, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / "runs" / "peg_insertion__optimal__seed1"
    assert sorted(p.name for p in run.glob("*.zip")) == ["sb3_sac_200_steps.zip", "sb3_sac_400_steps.zip"]
    enter = out.stdout.strip().splitlines()[-1].split()
    assert enter[:2] == ["fixture-bench", "evaluate"]  # the line the example prints to enter its run

    meta = json.loads((run / "meta" / "training.json").read_text())
    settings = (run / "meta" / "settings.json").read_text()
    res = tmp_path / "results"
    out = subprocess.run([sys.executable, "-m", "fixture_bench.cli", "evaluate", "--task", str(card_path),
                          "--condition", "optimal", "--seed", "1", "--profile", "tiny", "--eval-num-envs", "1",
                          "--learner", "sb3-sac", "--policy", "examples.sb3_sac:load_policy", "--checkpoints", str(run),
                          "--learner-version", meta["version"], "--learner-settings", settings,
                          "--training-wall-time-s", str(meta["wall_time_s"]), "--results-dir", str(res)],
                         capture_output=True, text=True, timeout=240, env=ENV, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    path = res / "peg_insertion" / "sb3-sac__optimal__tiny__seed1.json"
    r = validate_result(json.loads(path.read_text()), str(path))
    assert r["source"] == "outside" and r["outside_learner"]["name"] == "sb3-sac"
    assert r["outside_learner"]["version"].startswith("stable-baselines3 ")
    assert r["outside_learner"]["settings"]["ent_coef"] == "auto_0.2"
    assert [row["step"] for row in r["curve"]] == [200, 400] and all(row["episodes"] == 2 for row in r["curve"])
    assert sorted(r["cross_evaluation"]) == ["none", "suboptimal"]
    assert [row["step"] for row in r["cross_evaluation"]["none"]] == [400]  # cross_evaluation = "final"
    assert (r["env_steps"], r["finished"]) == (400, False)
    assert set(r["training"]["checkpoint_files"]) == {"200", "400"}
    assert r["training_wall_time_s"] == pytest.approx(meta["wall_time_s"], abs=0.1)

    # the factory's policy acts as SB3's own model does on the normalized observation
    sys.path.insert(0, str(REPO))
    try:
        from examples.sb3_sac import load_policy
    finally:
        sys.path.remove(str(REPO))
    from stable_baselines3 import SAC

    zip_path = run / "sb3_sac_400_steps.zip"
    norm = np.load(run / "obs_norm" / "sb3_sac_400_steps.npz")
    obs = np.random.default_rng(0).normal(size=(3, norm["mean"].shape[0])).astype(np.float32)
    ours = load_policy(str(zip_path))(obs)
    model = SAC.load(zip_path, device="cpu")  # our own test file; SB3's load unpickles parts of it
    o = np.clip((obs - norm["mean"]) / np.sqrt(norm["var"] + norm["epsilon"]), -norm["clip_obs"], norm["clip_obs"])
    np.testing.assert_allclose(ours, model.predict(o.astype(np.float32), deterministic=True)[0], atol=1e-6)

    # a leaderboard rendered from the result shows the row as outside, with its version and settings
    leaderboard.regenerate(res, tmp_path / "lb", cards=(load_card(card_path),), accept_dirty=True)
    text = (tmp_path / "lb" / "README.md").read_text()
    row = next(ln for ln in text.splitlines() if ln.startswith("| sb3-sac"))
    assert row.startswith(f"| sb3-sac (outside: {meta['version']}) | optimal | tiny |")
    assert "ent_coef='auto_0.2'" in row
    board = json.loads((tmp_path / "lb" / "peg_insertion.json").read_text())
    e, = board["entries"]
    assert e["source"] == "outside" and e["outside_learner"] == {"name": "sb3-sac", "version": meta["version"]}


def test_builtin_entries_carry_no_source_and_a_mixed_row_is_refused():
    from fixture_bench.harness.leaderboard import source_of

    built = {"learner": "sac"}
    outside = {"source": "outside", "outside_learner": {"name": "x", "version": "1", "settings": {}}}
    assert source_of([built, {"source": "builtin"}]) == {}
    assert source_of([outside])["source"] == "outside"
    with pytest.raises(ValueError, match=r"the seeds of one row mix sources \['builtin', 'outside'\]"):
        source_of([built, outside])


@pytest.mark.parametrize("patch, message", [
    ({"source": "elsewhere"}, r"source='elsewhere' is not allowed; allowed: builtin, outside"),
    ({"source": "outside"}, r"outside_learner=None must be an object"),
    ({"source": "outside", "outside_learner": {"name": "x", "version": "1"}}, r"missing field 'settings'"),
], ids=["unknown-source", "outside-without-learner", "outside-without-settings"])
def test_a_result_file_with_a_bad_source_is_refused(patch, message):
    path = REPO / "leaderboards" / "results" / "peg_insertion" / "sac__optimal__quick__seed0.json"
    r = json.loads(path.read_text())
    assert "source" not in r  # the built-in rows stay as they were
    with pytest.raises(ValueError, match=message):
        validate_result({**r, **patch}, "x.json")
