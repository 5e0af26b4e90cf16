"""The perturbed placement (``fixture_bench.outer.perturbed``): the fixture stands in the scene at the optimal pose
plus the offset it reports, sampled offsets are the errors file's rows and repeat per seed, bad inputs are refused
naming the value, and ``studies/placement_perturbation.py`` at a tiny budget writes a valid result file."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fixture_bench.cards import load_card
from fixture_bench.outer.perturbed import (PerturbationConfig, PerturbedPlacementEnv, PerturbedPlacementWrapper,
                                           episode_row)
from fixture_bench.scene.fixtures import quat_to_yaw
from fixture_bench.vector.single_env import make_single_env

pytestmark = pytest.mark.timeout(180)

ROWS_MM_DEG = [(0.5, 6.0, 2.0), (-1.0, -30.0, -5.0), (0.3, 4.0, 3.0)]
ERRORS = "errors.json"


def _errors_file(folder: Path, rows=ROWS_MM_DEG, units=None) -> Path:
    """A placement-errors file as ``studies/learned_placement_errors.py`` writes it (the parts read here)."""
    body = [{"seed": 10000 + i, "chosen_minus_optimal": {"x": x, "y": y, "theta": t}} for i, (x, y, t) in enumerate(rows)]
    body.append({"median_abs_error": {}, "units": units or {"x": "mm", "y": "mm", "theta": "deg"}})
    path = folder / ERRORS
    path.write_text(json.dumps({"schema": "fixture_bench.study/1", "rows": body}))
    return path


def _rows_task_units(rows=ROWS_MM_DEG) -> np.ndarray:
    return np.array([(x / 1000, y / 1000, math.radians(t)) for x, y, t in rows])


@pytest.fixture(scope="module")
def peg_env():
    env = make_single_env("FixturePegInsertion-v2", obs_mode="state", fixture="none", fixture_frame="table",
                          max_episode_steps=100)
    yield env
    env.close()


def _actor_xy_yaw(base) -> np.ndarray:
    """The fixture actor's world pose as the scene holds it: (x, y, yaw)."""
    pose = base.fixture.pose
    p, q = pose.p[0].cpu().numpy().astype(np.float64), pose.q
    return np.array([p[0], p[1], float(quat_to_yaw(q)[0])])


def test_the_fixture_stands_at_the_optimal_pose_plus_the_offset(peg_env):
    base = peg_env.unwrapped
    offset = (0.0005, 0.0045, math.radians(2.4))
    peg_env.reset(seed=10003, options={"fixture": "optimal"})
    at_optimal = _actor_xy_yaw(base)
    env = PerturbedPlacementEnv(peg_env, PerturbationConfig("fixed", offset=offset))
    _, info = env.reset(seed=10003)
    assert bool(base.fixture_present[0]) and info["placement_feasible"] == 1.0
    # the scene's wall moved by the offset in world x, y and yaw (the table frame is the world's, shifted)
    np.testing.assert_allclose(_actor_xy_yaw(base) - at_optimal, offset, atol=2e-6)
    assert [info[f"perturbation_offset_{n}"] for n in ("x", "y", "theta")] == pytest.approx(offset)
    assert info["perturbation_row"] == -1.0
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert info["perturbation_offset_y"] == pytest.approx(offset[1])  # every step says where the wall stands
    # a pose outside the pose space cannot be placed: the episode runs without the wall and says so
    far = PerturbedPlacementEnv(peg_env, PerturbationConfig("fixed", offset=(1.0, 0.0, 0.0)))
    _, info = far.reset(seed=10003)
    assert not bool(base.fixture_present[0]) and info["placement_feasible"] == 0.0
    with pytest.raises(ValueError, match="perturbed placement's to set"):
        env.reset(seed=10003, options={"fixture": "optimal"})


