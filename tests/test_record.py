"""Recording: a short scripted episode written to .rrd and .mp4, read back with rerun and imageio."""

from __future__ import annotations

import collections

import imageio.v2 as imageio
import numpy as np
import pytest
from rerun.chunk import RrdReader  # rerun-sdk 0.41 reads .rrd files here (rerun.dataframe is gone)

from fixture_bench.record import make_scripted_policy, record_episode
from fixture_bench.scripted import scripted_policies

PEG_ID = "FixturePegInsertion-v1"
STEPS = 10
SEED = 10000
PER_STEP = ("camera/base_camera/rgb", "world/peg_tip_pos", "world/tcp", "world/hole_pos_estimate", "world/hole_pos_true",
            "world/fixture", "fixture/pose/x", "fixture/pose/y", "fixture/pose/theta", "fixture/present")
PER_ACTION = ("action/0", "action/1", "action/2", "reward", "success")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    paths = record_episode(PEG_ID, "wall_probe", "optimal", SEED, out, max_steps=STEPS)
    return out, paths


def _read_rrd(path):
    """entity path -> {step: record-batch row data} from the rrd's chunks."""
    steps = collections.defaultdict(dict)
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
            steps[entity][s] = {n: v[i] for n, v in cols.items()}
    return steps, static


def test_files_are_written(recording):
    out, paths = recording
    assert paths.rrd == out / f"{PEG_ID}_wall_probe_optimal_seed{SEED}.rrd" and paths.rrd.stat().st_size > 0
    assert paths.mp4 == out / f"{PEG_ID}_wall_probe_optimal_seed{SEED}.mp4" and paths.mp4.stat().st_size > 0
    assert paths.seed == SEED
    # 10 steps are too few for the probe to insert the peg, so the episode runs to max_steps
    assert paths.steps == STEPS and paths.success is False
    assert sorted(p.name for p in out.iterdir()) == sorted([paths.rrd.name, paths.mp4.name]), "temporary files left behind"


def test_rrd_has_every_entity_on_the_step_timeline(recording):
    _, paths = recording
    steps, static = _read_rrd(paths.rrd)
    for entity in PER_STEP:
        assert sorted(steps[entity]) == list(range(STEPS + 1)), entity
    for entity in PER_ACTION:
        assert sorted(steps[entity]) == list(range(1, STEPS + 1)), entity
    assert "description" in static
    # the policy-visible fixture_pose is not a world point
    assert "world/fixture_pose" not in steps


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
    assert all(steps["fixture/present"][s]["Scalars:scalars"] == [1.0] for s in range(STEPS + 1))
    actions = np.array([[steps[f"action/{i}"][s]["Scalars:scalars"][0] for i in range(3)] for s in range(1, STEPS + 1)])
    assert np.all(np.abs(actions) <= 1.0) and np.abs(actions).sum() > 0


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
    ],
)
def test_bad_arguments(tmp_path, kwargs, message):
    args = dict(env_id=PEG_ID, policy_name="wall_probe", fixture="optimal", seed=0, out_dir=tmp_path) | kwargs
    with pytest.raises(ValueError, match=message):
        record_episode(**args)
    assert not any(tmp_path.iterdir())


def test_policy_registry():
    reg = scripted_policies()
    assert "wall_probe" in reg
    policy = make_scripted_policy("wall_probe", num_envs=1)
    assert type(policy) is reg["wall_probe"] and policy.num_envs == 1
    # every registered constructor (classes and partials) takes num_envs and device
    for name in reg:
        assert make_scripted_policy(name, num_envs=2, device="cpu").num_envs == 2, name
