"""Recording: short evaluation episodes (scripted, and from a learner checkpoint) written to .rrd, .mp4, .gif and PNG
frames, read back with rerun, imageio and PIL."""

from __future__ import annotations

import collections

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader  # rerun-sdk 0.41 reads .rrd files here (rerun.dataframe is gone)

from fixture_bench.cards import load_card
from fixture_bench.learners.sac import SACConfig, train as sac_train
from fixture_bench.harness.record import main as record_main, make_scripted_policy, record_episode
from fixture_bench.scripted import scripted_policies

PEG_ID = "FixturePegInsertion-v2"
STEPS = 10
SEED = 10000
MOVING = ("world/actors/peg", "world/tcp_pose", "world/peg_pose", "world/robot/panda_hand", "world/robot/panda_leftfinger")
STILL = ("world/actors/box_with_hole", "world/actors/fixture", "world/actors/fixture/mesh", "world/actors/table-workspace",
         "world/robot/panda_link0")
"""Logged at step 0 only: they do not move in this episode (a pose is logged again where it changes)."""
PER_STEP = ("camera/base_camera/rgb", "world/peg_tip_pos", "world/hole_pos_estimate", "world/hole_pos_true",
            "fixture/pose/x", "fixture/pose/y", "fixture/pose/theta", "fixture/present",
            "field/active", "field/magnitude_m", "world/field", "info/insertion_depth", "info/peg_hole_radial_distance",
            "held/tilt_deg", "contact/peg/net_N", "contact/fixture/net_N", "contact/peg/with_fixture_N",
            "contact/peg/with_box_with_hole_N", "contact/peg/with_panda_leftfinger_N", "robot/qpos/panda_joint1") + MOVING
PER_ACTION = ("action/0", "action/1", "action/2", "reward", "success")
STATIC = ("description", "world/actors/peg/mesh", "world/actors/box_with_hole/mesh", "world/actors/table-workspace/mesh",
          "world/robot/panda_hand/mesh", "world/robot/panda_leftfinger/mesh", "world/render_camera")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    paths = record_episode(PEG_ID, "wall_probe", "optimal", SEED, out, max_steps=STEPS)
    return out, paths


def _read_rrd(path):
    """(entity path -> {step: record-batch row data}, static entity path -> row data) from the rrd's chunks."""
    steps = collections.defaultdict(lambda: collections.defaultdict(dict))
    static = collections.defaultdict(dict)
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        entity = chunk.entity_path.lstrip("/")
        # rerun's own columns (row ids, the wall-clock log_time) are not ours to check
        cols = {n: batch.column(n).to_pylist() for n in batch.schema.names if n not in ("log_time", "rerun.controls.RowId")}
        if "step" not in batch.schema.names:
            static[entity].update({n: c[0] for n, c in cols.items() if c and c[0] is not None})
            continue
        for i, s in enumerate(cols["step"]):
            steps[entity][s].update({n: v[i] for n, v in cols.items() if v[i] is not None})
    return steps, static


def _translation(row) -> np.ndarray:
    return np.asarray(row["Transform3D:translation"])


def _mesh_vertices(row) -> np.ndarray:
    return np.asarray(row["Mesh3D:vertex_positions"], dtype=float).reshape(-1, 3)


def _in_world(points: np.ndarray, transform_row, inverse: bool = False) -> np.ndarray:
    """Body-frame points ``(n, 3)`` placed at a logged transform (translation and rerun's xyzw quaternion), or with
    ``inverse`` world points brought into the body's frame."""
    x, y, z, w = np.asarray(transform_row["Transform3D:quaternion"], dtype=float).reshape(4)
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    t = _translation(transform_row).reshape(3)
    return (points - t) @ rot if inverse else points @ rot.T + t


def _scalar_series(steps, entity: str) -> np.ndarray:
    return np.array([steps[entity][s]["Scalars:scalars"][0] for s in sorted(steps[entity])])