def test_sampled_offsets_are_the_files_rows_and_repeat_per_seed(peg_env, tmp_path):
    _errors_file(tmp_path)
    rows = _rows_task_units()
    base = peg_env.unwrapped
    cfg = PerturbationConfig("sampled", errors_name=ERRORS, errors_dir=tmp_path, sample_seed=3)
    env = PerturbedPlacementEnv(peg_env, cfg)
    seeds = [10000, 10001, 10002, 10003, 10004, 10005]
    got = []
    for s in seeds:
        _, info = env.reset(seed=s)
        row = int(info["perturbation_row"])
        assert row == episode_row(3, s, len(rows))
        offset = np.array([info[f"perturbation_offset_{n}"] for n in ("x", "y", "theta")])
        np.testing.assert_allclose(offset, rows[row], atol=1e-12)  # one row, all three axes jointly
        np.testing.assert_allclose(base.fixture_pose[0].cpu().numpy(),
                                   base.optimal_fixture_pose[0].cpu().numpy() + rows[row], atol=2e-6)
        got.append(row)
    assert len(set(got)) > 1  # different episodes draw different rows
    again = PerturbedPlacementEnv(peg_env, cfg)
    assert [int(again.reset(seed=s)[1]["perturbation_row"]) for s in seeds] == got
    other = [episode_row(4, s, len(rows)) for s in range(10000, 10040)]
    assert other != [episode_row(3, s, len(rows)) for s in range(10000, 10040)]  # the sample seed matters
    ident = PerturbedPlacementWrapper(cfg).identity()
    assert ident["wrapper"] == "perturbed_placement" and ident["sample_seed"] == 3 and len(ident["rows"]) == 3


BAD_CONFIGS = [
    pytest.param(dict(kind="jitter", offset=(0.0, 0.0, 0.0)), "kind='jitter'", id="unknown-kind"),
    pytest.param(dict(kind="fixed"), "offset=", id="fixed-without-offset"),
    pytest.param(dict(kind="fixed", offset=(0.0, float("nan"), 0.0)), "finite numbers", id="fixed-nan-offset"),
    pytest.param(dict(kind="fixed", offset=(True, 0.0, 0.0)), "finite numbers", id="fixed-bool-offset"),
    pytest.param(dict(kind="fixed", offset=(0.0,), errors_name=ERRORS), "is for kind 'sampled'", id="fixed-with-file"),
    pytest.param(dict(kind="sampled"), "needs errors_name", id="sampled-without-file"),
    pytest.param(dict(kind="sampled", errors_name=ERRORS, offset=(0.0,)), "is for kind 'fixed'", id="sampled-with-offset"),
    pytest.param(dict(kind="sampled", errors_name=ERRORS, sample_seed=-1), "sample_seed", id="negative-sample-seed"),
    pytest.param(dict(kind="sampled", errors_name="../errors.json"), "errors_name", id="name-escapes-folder"),
    pytest.param(dict(kind="sampled", errors_name="missing.json"), "is not a file", id="missing-file"),
    pytest.param(dict(kind="sampled", errors_name="garbage.json"), "not valid JSON", id="not-json"),
    pytest.param(dict(kind="sampled", errors_name="furlongs.json"), "units", id="unknown-units"),
]


@pytest.mark.parametrize("kwargs,match", BAD_CONFIGS)
def test_bad_perturbation_configs_are_refused_naming_the_value(tmp_path, kwargs, match):
    inner = tmp_path / "inner"
    inner.mkdir()
    _errors_file(inner)
    (inner / "garbage.json").write_text("{not json")
    (inner / "furlongs.json").write_text(json.dumps({"rows": [{"chosen_minus_optimal": {"x": 1.0}},
                                                               {"units": {"x": "furlong"}}]}))
    (tmp_path / ERRORS).write_text("{}")  # beside the folder: a name must not reach it
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace("[", r"\[")):
        PerturbationConfig(**{"errors_dir": inner, **kwargs})


