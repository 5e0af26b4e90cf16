"""Seed ranges: the cards' training-reset, validation and evaluation seeds are disjoint; every training reset,
autoresets included and on every backend, draws its seed from the training range; tools take their episodes from
the validation range when asked, and record which range they used."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fixture_bench.cards import EPISODE_RANGES, list_cards, load_card, load_card_file
from fixture_bench.io import results_dir as default_results_dir
from fixture_bench.vector.vec_env import check_reset_seed_range, make_vec_env, reset_seed_of

pytestmark = pytest.mark.timeout(300)
CARDS = {c.name: c for c in list_cards()}
EARLIER_STUDY_SEEDS = {"funnel evidence": range(1000, 1040), "stop-probe and shallow-depth sweeps": range(2000, 2020)}
"""Reset seeds earlier studies chose settings on (docs/seeds.md): the validation range must not reuse them."""


# --------------------------------------------------------------------------------------------- #
# The cards' ranges (no simulator)
# --------------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("name", list(CARDS), ids=list(CARDS))
def test_every_card_has_three_disjoint_episode_seed_ranges(name):
    from fixture_bench.outer.driver import OuterConfig

    card = CARDS[name]
    ev, val, train = set(card.evaluation_seeds), set(card.validation_seeds), card.training_reset_seeds
    assert card.evaluation_seeds == tuple(range(10000, 10500)) and card.validation_seeds == tuple(range(20000, 20500))
    assert (train.start, train.stop) == (2**30, 2**31)
    assert not ev & val
    assert not any(s in train for s in ev | val)
    # validation episodes are unseen by every earlier choice and by the outer loop's default training scenes
    outer = OuterConfig()
    for what, seeds in {**EARLIER_STUDY_SEEDS,
                        "outer-loop layouts": range(outer.train_layout_start, outer.train_layout_start + outer.train_layout_count),
                        "outer-loop inner episodes": range(outer.episode_seed_start, outer.episode_seed_start
                                                           + outer.rounds * outer.episodes_per_round)}.items():
        assert not val & set(seeds), what
    # the paper profile's episodes fit in the validation range too, so a choice can be made at the paper's size
    assert len(card.validation_seeds) >= card.profile("paper").evaluation_episodes


@pytest.mark.parametrize("episodes_from, episodes, first, expected", [
    ("validation", 3, 0, (20000, 20001, 20002)),
    ("evaluation", 2, 0, (10000, 10001)),
    ("evaluation", 2, 20, (10020, 10021)),
    ("validation", 1, 499, (20499,)),
], ids=["validation-first-3", "evaluation-first-2", "evaluation-after-20", "validation-last"])
def test_episode_seeds(episodes_from, episodes, first, expected):
    assert load_card("peg_insertion").episode_seeds(episodes_from, episodes, first) == expected


BAD_EPISODE_SEEDS = {
    "unknown range": (("held_out", 3, 0), r"episodes_from='held_out' is not a seed range of a card; allowed: evaluation, validation"),
    "training range": (("training", 3, 0), r"episodes_from='training' is not a seed range"),
    "zero episodes": (("validation", 0, 0), r"episodes must be an int >= 1, got 0"),
    "bool episodes": (("validation", True, 0), r"episodes must be an int >= 1, got True"),
    "float episodes": (("validation", 2.0, 0), r"episodes must be an int >= 1, got 2.0"),
    "negative first": (("validation", 2, -1), r"first must be an int >= 0, got -1"),
    "past the range": (("validation", 2, 499), r"2 episodes after the first 499 need 501 validation seeds; task card "
                                               r"'peg_insertion' has 500"),
}


@pytest.mark.parametrize("case", list(BAD_EPISODE_SEEDS), ids=list(BAD_EPISODE_SEEDS))
def test_bad_episode_seeds_arguments(case):
    args, message = BAD_EPISODE_SEEDS[case]
    with pytest.raises(ValueError, match=message):
        load_card("peg_insertion").episode_seeds(*args)


def test_reset_seed_stream_stays_in_range_and_steps_one_seed_per_episode():
    lo, hi = 2**30, 2**31
    streams = np.arange(1000, dtype=np.int64)
    first = reset_seed_of(streams, 0, (lo, hi))
    assert first.dtype == np.int64 and first.shape == (1000,)
    assert ((first >= lo) & (first < hi)).all() and len(set(first.tolist())) == 1000  # neighbouring streams scattered
    k = np.arange(300)
    one = reset_seed_of(7, k, (lo, hi))
    assert np.array_equal(np.diff(one), np.ones(299, dtype=np.int64))  # one stream repeats no seed
    assert np.array_equal(reset_seed_of(7, k, (lo, hi)), one)  # a function of (stream, episode) only
    # the range wraps: a tiny range is walked through and back to its start
    tiny = reset_seed_of(3, np.arange(10), (100, 105))
    assert set(tiny.tolist()) == set(range(100, 105)) and np.array_equal(tiny[:5], tiny[5:])


BAD_RESET_RANGES = {
    "one number": (2**30, r"reset_seed_range must be None or \(lo, hi\) with 0 <= lo < hi <= 2\*\*32"),
    "empty": ((5, 5), r"got \(5, 5\)"),
    "negative": ((-1, 5), r"got \(-1, 5\)"),
    "beyond 32 bits": ((0, 2**32 + 1), r"got \(0, 4294967297\)"),
    "floats": ((0.0, 5.0), r"got \(0.0, 5.0\)"),
    "three": ((0, 5, 9), r"got \(0, 5, 9\)"),
}


@pytest.mark.parametrize("case", list(BAD_RESET_RANGES), ids=list(BAD_RESET_RANGES))
def test_bad_reset_seed_ranges(case):
    value, message = BAD_RESET_RANGES[case]
    with pytest.raises(ValueError, match=message):
        check_reset_seed_range(value)
    # make_vec_env checks it before it builds an env
    with pytest.raises(ValueError, match=message):
        make_vec_env("FixturePegInsertion-v2", 1, reset_seed_range=value)


# --------------------------------------------------------------------------------------------- #
# Training resets (simulator, CPU)
# --------------------------------------------------------------------------------------------- #
def _autoreset_seeds(backend: str, num_envs: int, env_id: str, resets: int, stream: int = 5):
    """Reset seeds of the first reset and of ``resets`` autoresets (one-step episodes), in order, with the seed
    ManiSkill itself holds for each env after each step where it can be read (one env in this process)."""
    card = load_card(env_id)
    rng = (card.training_reset_seeds.start, card.training_reset_seeds.stop)
    envs = make_vec_env(env_id, num_envs, backend=backend, env_kwargs={"fixture": "optimal", "max_episode_steps": 1},
                        reset_seed_range=rng)
    try:
        obs, _ = envs.reset(seed=stream)
        seeds, observations = [envs.episode_seeds.clone()], [obs.clone()]
        zero = torch.zeros(num_envs, envs.single_action_space.shape[0])
        while sum(len(s) for s in seeds) - num_envs < resets:
            obs, _, _, _, info = envs.step(zero)
            done = info["done"].cpu()
            assert bool(done.all()), "every one-step episode ends at each step"
            seeds.append(envs.episode_seeds[done].clone())
            observations.append(obs.clone())
            if num_envs == 1:
                base = envs.env.envs[0].unwrapped if backend == "cpu" else envs.env.base_env
                assert int(np.asarray(base._episode_seed).reshape(-1)[0]) == int(envs.episode_seeds[0])
    finally:
        envs.close()
    return card, torch.cat(seeds), torch.stack(observations)


@pytest.mark.parametrize("backend, num_envs, env_id, resets", [
    ("cpu", 1, "FixturePegInsertion-v2", 300),
    ("cpu", 2, "FixturePegInsertion-v2", 200),
    ("batched-cpu", 1, "FixturePegInsertion-v2", 300),
    ("cpu", 1, "FixtureWrench-v1", 60),
    ("batched-cpu", 1, "FixtureShallowInsertion-v1", 60),
], ids=["cpu-peg", "cpu-workers-peg", "batched-cpu-peg", "cpu-wrench-rebuilds", "batched-cpu-shallow-rebuilds"])
def test_every_training_reset_draws_from_the_training_range(backend, num_envs, env_id, resets):
    """A few hundred autoresets (one-step episodes): every episode's seed is in the card's training range, none is a
    validation or an evaluation seed of any card, no two repeat, and each env's stream is the documented one. The
    wrench and shallow tasks rebuild their scene at each CPU reset, where ManiSkill draws a fresh episode seed from
    [0, 2**31) unless the reset is seeded."""
    card, seeds, _ = _autoreset_seeds(backend, num_envs, env_id, resets)
    assert len(seeds) >= resets + num_envs
    values = seeds.tolist()
    assert all(s in card.training_reset_seeds for s in values)
    held = {s for c in CARDS.values() for s in c.validation_seeds + c.evaluation_seeds}
    assert not held & set(values)
    assert len(set(values)) == len(values)
    rng = (card.training_reset_seeds.start, card.training_reset_seeds.stop)
    per_env = seeds.reshape(-1, num_envs)
    for i in range(num_envs):
        assert np.array_equal(per_env[:, i].numpy(), reset_seed_of(5 + i, np.arange(len(per_env)), rng)), f"env {i}"


def test_cpu_and_batched_cpu_training_resets_agree_bit_for_bit():
    """The same streams give the same seeds and, through them, the same first observations on both backends (the
    learners' batched-cpu == cpu check rests on this)."""
    _, s_cpu, o_cpu = _autoreset_seeds("cpu", 1, "FixturePegInsertion-v2", 20)
    _, s_bat, o_bat = _autoreset_seeds("batched-cpu", 1, "FixturePegInsertion-v2", 20)
    assert torch.equal(s_cpu, s_bat)
    assert o_cpu.dtype == o_bat.dtype and torch.equal(o_cpu, o_bat)
    assert len(torch.unique(o_cpu.reshape(len(o_cpu), -1), dim=0)) == len(o_cpu)  # every episode starts elsewhere


def test_a_training_env_reset_needs_its_stream_seed():
    envs = make_vec_env("FixturePegInsertion-v2", 1, env_kwargs={"fixture": "none", "max_episode_steps": 2},
                        reset_seed_range=(2**30, 2**31))
    try:
        with pytest.raises(ValueError, match=r"reset_seed_range is set: reset\(seed=s\) needs the seed"):
            envs.reset()
    finally:
        envs.close()


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_a_training_run_records_its_reset_seed_range(algo, tmp_path):
    from fixture_bench.learners.ppo import PPOConfig
    from fixture_bench.learners.sac import SACConfig

    common = dict(num_envs=1, total_timesteps=20, checkpoint_interval_steps=20, log_interval_steps=20, runs_dir=tmp_path,
                  run_name="t", env_kwargs={"max_episode_steps": 5})
    if algo == "sac":
        from fixture_bench.learners.sac import train
        cfg = SACConfig(learning_starts=20, **common)
    else:
        from fixture_bench.learners.ppo import train
        cfg = PPOConfig(num_steps=10, num_minibatches=1, update_epochs=1, **common)
    summary = train(cfg)
    want = {"start": 2**30, "count": 2**30}
    assert summary["training_reset_seeds"] == want
    assert json.loads((tmp_path / "t" / "summary.json").read_text())["training_reset_seeds"] == want


# --------------------------------------------------------------------------------------------- #
# Choosing on validation episodes (simulator, CPU)
# --------------------------------------------------------------------------------------------- #
def _still(obs):  # batched obs -> zero actions: the hand holds the peg above the box
    return torch.zeros(obs.shape[0], 3)


def test_the_evaluator_runs_validation_episodes_and_the_result_says_so(tmp_path):
    import gymnasium as gym

    from fixture_bench.harness import Evaluator, ProbePolicy, evaluate_policy
    from fixture_bench.scripted import run_scripted_episodes, scripted_policies

    card = load_card("peg_insertion")
    with Evaluator(card, "optimal", num_envs=1) as ev:
        got = ev.run(ProbePolicy(card, "optimal", 1), 2, episodes_from="validation")
        later = ev.run(_still, 1, episodes_from="evaluation", first=20)
    assert got.seeds == (20000, 20001) and later.seeds == (10020,)
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   max_episode_steps=card.max_episode_steps, **card.condition_kwargs("optimal"))
    try:
        ref = run_scripted_episodes(env, scripted_policies()[card.scripted_probe](num_envs=1), card.validation_seeds[:2])
    finally:
        env.close()
    assert list(got.success_once) == ref["success_once"].tolist()

    tiny = tmp_path / "peg_insertion.toml"
    tiny.write_text(Path(card.source).read_text()
                    + "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 1\ncross_evaluation = \"final\"\n")
    tcard = load_card_file(tiny)
    result, path = evaluate_policy(_still, tcard, "none", learner="still", seed=0, profile="tiny", num_envs=1,
                                   results_dir=tmp_path / "choices", episodes_from="validation", first_episode=3)
    on_disk = json.loads(path.read_text())
    assert on_disk["evaluation"]["episodes_from"] == "validation" and on_disk["evaluation"]["first_episode"] == 3
    assert on_disk["evaluation"]["first_evaluation_seed"] == 20003 and on_disk["final"]["episodes"] == 1


