"""The fixture-removal curriculum: the card's [removal] table, the schedule and the field's fade as the task applies
them, and a tiny removal run through the harness (train with the optimal fixture, then remove it)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import list_cards, load_card, load_card_file
from fixture_bench.scene.fixtures import StepwiseRetreat
from fixture_bench.harness.removal import VARIANTS, distance_at, schedule_for, variant_env_kwargs
from fixture_bench.results.store import validate_harness_result as validate_result
from fixture_bench.scene.potential_field import FieldFade

REPO = Path(__file__).resolve().parents[1]
PEG_CARD = REPO / "tasks" / "peg_insertion.toml"
TINY = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"


def test_peg_card_removal_protocol():
    r = load_card("peg_insertion").removal
    # the paper's 1 cm every 2k steps, to 5 cm, then 10k more
    assert (r.step_m, r.interval_steps, r.distance_m, r.after_steps) == (0.01, 2000, 0.05, 10000)
    assert (r.retreats, r.removal_steps, r.total_steps) == (5, 10000, 20000)
    assert [distance_at(r, s) for s in (0, 1999, 2000, 9999, 10000, 20000)] == pytest.approx([0, 0, 0.01, 0.04, 0.05, 0.05])


@pytest.mark.parametrize("edit, pattern", [
    (("step_m = 0.01", "step_m = -0.01"), r"step_m must be a positive number"),
    (("fade_steps = 5000", "fade_steps = 50000"), r"fade_steps=50000 must not exceed after_steps=10000"),
    (('evaluation_condition = "removed"', 'evaluation_condition = "optimal"'), r"must have physical_fixture = false"),
    (('evaluation_condition_field = "removed_field"', 'evaluation_condition_field = "removed"'), r"potential_field = true"),
    (("speed_m_per_s = 0.02\n", "speed_m_per_s = 0.02\nsped = 1\n"), r"unknown key\(s\) \['sped'\]"),
], ids=["negative-step", "fade-too-long", "eval-with-fixture", "field-eval-without-field", "unknown-key"])
def test_bad_removal_table_raises(tmp_path, edit, pattern):
    text = PEG_CARD.read_text()
    assert edit[0] in text
    p = tmp_path / "peg_insertion.toml"
    p.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ValueError, match=pattern):
        load_card_file(p)


def test_variant_env_kwargs_and_per_env_schedule():
    r = load_card("peg_insertion").removal
    kw = variant_env_kwargs("removal", r, 2)
    # two envs, each counting its own control steps: a retreat every 1000 steps of each = every 2000 training steps
    assert kw == {"fixture_schedule": StepwiseRetreat(0.01, 1000, 0.05, 0.02, remove_at_end=True), "potential_field": False}
    assert variant_env_kwargs("removal+pf", r, 2)["potential_field"] is True
    # the field trained with is the card's evaluation field's; "removal" has none
    assert variant_env_kwargs("removal+pf", r, 2, {"influence_m": 0.003})["field_config"] == {"influence_m": 0.003}
    assert "field_config" not in variant_env_kwargs("removal", r, 2, {"influence_m": 0.003})
    fade = variant_env_kwargs("removal+pf-fade", r, 2)["field_fade"]
    assert fade == FieldFade(start_steps=5000, duration_steps=2500)
    assert set(VARIANTS) == {"removal", "removal+pf", "removal+pf-fade"}
    with pytest.raises(ValueError, match=r"unknown removal variant 'removal\+field'"):
        variant_env_kwargs("removal+field", r, 2)
    with pytest.raises(ValueError, match="must be a multiple of num_envs=3"):
        schedule_for(r, 3)


def test_field_fade_gain():
    f = FieldFade(start_steps=10, duration_steps=4)
    got = f.gain(torch.tensor([0, 10, 11, 12, 14, 100]))
    assert got.tolist() == pytest.approx([1.0, 1.0, 0.75, 0.5, 0.0, 0.0])
    for bad in (dict(start_steps=-1, duration_steps=1), dict(start_steps=0, duration_steps=0), dict(start_steps=1.5, duration_steps=2)):
        with pytest.raises(ValueError, match="FieldFade"):
            FieldFade(**bad)


def test_the_task_fades_the_field_along_its_schedule():
    env = gym.make("FixturePegInsertion-v2", num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   fixture="optimal", potential_field=True, fixture_schedule=StepwiseRetreat(0.01, 3, 0.02, 0.2),
                   field_fade=FieldFade(start_steps=6, duration_steps=4))
    try:
        u = env.unwrapped
        env.reset(seed=0)
        field0 = u.field_pose.clone()
        gains = []
        for _ in range(12):
            env.step(torch.zeros(env.action_space.shape))
            gains.append(round(float(u._field_gain_scale[0]), 3))
        # the gain after each step's schedule count 1..12: full until 6, then down by 1/4 a step
        assert gains == pytest.approx([1, 1, 1, 1, 1, 1, 0.75, 0.5, 0.25, 0, 0, 0])
        # the fixture retreated 2 cm on its schedule (at 20 cm/s: each 1 cm within a control step); the field stayed
        assert torch.equal(u.field_pose, field0)
        dims = list(u.fixture_spec.parameterization.translation_dims)
        moved = torch.linalg.norm(u.fixture_pose[:, dims] - field0[:, dims], dim=-1)
        assert float(moved[0]) == pytest.approx(0.02, abs=1e-4)
    finally:
        env.close()
    with pytest.raises(ValueError, match="field_fade fades the potential field along the fixture schedule"):
        gym.make("FixturePegInsertion-v2", num_envs=1, sim_backend="physx_cpu", render_backend="cpu", potential_field=True,
                 field_fade=FieldFade(1, 1))


def _fb(*args: str, timeout: int = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("fixture-bench")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout,
                          env=None if env is None else {**os.environ, **env})


def test_tiny_removal_run_through_the_harness(tmp_path):
    """SAC with the optimal wall for 200 steps, then removal+pf on a compressed schedule (5 retreats of 1 cm every
    40 steps, 60 more): the run starts from the first run's buffer, the result is the harness's."""
    cards = tmp_path / "cards"
    cards.mkdir()
    card = cards / "peg_insertion.toml"
    card.write_text(PEG_CARD.read_text() + TINY)
    runs, res = tmp_path / "runs", tmp_path / "results"
    train = _fb("train", "--task", str(card), "--learner", "sac", "--condition", "optimal", "--seed", "1", "--profile", "tiny",
                "--runs-dir", str(runs), "--training-steps", "200", "--checkpoint-interval-steps", "200",
                "--learner-args", "--learning-starts 100 --batch-size 64", "--no-evaluate")
    assert train.returncode == 0, train.stderr[-3000:]
    src = runs / "peg_insertion__sac__optimal__seed1"
    args = ["removal", "--task", str(card), "--from-run", str(src), "--variant", "removal+pf", "--profile", "tiny",
            "--interval-steps", "40", "--after-steps", "60", "--fade-steps", "20", "--checkpoint-interval-steps", "130",
            "--num-envs", "2", "--eval-num-envs", "1", "--track", "--runs-dir", str(runs), "--results-dir", str(res)]
    # --track offline, W&B's own folders in tmp: no network, nothing outside tmp_path
    wandb_env = {"WANDB_MODE": "offline", **{v: str(tmp_path / "wandb_home") for v in
                                             ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR")}}
    out = _fb(*args, env=wandb_env)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    path = res / "peg_insertion" / "sac__removal+pf__tiny__seed1.json"
    r = validate_result(json.loads(path.read_text()), str(path))
    assert (r["learner"], r["condition"], r["seed"], r["env_steps"], r["finished"]) == ("sac", "removal+pf", 1, 260, False)
    # step 0 is the policy it started from, in the same world
    assert [row["step"] for row in r["curve"]] == [0, 130, 260]
    assert [row["fixture_distance_m"] for row in r["curve"]] == pytest.approx([0.0, 0.03, 0.05])
    assert r["training"]["start_checkpoint"] == str(src / "checkpoints" / "step_00000200.pt")
    assert r["training"]["evaluated_in"] == "removed_field" and r["training"]["removal"]["interval_steps"] == 40
    cfg = json.loads((runs / "peg_insertion__sac__removal+pf__seed1" / "config.json").read_text())
    assert cfg["init_from"] == str(src / "resume.pt") and cfg["env_kwargs"]["potential_field"] is True
    assert cfg["env_kwargs"]["field_config"] == {"model": "barrier"}  # the card's removed_field condition's
    assert "StepwiseRetreat(step_m=0.01, interval_steps=20" in cfg["env_kwargs"]["fixture_schedule"]
    # the first run's 200 transitions came along: the new run's buffer holds them and its own 260
    resume = torch.load(runs / "peg_insertion__sac__removal+pf__seed1" / "resume.pt", map_location="cpu", weights_only=True)
    assert resume["replay_buffer"]["actions"].shape[0] == 460
    # --track: the removal run's W&B run, in its folder, has its training rows and its evaluation with the distance
    from fixture_bench.learners.tracking import read_offline_run

    (offline,) = (runs / "peg_insertion__sac__removal+pf__seed1" / "wandb").glob("offline-run-*")
    tracked = read_offline_run(offline)
    evals = [h for h in tracked["history"] if "eval/success_once" in h]
    assert [h["global_step"] for h in evals] == [0, 130, 260]
    assert [h["eval/fixture_distance_m"] for h in evals] == pytest.approx([0.0, 0.03, 0.05])
    assert [h["eval/success_once"] for h in evals] == pytest.approx([row["success_once"] for row in r["curve"]])
    assert any("train/steps_per_s" in h for h in tracked["history"])
    assert tracked["config"]["harness"]["variant"] == "removal+pf" and tracked["config"]["learner"]["init_from"]
    # the result exists: a second run refuses before any training
    again = _fb(*args[:-4], "--runs-dir", str(tmp_path / "runs2"), "--results-dir", str(res))
    assert again.returncode == 2 and "refusing to overwrite the existing result file" in again.stderr
    assert not (tmp_path / "runs2").exists()
    bad = _fb("removal", "--task", str(card), "--from-run", str(tmp_path), "--variant", "removal")
    assert bad.returncode == 2 and "is not a finished training run folder" in bad.stderr


def test_peg_wall_inferred_from_the_context_image_matches_its_spec():
    """The wall's box as the context camera sees it, over three layouts: within 1.5 mm of the spec per half extent
    (a pixel covers 2.5 mm; measured: within 0.7 mm). A field given that shape uses it."""
    from fixture_bench.scene.fixtures import BoxGeometry

    env = gym.make("FixturePegInsertion-v2", num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   fixture="optimal")
    try:
        u = env.unwrapped
        spec = torch.tensor(u.fixture_spec.geometry.half_size_m)
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            got = u.infer_fixture_geometry()[0]
            assert torch.allclose(got, spec, atol=1.5e-3), f"seed {seed}: inferred {got.tolist()}, spec {spec.tolist()}"
        env.reset(seed=0, options={"fixture": "none"})
        with pytest.raises(ValueError, match="needs the physical fixture placed"):
            u.infer_fixture_geometry()
    finally:
        env.close()
    shaped = gym.make("FixturePegInsertion-v2", num_envs=1, sim_backend="physx_cpu", render_backend="cpu", potential_field=True,
                      field_geometry=BoxGeometry((0.006, 0.039, 0.0075)))
    try:
        assert shaped.unwrapped.field_spec.geometry.half_size_m == (0.006, 0.039, 0.0075)
        assert shaped.unwrapped.fixture_spec.geometry.half_size_m != (0.006, 0.039, 0.0075)
    finally:
        shaped.close()
    with pytest.raises(ValueError, match="field_geometry is the potential field's shape: it needs potential_field=True"):
        gym.make("FixturePegInsertion-v2", num_envs=1, sim_backend="physx_cpu", render_backend="cpu",
                 field_geometry=BoxGeometry((0.006, 0.039, 0.0075)))


REMOVAL_CARDS = [c.name for c in list_cards() if c.removal is not None]


@pytest.mark.parametrize("card_name", REMOVAL_CARDS)
def test_card_retreat_ends_where_the_fixture_still_fits(card_name):
    """At the card's last retreat (before it is taken away) the fixture still stands where the task allows one
    (on its support surface, clear of the task's bodies), for a few layouts."""
    card = load_card(card_name)
    r = card.removal
    schedule = dataclasses.replace(schedule_for(r, num_envs=1), remove_at_end=False)  # the pose before it goes
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   fixture="optimal", fixture_schedule=schedule)
    try:
        u = env.unwrapped
        for seed in (0, 1, 2):
            u.set_schedule_steps(r.removal_steps)
            env.reset(seed=seed)
            moved = torch.linalg.norm((u.fixture_pose - u.optimal_fixture_pose)[:, :2], dim=-1)
            assert float(moved[0]) == pytest.approx(r.distance_m, abs=1e-6)
            assert bool(u.fixture_pose_feasible(u.fixture_pose)[0]), f"{card_name} seed {seed}: {u.fixture_pose.tolist()}"
    finally:
        env.close()
