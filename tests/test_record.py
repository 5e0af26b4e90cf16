"""Recording: short evaluation episodes (scripted, and from a learner checkpoint) written to .rrd and .mp4, read back
with rerun and imageio."""

from __future__ import annotations

import collections

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader  # rerun-sdk 0.41 reads .rrd files here (rerun.dataframe is gone)

from fixture_bench.cards import list_cards, load_card
from fixture_bench.learners.sac import SACConfig, train as sac_train
from fixture_bench.harness.record import main as record_main, make_scripted_policy, record_episode
from fixture_bench.scripted import scripted_policies

PEG_ID = "FixturePegInsertion-v2"
STEPS = 10
SEED = 10000
TRANSFORMS = ("world/actors/peg", "world/actors/box_with_hole", "world/actors/fixture", "world/tcp_pose", "world/peg_pose")
PER_STEP = ("camera/base_camera/rgb", "world/peg_tip_pos", "world/hole_pos_estimate", "world/hole_pos_true",
            "world/actors/fixture/box", "fixture/pose/x", "fixture/pose/y", "fixture/pose/theta", "fixture/present",
            "field/active", "field/magnitude_m", "world/field") + TRANSFORMS
PER_ACTION = ("action/0", "action/1", "action/2", "reward", "success")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    paths = record_episode(PEG_ID, "wall_probe", "optimal", SEED, out, max_steps=STEPS)
    return out, paths


def _read_rrd(path):
    """entity path -> {step: record-batch row data} from the rrd's chunks."""
    steps = collections.defaultdict(lambda: collections.defaultdict(dict))
    static = set()
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        entity = chunk.entity_path.lstrip("/")
        if "step" not in batch.schema.names:
            static.add(entity)
            continue
        # rerun's own columns (row ids, the wall-clock log_time) are not ours to check
        cols = {n: batch.column(n).to_pylist() for n in batch.schema.names if n not in ("log_time", "rerun.controls.RowId")}
        for i, s in enumerate(cols["step"]):
            steps[entity][s].update({n: v[i] for n, v in cols.items() if v[i] is not None})
    return steps, static


def _translation(row) -> np.ndarray:
    return np.asarray(row["Transform3D:translation"])


def test_files_are_written(recording):
    out, paths = recording
    assert paths.rrd == out / f"{PEG_ID}_wall_probe_optimal_seed{SEED}.rrd" and paths.rrd.stat().st_size > 0
    assert paths.mp4 == out / f"{PEG_ID}_wall_probe_optimal_seed{SEED}.mp4" and paths.mp4.stat().st_size > 0
    assert paths.seed == SEED
    # 10 steps are too few for the probe to insert the peg; the episode runs its full length, as in evaluation
    assert paths.steps == STEPS and paths.success_once is False and paths.success_at_end is False
    assert sorted(p.name for p in out.iterdir()) == sorted([paths.rrd.name, paths.mp4.name]), "temporary files left behind"


def test_rrd_has_every_entity_on_the_step_timeline(recording):
    _, paths = recording
    steps, static = _read_rrd(paths.rrd)
    for entity in PER_STEP:
        assert sorted(steps[entity]) == list(range(STEPS + 1)), entity
    for entity in PER_ACTION:
        assert sorted(steps[entity]) == list(range(1, STEPS + 1)), entity
    assert "description" in static
    # the fixture pose parameters are scalars, not a world pose; the table and the ground are not recorded
    assert "world/fixture_pose" not in steps
    assert not any(e.startswith(("world/actors/table", "world/actors/ground")) for e in steps)