def _env_class(env_id: str):
    from mani_skill.utils.registration import REGISTERED_ENVS

    return REGISTERED_ENVS[env_id].cls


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
    for entity in STILL:
        assert sorted(steps[entity]) == [0], entity
    for entity in STATIC:
        assert entity in static and entity not in steps, entity
    # the fixture pose parameters are scalars, not a world pose; the ground (an unbounded plane) is not drawn
    assert "world/fixture_pose" not in steps
    assert not any(e.startswith("world/actors/ground") for e in list(steps) + list(static))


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
    # the wall stands still at its pose (logged once); its mesh is the card's fixture box; no field in this condition
    env = gym.make(PEG_ID, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu")
    half = np.asarray(env.unwrapped.fixture_spec.geometry.half_size_m)
    env.close()
    vertices = _mesh_vertices(steps["world/actors/fixture/mesh"][0])
    assert np.allclose(vertices.max(0), half, atol=1e-6) and np.allclose(vertices.min(0), -half, atol=1e-6)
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
    """A tiny SAC run's checkpoint as the policy: two episodes, each its own .rrd, .mp4 and (--gif) .gif, actions from
    the network."""
    cfg = SACConfig(num_envs=1, total_timesteps=40, learning_starts=30, batch_size=8, utd_ratio=1.0,
                    checkpoint_interval_steps=40, log_interval_steps=20, runs_dir=tmp_path / "runs", run_name="tiny",
                    env_kwargs={"max_episode_steps": 20})
    sac_train(cfg)
    ckpt = tmp_path / "runs" / "tiny" / "checkpoints" / "step_00000040.pt"
    out = tmp_path / "rec"
    code = record_main(["--task", "peg_insertion", "--condition", "none", "--checkpoint", str(ckpt), "--episodes", "2",
                        "--max-steps", str(STEPS), "--out-dir", str(out), "--gif"])
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"{PEG_ID}_sac-step40_none_seed{s}.{ext}" for s in (SEED, SEED + 1) for ext in ("rrd", "mp4", "gif"))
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
        (dict(gif="yes"), r"gif must be True or False, got 'yes'"),
        (dict(frames=1), r"frames must be True or False, got 1"),
    ],
    ids=["unknown-policy", "negative-seed", "zero-steps", "num-envs", "fixture-kwarg", "name-escapes", "reward-mode",
         "policy-and-checkpoint", "neither", "missing-checkpoint", "gif-not-bool", "frames-not-bool"],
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


def test_a_checkpoint_is_recorded_under_its_own_control_mode_only(tmp_path, tiny_sac_checkpoint):
    ckpt = torch.load(tiny_sac_checkpoint, weights_only=True)
    ckpt["config"]["env_kwargs"]["control_mode"] = "pd_ee_impedance_pos_held"
    torch.save(ckpt, tmp_path / "impedance.pt")
    with pytest.raises(ValueError, match=r"trained with control_mode='pd_ee_impedance_pos_held', not 'pd_ee_delta_pos_held'"):
        record_episode(PEG_ID, None, "optimal", 0, tmp_path / "out", checkpoint=tmp_path / "impedance.pt",
                       env_kwargs={"control_mode": "pd_ee_delta_pos_held"})
    assert not (tmp_path / "out").exists()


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


TASKS = ("peg_insertion", "wrench", "shallow_insertion")
TASK_STEPS = 6
SCENE = {"peg_insertion": ["box_with_hole", "fixture", "peg", "table-workspace"],
         "wrench": ["bolt_head", "bolt_stud", "fixture", "table-workspace", "wrench"],
         "shallow_insertion": ["battery", "fixture", "phone", "table-workspace"]}
"""The actors each task's recording draws: every one of its scene but the ground (a new task adds its objects here)."""
HELD = {"peg_insertion": ("peg", ("peg_radius_m", "peg_radius_m", "peg_length_m"), (2, 2, 1)),
        "wrench": ("wrench", (None, None, "wrench_thickness_m"), (0, 0, 1)),
        "shallow_insertion": ("battery", ("battery_length_m", "battery_width_m", "battery_thickness_m"), (1, 1, 1))}
