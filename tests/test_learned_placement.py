"""The learned-fixture baseline's env wrapper: the context it renders is the episode's own scene without a fixture,
the fixture goes where the placement chose, a pose that does not fit leaves the episode without a fixture and says
so, and condition ``learned`` cannot be evaluated without a placement."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from fixture_bench.cards import LEARNED_CONDITION, load_card
from fixture_bench.outer.placement import LearnedPlacement, LearnedPlacementEnv
from fixture_bench.vector.single_env import make_single_env

pytestmark = pytest.mark.timeout(180)


class _FixedPoseNet:
    """Stands in for a fitted Q_w: its CEM argmax is whatever ``choose`` returns for the context, and it keeps the
    contexts it was shown."""

    def __init__(self, choose, dim: int):
        self.choose, self.contexts = choose, []
        self.pose_low = torch.zeros(dim)

    def best_pose(self, depth, cem, seed, feasible=None):
        self.contexts.append(np.array(depth))
        self.feasible = feasible
        return SimpleNamespace(x=np.asarray(self.choose(depth), dtype=np.float64))


@dataclass(frozen=True)
class _Placement(LearnedPlacement):
    net: object = None

    def load(self):
        return self.net


@pytest.fixture(scope="module")
def peg_env():
    env = make_single_env("FixturePegInsertion-v2", obs_mode="state", fixture="none", fixture_frame="table",
                          max_episode_steps=100)
    yield env
    env.close()


def _wrap(env, choose, tmp_path, feasible_only=False):
    qfile = tmp_path / "qnet.pt"
    qfile.write_bytes(b"stand-in")
    net = _FixedPoseNet(choose, 3)
    return LearnedPlacementEnv(env, _Placement(qfile, net=net, feasible_only=feasible_only)), net


def test_the_fixture_goes_where_the_placement_chose_on_the_contexts_scene(peg_env, tmp_path):
    base = peg_env.unwrapped
    peg_env.reset(seed=10003, options={"fixture": "none"})
    optimal = base.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
    hole = base.reference_pos_true()[0].cpu().numpy()
    alone = base.fixture_context()[0].cpu().numpy()
    env, net = _wrap(peg_env, lambda depth: optimal, tmp_path)
    _, info = env.reset(seed=10003)
    # the context is the episode's scene without the fixture, the same scene the episode then runs in
    np.testing.assert_allclose(net.contexts[-1], alone, atol=1e-6)
    np.testing.assert_allclose(base.reference_pos_true()[0].cpu().numpy(), hole, atol=1e-9)
    assert bool(base.fixture_present[0])
    np.testing.assert_allclose(base.fixture_pose[0].cpu().numpy(), optimal, atol=1e-5)
    assert info["placement_feasible"] == 1.0 and info["placement_error_xy_m"] == pytest.approx(0.0, abs=1e-6)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert info["placement_feasible"] == 1.0  # every step says how the episode's fixture was placed

    # unseeded resets draw their seed once, so both resets of one episode build the same scene: a pose chosen as
    # the first reset's optimal one is the optimal one of the scene the episode runs in
    first_optimal = lambda depth: base.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)  # noqa: E731
    env, _ = _wrap(peg_env, first_optimal, tmp_path)
    env.reset()  # unseeded before any seeded reset
    np.testing.assert_allclose(base.fixture_pose[0].cpu().numpy(), base.optimal_fixture_pose[0].cpu().numpy(), atol=1e-5)
    env.reset(seed=5)
    env.reset()
    np.testing.assert_allclose(base.fixture_pose[0].cpu().numpy(), base.optimal_fixture_pose[0].cpu().numpy(), atol=1e-5)


def test_a_pose_that_does_not_fit_leaves_the_episode_without_a_fixture(peg_env, tmp_path):
    base = peg_env.unwrapped
    peg_env.reset(seed=10004, options={"fixture": "none"})
    off_box = np.array([-0.15, -0.15, 0.0])  # inside the pose space, but the wall would stand beside the box
    assert not bool(base.fixture_pose_feasible(off_box[None])[0])
    env, net = _wrap(peg_env, lambda depth: off_box, tmp_path)
    _, info = env.reset(seed=10004)
    assert not bool(base.fixture_present[0])
    assert info["placement_feasible"] == 0.0 and info["placement_error_xy_m"] > 0.005
    with pytest.raises(ValueError, match="learned placement's to set"):
        env.reset(seed=10004, options={"fixture": "optimal"})
    assert net.feasible is None  # the paper's plain argmax: no mask unless asked


def test_feasible_only_searches_the_poses_that_fit_the_episodes_scene(peg_env, tmp_path):
    base = peg_env.unwrapped
    peg_env.reset(seed=10004, options={"fixture": "none"})
    optimal = base.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
    off_box = np.array([-0.15, -0.15, 0.0])
    env, net = _wrap(peg_env, lambda depth: optimal, tmp_path, feasible_only=True)
    env.reset(seed=10004)
    # the mask the CEM got is the scene's own check, for many candidate poses at once
    np.testing.assert_array_equal(net.feasible(np.stack([optimal, off_box, optimal])), [True, False, True])


def test_learned_needs_a_placement_and_the_table_frame(tmp_path):
    from fixture_bench.harness.evaluate import Evaluator, condition_env_kwargs

    card = load_card("peg_insertion")
    with pytest.raises(ValueError, match="needs the learned placement's env_wrapper"):
        Evaluator(card, LEARNED_CONDITION)
    assert condition_env_kwargs(card, LEARNED_CONDITION, env_wrapper=object()) == {"fixture": "none", "fixture_frame": "table"}
    with pytest.raises(ValueError, match="does not exist"):
        LearnedPlacement(tmp_path / "missing.pt")
    env = make_single_env("FixturePegInsertion-v2", obs_mode="state", fixture="none")
    try:
        qfile = tmp_path / "qnet.pt"
        qfile.write_bytes(b"stand-in")
        with pytest.raises(ValueError, match="fixture_frame='table'"):
            LearnedPlacementEnv(env, _Placement(qfile, net=_FixedPoseNet(lambda d: np.zeros(3), 3)))
    finally:
        env.close()


def test_infeasible_fixture_absent_runs_the_episode_without_it():
    off_box = dict(fixture="custom", fixture_pose=(-0.15, -0.15, 0.0), fixture_frame="table")  # beside the box
    with pytest.raises(ValueError, match="infeasible_fixture='absent'"):
        make_single_env("FixturePegInsertion-v2", obs_mode="state", **off_box)  # ManiSkill resets in gym.make
    env = make_single_env("FixturePegInsertion-v2", obs_mode="state", infeasible_fixture="absent", **off_box)
    try:
        _, info = env.reset(seed=1)
        assert not bool(env.unwrapped.fixture_present[0])
        assert not bool(np.asarray(info["fixture_present"]).reshape(-1)[0])
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown infeasible_fixture 'skip'"):
        make_single_env("FixturePegInsertion-v2", obs_mode="state", infeasible_fixture="skip")


def test_sac_trains_and_is_evaluated_with_the_learned_placement(tmp_path):
    """A tiny SAC run of condition ``learned``: every training and evaluation episode's fixture is placed by the
    Q-network (an unfitted one here: the mechanics, not the pose), the run folder pins the placement, ``--resume``
    with another Q-network is refused, and the result records the placement and each episode's placement info."""
    import json

    from fixture_bench.results.store import validate_harness_result as validate_result
    from fixture_bench.outer.placement import LearnedConfig, run_learned
    from fixture_bench.outer.qnet import QNet

    card_path = tmp_path / "cards" / "peg_insertion.toml"
    card_path.parent.mkdir()
    card_path.write_text(Path(load_card("peg_insertion").source).read_text()
                         + "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n")
    env = make_single_env("FixturePegInsertion-v2", obs_mode="state", fixture="none", fixture_frame="table")
    space = env.unwrapped.fixture_spec.pose_space("table")
    env.close()
    qnets = [QNet(np.asarray(space.low), np.asarray(space.high), seed=s).save(tmp_path / f"qnet{s}.pt") for s in (0, 1)]
    res, runs = tmp_path / "results", tmp_path / "runs"
    cfg = LearnedConfig(qnet=qnets[0], task=str(card_path), learner="sac", seed=1, profile="tiny", eval_num_envs=1,
                        training_steps=200, checkpoint_interval_steps=100, runs_dir=runs, results_dir=res,
                        learner_args="--learning-starts 50 --batch-size 32")
    result = run_learned(cfg)
    run_dir = runs / "peg_insertion__sac__learned__seed1"
    pinned = json.loads((run_dir / "env_wrapper.json").read_text())
    assert pinned["wrapper"] == "learned_placement" and pinned["cem_seed"] == 0
    assert pinned["qnet_sha256"] == result["training"]["placement"]["qnet_sha256"]
    path = res / "peg_insertion" / "sac__learned__tiny__seed1.json"
    on_disk = json.loads(path.read_text())
    validate_result(on_disk, str(path))
    assert (on_disk["learner"], on_disk["condition"], on_disk["env_steps"]) == ("sac", "learned", 200)
    assert on_disk["training"]["config"]["fixture"] == "none"
    assert on_disk["training"]["config"]["env_kwargs"]["fixture_frame"] == "table"
    rows = on_disk["curve"]
    assert [r["step"] for r in rows] == [100, 200]
    assert all(len(r["episode_final_placement_feasible"]) == 2 for r in rows)
    assert all(np.isfinite(r["episode_final_placement_error_xy_m"]).all() for r in rows)
    assert on_disk["cross_evaluation"] == {}

    from dataclasses import replace

    with pytest.raises(ValueError, match="was trained with env wrapper"):
        run_learned(replace(cfg, qnet=qnets[1], resume=True, overwrite=True))
    with pytest.raises(ValueError, match="options of a trained learner"):
        run_learned(replace(cfg, learner="probe"))