def test_rrd_values_are_the_episodes(recording):
    _, paths = recording
    steps, _ = _read_rrd(paths.rrd)
    img = steps["camera/base_camera/rgb"][0]
    assert any(k.startswith("Image:") for k in img)
    tip = [np.asarray(steps["world/peg_tip_pos"][s]["Points3D:positions"][0]) for s in range(STEPS + 1)]
    true = [np.asarray(steps["world/hole_pos_true"][s]["Points3D:positions"][0]) for s in range(STEPS + 1)]
    est = np.asarray(steps["world/hole_pos_estimate"][0]["Points3D:positions"][0])
    assert np.linalg.norm(tip[-1] - tip[0]) > 0.005, "the peg tip did not move over the recorded steps"
    assert np.allclose(true[0], true[-1]), "the true hole moved during the episode"
    assert 0 < np.linalg.norm(est - true[0]) < 0.1, "the estimate should be noisy but near the true hole"
    # the peg actor's transform is the peg pose the policy sees, and it moves with the hand
    for s in (0, STEPS):
        assert np.allclose(_translation(steps["world/actors/peg"][s]), _translation(steps["world/peg_pose"][s]), atol=1e-5)
        q = np.asarray(steps["world/actors/peg"][s]["Transform3D:quaternion"])
        assert abs(np.linalg.norm(q) - 1) < 1e-4
    moved = _translation(steps["world/tcp_pose"][STEPS]) - _translation(steps["world/tcp_pose"][0])
    assert np.linalg.norm(moved) > 0.005
    # the wall stands still at its pose; its box is the fixture's size; no field in this condition
    assert np.allclose(_translation(steps["world/actors/fixture"][0]), _translation(steps["world/actors/fixture"][STEPS]))
    half = np.asarray(steps["world/actors/fixture/box"][0]["Boxes3D:half_sizes"][0])
    assert np.all(half > 0) and half.max() < 0.2
    assert all(steps["fixture/present"][s]["Scalars:scalars"] == [1.0] for s in range(STEPS + 1))
    assert all(steps["field/active"][s]["Scalars:scalars"] == [0.0] for s in range(STEPS + 1))
    actions = np.array([[steps[f"action/{i}"][s]["Scalars:scalars"][0] for i in range(3)] for s in range(1, STEPS + 1)])
    assert np.all(np.abs(actions) <= 1.0) and np.abs(actions).sum() > 0


FIELD_STEPS = 50
"""Long enough for the probe to reach the field's face (seed 10000: at step 42) and press against it."""


def _box_gap_m(steps, entity: str, s: int) -> np.ndarray:
    """Per axis, how far the point ``entity`` lies outside the field's box at step ``s`` (0 on an axis it lies within)."""
    f = steps["world/field"][s]
    x, y, z, w = np.asarray(f["Transform3D:quaternion"]).reshape(4)  # rerun's xyzw
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    local = rot.T @ (np.asarray(steps[entity][s]["Points3D:positions"][0]).reshape(3) - _translation(f).reshape(3))
    return np.maximum(np.abs(local) - np.asarray(steps["world/field/box"][s]["Boxes3D:half_sizes"][0]).reshape(3), 0.0)


def test_the_potential_field_is_recorded_where_it_is_on(tmp_path):
    """The removed_field condition: no wall, the field at the wall's pose; its shape and magnitude are logged, and
    the magnitude is positive while the field pushes: zero while the peg approaches from afar, positive once the
    probe presses the peg against the field's face, where the field holds it off the box."""
    paths = record_episode(PEG_ID, "wall_probe", "optimal", SEED, tmp_path, max_steps=FIELD_STEPS,
                           env_kwargs={"physical_fixture": False, "potential_field": True, "field_config": {"model": "barrier"}})
    steps, _ = _read_rrd(paths.rrd)
    every = range(FIELD_STEPS + 1)
    assert all(steps["fixture/present"][s]["Scalars:scalars"] == [0.0] for s in every)
    assert all(steps["field/active"][s]["Scalars:scalars"] == [1.0] for s in every)
    box = steps["world/field/box"]
    assert sorted(box) == list(every) and np.all(np.asarray(box[0]["Boxes3D:half_sizes"][0]) > 0)
    assert "Transform3D:translation" in steps["world/field"][0]
    mags = np.array([steps["field/magnitude_m"][s]["Scalars:scalars"][0] for s in every])
    assert np.isfinite(mags).all() and (mags >= 0).all()
    # the probe slides along x into the face; the tip's gap to the box along that axis says where the peg is
    gap_x = np.array([_box_gap_m(steps, "world/peg_tip_pos", s)[0] for s in every])
    pushing = np.flatnonzero(mags > 0)
    assert pushing.size > 0, f"the field never pushed in {FIELD_STEPS} steps (magnitudes all zero); tip gaps {gap_x.round(4)}"
    far = gap_x > 0.02  # farther from the face than one step's command can carry the peg
    assert far[0] and (mags[far] == 0).all(), f"the field pushed at steps {np.flatnonzero(far & (mags > 0))}, far from its face"
    assert (gap_x[pushing] < 0.015).all(), f"pushing at tip gaps {gap_x[pushing].round(4)}: not at the face"
    assert (gap_x > 0).all(), "the peg tip entered the field's box"