def test_the_wrapper_refuses_an_env_it_does_not_fit(peg_env, tmp_path):
    with pytest.raises(ValueError, match="has 2 values"):
        PerturbedPlacementEnv(peg_env, PerturbationConfig("fixed", offset=(0.0, 0.0)))
    _errors_file(tmp_path, units={"x": "mm", "y": "mm", "theta": "deg"}, rows=[(0.0, 0.0, 0.0)])
    task_frame = make_single_env("FixturePegInsertion-v2", obs_mode="state", fixture="none")
    try:
        with pytest.raises(ValueError, match="fixture_frame='table'"):
            PerturbedPlacementEnv(task_frame, PerturbationConfig("sampled", errors_name=ERRORS, errors_dir=tmp_path))
    finally:
        task_frame.close()


def _study():
    path = Path(__file__).resolve().parents[1] / "studies" / "placement_perturbation.py"
    spec = importlib.util.spec_from_file_location("placement_perturbation", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up while the module runs
    spec.loader.exec_module(mod)
    return mod


def test_the_study_writes_a_result_file_at_a_tiny_budget(tmp_path):
    from fixture_bench.results.store import validate_harness_result

    study = _study()
    card_path = tmp_path / "cards" / "peg_insertion.toml"
    card_path.parent.mkdir()
    card_path.write_text(Path(load_card("peg_insertion").source).read_text()
                         + "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n")
    _errors_file(tmp_path)
    out = tmp_path / "experiments"
    cfg = study.PerturbationStudyConfig(arm="sampled", errors_name=ERRORS, errors_dir=tmp_path, task=str(card_path),
                                        seed=1, profile="tiny", training_steps=200, checkpoint_interval_steps=100,
                                        learner_args="--learning-starts 50 --batch-size 32", runs_dir=tmp_path / "runs",
                                        out_dir=out, json_out=tmp_path / "record.json", accept_dirty=True)
    row = study.main(cfg)
    path = out / "peg_insertion__sac__perturbed_sampled__tiny__seed1.json"
    assert row["result_file"] == str(path)
    result = validate_harness_result(json.loads(path.read_text()), str(path))
    assert (result["learner"], result["env_steps"]) == ("sac", 200)
    pert = result["training"]["perturbation"]
    assert pert["kind"] == "sampled" and len(pert["rows"]) == 3 and pert["errors_name"] == ERRORS
    for r in result["curve"]:
        assert len(r["episode_final_perturbation_row"]) == 2
        assert all(0 <= v < 3 for v in r["episode_final_perturbation_row"])
        assert r["episode_final_placement_feasible"] == [1.0, 1.0]
    pinned = json.loads((tmp_path / "runs" / "sampled" / "peg_insertion__sac__learned__seed1" / "env_wrapper.json").read_text())
    assert pinned["wrapper"] == "perturbed_placement" and "errors_file" not in pinned
    record = json.loads((tmp_path / "record.json").read_text())
    assert record["study"] == "placement_perturbation" and record["rows"][0]["arm"] == "sampled"
    with pytest.raises(ValueError, match="never overwritten"):
        study.main(cfg)


STUDY_BAD = [
    pytest.param(dict(seed=99), "training_seeds", id="seed-not-the-cards"),
    pytest.param(dict(out_dir="RESULTS"), "results folder", id="out-dir-is-the-leaderboards"),
]


@pytest.mark.parametrize("kwargs,match", STUDY_BAD)
def test_the_study_refuses_bad_arguments_before_any_env(tmp_path, kwargs, match):
    from fixture_bench.io import results_dir

    study = _study()
    if kwargs.get("out_dir") == "RESULTS":
        kwargs = {**kwargs, "out_dir": results_dir() / "peg_insertion"}
    cfg = study.PerturbationStudyConfig(arm="fixed", errors_name=ERRORS, errors_dir=tmp_path, accept_dirty=True,
                                        runs_dir=tmp_path / "runs", **kwargs)
    with pytest.raises(ValueError, match=match):
        study.main(cfg)
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("arm,zero", [pytest.param("zero", True, id="zero-control"), pytest.param("fixed", False, id="fixed-median")])
def test_the_zero_arm_is_the_optimal_pose_through_the_same_wrapper(tmp_path, monkeypatch, arm, zero):
    import fixture_bench.harness.train as train

    study = _study()
    _errors_file(tmp_path)
    seen = {}

    def stop(tcfg, env_wrapper, extra_info_keys, training_extra):
        seen.update(wrapper=env_wrapper, extra=training_extra)
        raise RuntimeError("stopped before training")

    monkeypatch.setattr(train, "train_main", stop)
    cfg = study.PerturbationStudyConfig(arm=arm, errors_name=ERRORS, errors_dir=tmp_path, accept_dirty=True,
                                        runs_dir=tmp_path / "runs", out_dir=tmp_path / "out")
    with pytest.raises(RuntimeError, match="stopped before training"):
        study.main(cfg)
    offset = seen["wrapper"].cfg.offset
    assert isinstance(seen["wrapper"], PerturbedPlacementWrapper) and seen["wrapper"].cfg.kind == "fixed"
    assert (all(v == 0.0 for v in offset) if zero else any(v != 0.0 for v in offset)) and len(offset) == 3
    assert seen["extra"]["perturbation"]["offset_shown"] == study.shown(("x", "y", "theta"), offset)


def _training_envs(condition: str, wrapper=None):
    """One training env of ``condition`` as the learners make it: ``harness.train.learner_config``'s config, then
    ``runlog.start_training``'s ``make_vec_env`` call (without its run folder)."""
    from fixture_bench.harness.train import TrainConfig, learner_config
    from fixture_bench.vector.vec_env import make_vec_env

    card = load_card("peg_insertion")
    cfg = learner_config(TrainConfig(task="peg_insertion", learner="sac", condition=condition, seed=0), card, wrapper)
    seeds = card.training_reset_seeds
    return make_vec_env(cfg.env_id, cfg.num_envs, backend=cfg.backend, obs_mode=cfg.obs_mode, reward_mode=cfg.reward_mode,
                        ignore_terminations=cfg.ignore_terminations, env_kwargs={"fixture": cfg.fixture, **cfg.env_kwargs},
                        device="cpu", env_wrapper=wrapper, reset_seed_range=(seeds.start, seeds.stop))


def test_the_zero_offset_wrapper_trains_on_the_optimal_conditions_data(monkeypatch):
    """The control arm's plumbing, measured: through the wrapper (no-fixture env, table frame, the wall placed at each
    reset, autoresets seeded from the card's range) a learner gets what the ``optimal`` condition gives it, step for
    step over two autoresets, to the float32 rounding of the table-frame round trip (a few 1e-9 m in fixture_pose)."""
    wrapper = PerturbedPlacementWrapper(PerturbationConfig("fixed", offset=(0.0, 0.0, 0.0)))
    gen = torch.Generator().manual_seed(0)
    with _training_envs("optimal") as a, _training_envs("learned", wrapper) as b:
        oa, _ = a.reset(seed=0)
        ob, _ = b.reset(seed=0)
        torch.testing.assert_close(ob, oa, rtol=0, atol=5e-9)
        dones = 0
        for _ in range(2 * load_card("peg_insertion").max_episode_steps + 1):
            # the same uniform random actions in both (the learner's first learning_starts steps are such)
            act = torch.rand(1, *a.single_action_space.shape, generator=gen) * 2 - 1
            oa, ra, ta, tra, ia = a.step(act)
            ob, rb, tb, trb, ib = b.step(act)
            torch.testing.assert_close(ob, oa, rtol=0, atol=5e-9)
            torch.testing.assert_close(ib["final_obs"], ia["final_obs"], rtol=0, atol=5e-9)
            assert (rb.item(), tb.item(), trb.item(), ib["success"].item()) == (ra.item(), ta.item(), tra.item(),
                                                                                 ia["success"].item())
            assert torch.equal(b.episode_seeds, a.episode_seeds)
            dones += int(ia["done"].item())
        assert dones == 2