"""The held object and its collision extents along its local x, y, z: (task config field, factor) per axis, None where
the shape is not one number (the wrench's jaw)."""
METRICS = {"peg_insertion": ("insertion_depth", "peg_hole_radial_distance"), "wrench": ("bolt_angle_deg", "wrench_tilt_deg"),
           "shallow_insertion": ("battery_slot_offset", "battery_tilt_deg")}
"""Per task, what its info computes that the recording must hold as scalars, each changing over the first steps."""
RENDER_FOV_RAD = 1.0
"""The human render camera's vertical field of view (FixtureTaskEnv's render camera config), 512x512."""


@pytest.fixture(scope="module", params=TASKS, ids=TASKS)
def task_recording(request, tmp_path_factory):
    """A short recording of each task's card probe, optimal fixture, with the gif and the PNG frames."""
    card = load_card(request.param)
    kwargs = card.condition_kwargs("optimal")
    out = tmp_path_factory.mktemp(f"rec_{request.param}")
    fixture = kwargs.pop("fixture")
    paths = record_episode(card.env_id, card.scripted_probe, fixture, SEED, out, env_kwargs=kwargs, max_steps=TASK_STEPS,
                           gif=True, frames=True)
    steps, static = _read_rrd(paths.rrd)
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu", fixture=fixture,
                   **kwargs)
    try:  # the sizes the recorded env was built with
        sizes = dict(fixture_half=np.asarray(env.unwrapped.fixture_spec.geometry.half_size_m), config=env.unwrapped.cfg)
    finally:
        env.close()
    return card, paths, steps, static | {"sizes": sizes}


def test_every_task_draws_its_scene_from_the_collision_shapes(task_recording):
    """Each actor but the ground, and each robot link with a collision shape, as a mesh in its body's frame: static, but
    the fixture's (drawn while present); the held object's and the fixture's extents are their configured sizes."""
    card, paths, steps, static = task_recording
    actors = sorted({e.split("/")[2] for e in list(steps) + list(static) if e.startswith("world/actors/")})
    assert actors == SCENE[card.name]
    for name in actors:
        where = steps if name == "fixture" else static
        row = where[f"world/actors/{name}/mesh"][0] if name == "fixture" else where[f"world/actors/{name}/mesh"]
        vertices, normals = _mesh_vertices(row), np.asarray(row["Mesh3D:vertex_normals"]).reshape(-1, 3)
        assert len(vertices) >= 36 and len(vertices) % 3 == 0 and normals.shape == vertices.shape, name
        assert np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-4), name
        assert min(steps[f"world/actors/{name}"]) == 0, name
    links = sorted(e.split("/")[2] for e in static if e.startswith("world/robot/"))
    assert links == sorted(["panda_hand", "panda_leftfinger", "panda_rightfinger"] + [f"panda_link{i}" for i in range(8)])
    # the sizes: the fixture's box, and the held object's shape in its own frame
    half = static["sizes"]["fixture_half"]
    fixture = _mesh_vertices(steps["world/actors/fixture/mesh"][0])
    assert np.allclose(fixture.max(0), half, atol=1e-6) and np.allclose(fixture.min(0), -half, atol=1e-6)
    held, fields, factors = HELD[card.name]
    config = static["sizes"]["config"]
    extent = np.ptp(_mesh_vertices(static[f"world/actors/{held}/mesh"]), axis=0)
    for axis, (field, factor) in enumerate(zip(fields, factors)):
        if field is not None:
            assert extent[axis] == pytest.approx(factor * getattr(config, field), abs=1e-6), (held, axis, extent)
    # the meshes sit where the bodies are: the table's top is the world's z = 0 (ManiSkill's table scene), and the
    # held object's recorded point (the peg's tip, the battery's lower edge) lies on the face of its mesh's box once
    # brought into the frame of the object's logged pose
    table = _in_world(_mesh_vertices(static["world/actors/table-workspace/mesh"]), steps["world/actors/table-workspace"][0])
    assert table[:, 2].max() == pytest.approx(0.0, abs=1e-5)
    point = {"peg_insertion": "peg_tip_pos", "wrench": None, "shallow_insertion": "battery_edge_pos"}[card.name]
    if point is not None:
        at = max(s for s in steps[f"world/actors/{held}"])
        local = _in_world(np.asarray(steps[f"world/{point}"][at]["Points3D:positions"][0]).reshape(1, 3),
                          steps[f"world/actors/{held}"][at], inverse=True)[0]
        vertices = _mesh_vertices(static[f"world/actors/{held}/mesh"])
        lo, hi = vertices.min(0), vertices.max(0)
        assert np.all(local >= lo - 1e-5) and np.all(local <= hi + 1e-5), (point, local, lo, hi)
        assert np.minimum(local - lo, hi - local).min() < 1e-5, (point, local, lo, hi)
    # the moving bodies move: the held object, the hand and the fingers
    for entity in (f"world/actors/{held}", "world/robot/panda_hand", "world/robot/panda_leftfinger"):
        logged = sorted(steps[entity])
        assert len(logged) > TASK_STEPS // 2, (entity, logged)
        assert not np.allclose(_translation(steps[entity][logged[0]]), _translation(steps[entity][logged[-1]]), atol=1e-4), entity