def test_mp4_reads_back(recording):
    _, paths = recording
    reader = imageio.get_reader(paths.mp4)
    try:
        frames = [f for f in reader]
        fps = reader.get_meta_data()["fps"]
    finally:
        reader.close()
    # one frame after reset plus one per step, at the control frequency
    assert len(frames) == STEPS + 1
    assert frames[0].shape == (512, 512, 3) and frames[0].dtype == np.uint8
    assert fps == pytest.approx(20.0)
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.1, "the video does not change"


def test_a_learner_checkpoint_is_recorded_through_the_cli(tmp_path):
    """A tiny SAC run's checkpoint as the policy: two episodes, each its own .rrd and .mp4, actions from the network."""
    cfg = SACConfig(num_envs=1, total_timesteps=40, learning_starts=30, batch_size=8, utd_ratio=1.0,
                    checkpoint_interval_steps=40, log_interval_steps=20, runs_dir=tmp_path / "runs", run_name="tiny",
                    env_kwargs={"max_episode_steps": 20})
    sac_train(cfg)
    ckpt = tmp_path / "runs" / "tiny" / "checkpoints" / "step_00000040.pt"
    out = tmp_path / "rec"
    code = record_main(["--task", "peg_insertion", "--condition", "none", "--checkpoint", str(ckpt), "--episodes", "2",
                        "--max-steps", str(STEPS), "--out-dir", str(out)])
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"{PEG_ID}_sac-step40_none_seed{s}.{ext}" for s in (SEED, SEED + 1) for ext in ("rrd", "mp4"))
    steps, static = _read_rrd(out / f"{PEG_ID}_sac-step40_none_seed{SEED}.rrd")
    assert all(steps["fixture/present"][s]["Scalars:scalars"] == [0.0] for s in range(STEPS + 1))
    actions = np.array([[steps[f"action/{i}"][s]["Scalars:scalars"][0] for i in range(3)] for s in range(1, STEPS + 1)])
    assert np.all(np.abs(actions) <= 1.0) and np.abs(actions).std() > 0
    # the recorded actions are the checkpoint's: its deterministic policy on the episode's first state
    from fixture_bench.learners import load_policy
    from fixture_bench.vector.single_env import make_single_env

    card = load_card("peg_insertion")
    env = make_single_env(PEG_ID, obs_mode="state", reward_mode="sparse", max_episode_steps=STEPS, **card.condition_kwargs("none"))
    try:
        obs, _ = env.reset(seed=SEED)
        first = load_policy(ckpt)(torch.as_tensor(obs).reshape(1, -1))[0].numpy()
    finally:
        env.close()
    assert np.allclose(actions[0], first, atol=1e-5), f"recorded {actions[0]}, the checkpoint gives {first}"
    assert "description" in static