BAD_EVALUATIONS = {
    "unknown range": (dict(episodes_from="test"), r"episodes_from='test' is not a seed range of a card"),
    "past the range": (dict(episodes_from="validation", first_episode=495),
                       r"20 episodes after the first 495 need 515 validation seeds"),
    "padding past the range": (dict(episodes_from="evaluation", first_episode=480, num_envs=3),
                               r"20 episodes on 3 envs need 21 evaluation seeds after the first 480"),
    "validation into the leaderboard": (dict(episodes_from="validation", results_dir=default_results_dir()),
                                        r"episodes_from='validation' results are for choices, not leaderboard rows"),
}


@pytest.mark.parametrize("case", list(BAD_EVALUATIONS), ids=list(BAD_EVALUATIONS))
def test_bad_episode_ranges_are_refused_before_any_env_starts(case, monkeypatch):
    from fixture_bench.harness import evaluate as evaluate_mod

    def no_env(*a, **k):
        raise AssertionError("an env was built before the check")

    monkeypatch.setattr(evaluate_mod, "Evaluator", no_env)
    kwargs, message = BAD_EVALUATIONS[case]
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=message):
        evaluate_mod.evaluate_policy(_still, "peg_insertion", "none", learner="still", seed=0, profile="quick", **kwargs)