def test_every_task_logs_what_its_info_computes_per_step(task_recording):
    card, paths, steps, _ = task_recording
    held = HELD[card.name][0]
    every = list(range(TASK_STEPS + 1))
    scalars = [f"info/{k}" for k in METRICS[card.name] + ("reference_distance",)]
    scalars += ["held/tilt_deg", f"contact/{held}/net_N", "contact/fixture/net_N", f"contact/{held}/with_fixture_N",
                f"contact/{held}/with_panda_leftfinger_N", f"contact/{held}/with_panda_rightfinger_N"]
    scalars += [f"robot/qpos/panda_joint{i}" for i in range(1, 8)] + ["robot/qpos/panda_finger_joint1"]
    for entity in scalars:
        assert sorted(steps[entity]) == every, entity
        assert np.isfinite(_scalar_series(steps, entity)).all(), entity
    for entity in [f"info/{k}" for k in METRICS[card.name]] + ["held/tilt_deg", "robot/qpos/panda_joint2"]:
        values = _scalar_series(steps, entity)
        assert np.ptp(values) > 0, f"{entity} does not change over {TASK_STEPS} steps: {values}"
    for entity in scalars:
        if entity.startswith("contact/"):
            assert (_scalar_series(steps, entity) >= 0).all(), entity
    # the policy's steps touch the held object (the grip, or the object against the scene): some force is logged
    assert _scalar_series(steps, f"contact/{held}/net_N").max() + _scalar_series(steps, f"contact/{held}/with_panda_leftfinger_N").max() > 0


def _look_at_pixel(eye, target, point, size: int = 512) -> tuple[float, float]:
    """Where ``point`` falls in the image of a camera at ``eye`` looking at ``target`` (SAPIEN's look_at, world z up),
    pixel coordinates with the top-left pixel's centre at (0.5, 0.5): computed here from the geometry alone."""
    eye, target, point = (np.asarray(v, dtype=float) for v in (eye, target, point))
    forward = (target - eye) / np.linalg.norm(target - eye)
    left = np.cross([0.0, 0.0, 1.0], forward)
    left /= np.linalg.norm(left)
    up = np.cross(forward, left)
    d = point - eye
    focal = size / 2 / np.tan(RENDER_FOV_RAD / 2)
    return size / 2 - focal * (d @ left) / (d @ forward), size / 2 - focal * (d @ up) / (d @ forward)


def _marker_pixels(image: np.ndarray, rgb) -> np.ndarray:
    """(x, y) pixel-centre coordinates of the pixels of exactly this colour."""
    ys, xs = np.nonzero(np.all(image[..., :3] == np.asarray(rgb), axis=-1))
    return np.stack([xs + 0.5, ys + 0.5], -1)