def test_existing_files_are_never_overwritten(recording):
    out, paths = recording
    before = (paths.rrd.stat().st_mtime_ns, paths.mp4.stat().st_mtime_ns)
    with pytest.raises(FileExistsError, match="never overwrites"):
        record_episode(PEG_ID, "wall_probe", "optimal", SEED, out, max_steps=STEPS)
    assert (paths.rrd.stat().st_mtime_ns, paths.mp4.stat().st_mtime_ns) == before


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(policy_name="wall_prob"), r"unknown scripted policy 'wall_prob'; known: .*wall_probe"),
        (dict(seed=-1), r"seed must be an integer >= 0, got -1"),
        (dict(max_steps=0), r"max_steps must be a positive integer or None, got 0"),
        (dict(env_kwargs={"num_envs": 2}), r"env_kwargs must not set \['num_envs'\]"),
        (dict(env_kwargs={"fixture": "none"}), r"env_kwargs must not set \['fixture'\]"),
        (dict(name="../escape"), r"name must be a plain file name"),
        (dict(reward_mode="shaped"), r"unknown reward_mode 'shaped'; allowed: sparse, dense, normalized_dense"),
        (dict(checkpoint="ckpt.pt"), r"give exactly one of policy_name and checkpoint"),
        (dict(policy_name=None), r"give exactly one of policy_name and checkpoint"),
        (dict(policy_name=None, checkpoint="missing.pt"), r"checkpoint missing.pt does not exist"),
    ],
)
def test_bad_arguments(tmp_path, kwargs, message):
    args = dict(env_id=PEG_ID, policy_name="wall_probe", fixture="optimal", seed=0, out_dir=tmp_path) | kwargs
    with pytest.raises(ValueError, match=message):
        record_episode(**args)
    assert not any(tmp_path.iterdir())


def test_a_checkpoint_of_another_task_is_refused(tmp_path):
    ckpt = tmp_path / "other.pt"
    from fixture_bench.learners.runlog import CHECKPOINT_KEYS

    torch.save({k: 0 for k in CHECKPOINT_KEYS} | {"algo": "sac", "config": {"env_id": "FixtureWrench-v1", "obs_mode": "state"},
                                                  "global_step": 5}, ckpt)
    with pytest.raises(ValueError, match=r"trained on 'FixtureWrench-v1', not 'FixturePegInsertion-v2'"):
        record_episode(PEG_ID, None, "optimal", 0, tmp_path / "out", checkpoint=ckpt)


def test_policy_registry():
    reg = scripted_policies()
    assert "wall_probe" in reg
    policy = make_scripted_policy("wall_probe", num_envs=1)
    assert type(policy) is reg["wall_probe"] and policy.num_envs == 1
    # every registered constructor (classes and partials) takes num_envs and device
    for name in reg:
        assert make_scripted_policy(name, num_envs=2, device="cpu").num_envs == 2, name


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
    (["--policy", "wall_probe", "--checkpoint", "x.pt"], "give --policy or --checkpoint, not both"),
    (["--condition", "sideways"], "sideways"),
], ids=["no-episodes", "policy-and-checkpoint", "unknown-condition"])
def test_cli_bad_input_is_one_clear_line(tmp_path, capsys, argv, message):
    assert record_main(argv + ["--out-dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fixture-bench record: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("card_name", sorted(c.name for c in list_cards()))
def test_every_task_records_its_objects_as_transforms(tmp_path, card_name):
    """A three-step recording of each task's card probe holds every scene object but the table and the ground, the
    fixture's box, the policy-visible poses and the field's scalars."""
    card = load_card(card_name)
    kwargs = card.condition_kwargs("optimal")
    paths = record_episode(card.env_id, card.scripted_probe, kwargs.pop("fixture"), SEED, tmp_path, env_kwargs=kwargs, max_steps=3)
    steps, _ = _read_rrd(paths.rrd)
    actors = sorted(e.split("/")[2] for e in steps if e.startswith("world/actors/") and e.count("/") == 2)
    expected = {"peg_insertion": ["box_with_hole", "fixture", "peg"], "wrench": ["bolt_head", "bolt_stud", "fixture", "wrench"],
                "shallow_insertion": ["battery", "fixture", "phone"]}  # a new task adds its objects here
    assert card_name in expected, f"add {card_name}'s scene objects to this test"
    expected = expected[card_name]
    assert actors == expected
    for entity in [f"world/actors/{a}" for a in actors] + ["world/tcp_pose", "world/actors/fixture/box", "field/active"]:
        assert sorted(steps[entity]) == [0, 1, 2, 3], entity
    assert all("Transform3D:translation" in steps[f"world/actors/{a}"][0] for a in actors)