def test_the_evaluate_command_takes_the_episode_range():
    from fixture_bench.harness.train import EvaluateConfig, TrainConfig
    from fixture_bench.outer.placement import LearnedConfig

    for cls in (EvaluateConfig, TrainConfig):
        cfg = cls()
        assert (cfg.episodes_from, cfg.first_episode) == ("evaluation", 0)
    assert LearnedConfig(qnet="q.pt").episodes_from == "evaluation"
    assert set(EPISODE_RANGES) == {"evaluation", "validation"}


def test_a_partial_reset_seeds_the_reset_envs_as_a_seeded_reset_does():
    """The GPU backend's autoreset of some envs (``_reset_some``: only the reset envs' RNGs rebuilt) starts the same
    episode as ManiSkill's reset with a seed list, step for step (one physx_cpu env stands in for one of many)."""
    envs = make_vec_env("FixturePegInsertion-v2", 1, backend="batched-cpu", reset_seed_range=(2**30, 2**31),
                        env_kwargs={"fixture": "optimal", "max_episode_steps": 20})
    try:
        seeder = envs._seeder
        envs.reset(seed=5)
        action = 0.5 * torch.ones(1, envs.single_action_space.shape[0])
        rollouts = []
        for how in ("partial", "seed list"):
            seeder.seeds = np.array([2**30 + 77], dtype=np.int64)
            if how == "partial":
                obs, _ = seeder._reset_some(np.array([0]), {"env_idx": torch.tensor([0])})
            else:
                obs, _ = seeder.env.reset(seed=seeder.seeds.tolist(), options={"env_idx": torch.tensor([0])})
            steps = [obs.clone()] + [seeder.env.step(action)[0].clone() for _ in range(3)]
            rollouts.append(torch.stack(steps))
    finally:
        envs.close()
    assert torch.equal(rollouts[0], rollouts[1])


@pytest.mark.parametrize("args, needle", [
    (["--train-layout-start", "20490", "--train-layout-count", "20"],
     "training layout seeds [20490, 20510) overlap the card's validation seeds [20000, 20499]"),
    (["--episode-seed-start", "19990"],
     "inner-loop episode seeds [19990, 20278) overlap the card's validation seeds [20000, 20499]"),
], ids=["layouts", "inner-episodes"])
def test_the_outer_loop_does_not_train_on_validation_scenes(tmp_path, args, needle, capsys):
    from fixture_bench import cli

    assert cli.main(["outer", "--leaderboards-dir", str(tmp_path), "--run-dir", str(tmp_path / "r"), "--no-qmap", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "r" / "rounds.jsonl").exists()