def test_every_task_writes_frames_with_the_estimate_and_the_truth_drawn(task_recording):
    """The gif and the PNGs hold the episode's frames (one after reset, one per step); on them the estimate's cross is
    centred on the estimate's pixel and the truth's ring around the true point's, both projected here from the render
    camera's look-at and field of view (not with the recorder's matrices)."""
    from PIL import Image

    from fixture_bench.harness.record import ESTIMATE_RGB, TRUE_RGB

    card, paths, steps, _ = task_recording
    assert paths.gif.name == paths.rrd.stem + ".gif" and paths.frames.name == paths.rrd.stem + "_frames"
    pngs = sorted(p.name for p in paths.frames.iterdir())
    assert pngs == [f"frame_{i:04d}.png" for i in range(TASK_STEPS + 1)]
    gif = Image.open(paths.gif)
    assert gif.n_frames == TASK_STEPS + 1 and gif.info["duration"] == 50 and gif.size == (512, 512)
    ref = _env_class(card.env_id).reference_name
    eye, target = _env_class(card.env_id).render_camera_look_at
    for s in (0, TASK_STEPS):
        est = np.asarray(steps[f"world/{ref}_pos_estimate"][s]["Points3D:positions"][0])
        true = np.asarray(steps[f"world/{ref}_pos_true"][s]["Points3D:positions"][0])
        want_est, want_true = _look_at_pixel(eye, target, est), _look_at_pixel(eye, target, true)
        gif.seek(s)
        for image in (np.asarray(Image.open(paths.frames / f"frame_{s:04d}.png").convert("RGB")), np.asarray(gif.convert("RGB"))):
            cross = _marker_pixels(image, ESTIMATE_RGB)
            ring = _marker_pixels(image, TRUE_RGB)
            assert len(cross) > 20 and len(ring) > 20
            assert np.allclose(cross.mean(0), want_est, atol=0.75), (s, cross.mean(0), want_est)
            # the cross is drawn over the ring: what is left of the ring lies at its radius about the true pixel
            r = np.linalg.norm(ring - np.asarray(want_true), axis=1)
            assert np.all(np.abs(r - 7) <= 1.0 + 0.75), (s, r.min(), r.max())


def test_gif_and_frames_are_never_overwritten(tmp_path):
    """An existing gif (or frames folder) refuses the recording before any file is written."""
    name = f"{PEG_ID}_wall_probe_optimal_seed{SEED}"
    (tmp_path / f"{name}.gif").write_bytes(b"keep")
    with pytest.raises(FileExistsError, match="never overwrites"):
        record_episode(PEG_ID, "wall_probe", "optimal", SEED, tmp_path, max_steps=2, gif=True)
    (tmp_path / f"{name}_frames").mkdir()
    with pytest.raises(FileExistsError, match="never overwrites"):
        record_episode(PEG_ID, "wall_probe", "optimal", SEED, tmp_path, max_steps=2, frames=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{name}.gif", f"{name}_frames"]
    assert (tmp_path / f"{name}.gif").read_bytes() == b"keep"


@pytest.mark.parametrize("card_name", TASKS, ids=TASKS)
def test_contact_forces_are_maniskills(card_name):
    """The recorder's contact forces, from one contact list per step, are what ManiSkill's own queries give: the held
    object's and the fixture's net force and the held object's force against each finger and against the fixture."""
    from fixture_bench import scripted
    from fixture_bench.harness.recording_scene import contact_forces_n

    card = load_card(card_name)
    kwargs = card.condition_kwargs("optimal")
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu", **kwargs)
    try:
        base = env.unwrapped
        env.reset(seed=SEED)
        policy = make_scripted_policy(card.scripted_probe, num_envs=1)
        policy.reset()
        held, fixture = base.held_actor, base.fixture
        fingers = [base.agent.finger1_link, base.agent.finger2_link]
        bodies = {a.name: a._objs[0] for a in (held, fixture)} | {f.name: f._objs[0].entity for f in fingers}  # actor, link
        pairs = [(held.name, other.name) for other in (fixture, *fingers)]
        touched = 0.0
        for _ in range(4):
            env.step(policy(scripted.observation_extras(base)))
            got = contact_forces_n(base.scene.px.get_contacts(), base.scene.timestep, bodies, pairs)
            for actor in (held, fixture):
                assert np.allclose(got[actor.name], actor.get_net_contact_forces()[0].numpy(), atol=1e-4), actor.name
            for other in (fixture, *fingers):
                want = base.scene.get_pairwise_contact_forces(held, other)[0].numpy()
                assert np.allclose(got[f"{held.name}|{other.name}"], want, atol=1e-4), other.name
            touched += sum(np.linalg.norm(got[f"{held.name}|{f.name}"]) for f in fingers)
        assert touched > 0, "the fingers never touched the held object: nothing was compared"
    finally:
        env.close()


def test_shape_meshes_have_the_shapes_sizes():
    """Boxes, cylinders and capsules (axis x, as PhysX's) become closed meshes of their sizes, with outward normals; a
    plane has none."""
    import sapien

    from fixture_bench.harness.recording_scene import body_mesh, shape_mesh

    mat = sapien.physx.PhysxMaterial(0.5, 0.5, 0.0)
    box = sapien.physx.PhysxCollisionShapeBox([0.1, 0.2, 0.3], mat)
    box.set_local_pose(sapien.Pose([1.0, 0.0, 0.0]))
    v, t = shape_mesh(box)
    assert np.allclose(v.min(0), [0.9, -0.2, -0.3]) and np.allclose(v.max(0), [1.1, 0.2, 0.3]) and t.shape == (12, 3)
    for cls, ends in ((sapien.physx.PhysxCollisionShapeCylinder, 0.05), (sapien.physx.PhysxCollisionShapeCapsule, 0.06)):
        v, t = shape_mesh(cls(0.01, 0.05, mat))
        assert np.allclose(v.max(0), [ends, 0.01, 0.01], atol=1e-7) and np.allclose(v.min(0), [-ends, -0.01, -0.01], atol=1e-7)
        # closed: every edge is shared by exactly two triangles
        edges = collections.Counter(tuple(sorted(e)) for tri in t for e in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])))
        assert set(edges.values()) == {2}, cls.__name__
    assert shape_mesh(sapien.physx.PhysxCollisionShapePlane(mat)) is None

    class Body:  # a component with these shapes (body_mesh reads only the shapes and the entity's visual)
        entity = sapien.Entity()

        def get_collision_shapes(self):
            return [box]

    mesh = body_mesh(Body())
    centre = np.array([1.0, 0.0, 0.0])
    faces = mesh.vertices.reshape(-1, 3, 3).mean(1)
    assert np.all(np.einsum("ij,ij->i", faces - centre, mesh.normals[::3]) > 0), "a normal points into the box"
    assert mesh.rgba == (150, 150, 150, 255)  # no visual: grey


@pytest.mark.parametrize("xy, on_image", [((10.5, 20.5), True), ((-3.0, 5.0), False), ((float("nan"), 1.0), False)],
                         ids=["inside", "left-of-image", "nan"])
def test_markers_are_drawn_where_asked(xy, on_image):
    from fixture_bench.harness.recording_scene import draw_marker

    img = np.zeros((32, 48, 3), np.uint8)
    assert draw_marker(img, xy, (255, 0, 255), "cross", radius=3, width=1) is on_image
    if on_image:
        ys, xs = np.nonzero(img[..., 0])
        assert (xs.mean() + 0.5, ys.mean() + 0.5) == pytest.approx(xy) and img[20, 10].tolist() == [255, 0, 255]
    with pytest.raises(ValueError, match="unknown marker 'star'; allowed: cross, ring"):
        draw_marker(img, xy, (1, 2, 3), "star")


def test_points_behind_the_camera_have_no_positive_depth():
    from fixture_bench.harness.recording_scene import project_points

    ext = np.hstack([np.eye(3), np.zeros((3, 1))])
    k = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    xy, z = project_points(np.array([[0.1, -0.2, 1.0], [0.0, 0.0, -1.0]]), ext, k)
    assert np.allclose(xy[0], [60, 20]) and z[0] == 1.0 and z[1] < 0
