"""The shared task contract, checked on every registered task (and peg specifics where a test says so):
fixture modes x observation modes, determinism, check_env, input validation, the hidden truth, frames,
layout seeds, the state round trip, the outer loop's context image and the sparse reward."""

from __future__ import annotations

import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from fixture_bench import make_single_env
from fixture_bench.scene.agents import EE_DELTA_POS_LIMIT_M
from fixture_bench.scene.fixtures import PARKED_POSITION
from fixture_bench.scripted import observation_extras
from fixture_bench.tasks import FIXTURE_MODES, TASK_IDS, UncertaintyConfig
from fixture_bench.tasks.base import FAR_DISTANCE_M, FAR_REWARD, SUCCESS_REWARD

pytestmark = pytest.mark.timeout(120)  # a hang fails instead of blocking (the slowest test takes ~15 s)

PEG_ID = "FixturePegInsertion-v2"
"""Tests that drive the peg (its geometry, its scripted motions) name it; the rest run on every task."""
assert PEG_ID in TASK_IDS

STEP_OBS_MODES = ("state", "state_dict")
"""Observation modes stepped in every fixture mode; "rgb" (~25 ms a capture) gets its own short smoke test."""


# --------------------------------------------------------------------------------------------- #
# helpers
# --------------------------------------------------------------------------------------------- #
def random_actions(env, n: int, seed: int) -> torch.Tensor:
    space = env.unwrapped.single_action_space
    rng = np.random.default_rng(seed)
    return torch.as_tensor(rng.uniform(space.low, space.high, size=(n, *space.shape)), dtype=torch.float32)


def truth(u, info) -> torch.Tensor:
    return info[f"{u.reference_name}_pos_true"]


def expected_task_pose(u, mode: str, task_poses, task_id) -> torch.Tensor:
    """Task-frame pose ``(1, d)`` the fixture of ``mode`` should have after a reset (not for "none")."""
    if mode == "custom":
        return task_poses[task_id]["custom"][None]
    return u._reference_fixture_poses_task()[mode]


def assert_fixture_at(u, pose_task: torch.Tensor, origin: torch.Tensor, atol=1e-5):
    """The fixture actor sits where ``pose_task`` (task frame) around ``origin`` (world) says."""
    pos, quat = u.fixture_spec.to_world(pose_task, origin)
    actual = u.fixture.pose
    torch.testing.assert_close(actual.p, pos, atol=atol, rtol=0)
    # compare rotations up to the quaternion's sign
    dot = (actual.q * quat).sum(-1).abs()
    assert bool((dot > 1 - 1e-6).all()), f"fixture orientation {actual.q.tolist()} != expected {quat.tolist()}"


def assert_obs_in_space(obs, space, path="obs"):
    if isinstance(space, gym.spaces.Dict):
        assert set(obs.keys()) == set(space.spaces.keys()), f"{path}: keys {sorted(obs)} != {sorted(space.spaces)}"
        for k, sub in space.spaces.items():
            assert_obs_in_space(obs[k], sub, f"{path}[{k!r}]")
        return
    assert tuple(obs.shape[1:]) == tuple(space.shape), f"{path}: shape {tuple(obs.shape)} vs space {space.shape}"
    if obs.dtype.is_floating_point:
        assert bool(torch.isfinite(obs).all()), f"{path} has NaN/inf"


def contains_window(vec: torch.Tensor, target: torch.Tensor, atol: float) -> bool:
    """Whether some contiguous slice of ``vec`` equals ``target`` within ``atol``."""
    k = target.numel()
    windows = vec.unfold(0, k, 1)  # (len - k + 1, k)
    return bool(((windows - target[None]).abs().max(dim=1).values <= atol).any())


# --------------------------------------------------------------------------------------------- #
# registration, smoke steps, determinism
# --------------------------------------------------------------------------------------------- #
def test_peg_registration_and_defaults(shared_env):
    spec = gym.spec(PEG_ID)
    assert spec.max_episode_steps == 100
    env = shared_env(PEG_ID, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    assert u.control_mode == "pd_ee_delta_pos_held"
    assert u.single_action_space.shape == (3,)
    np.testing.assert_array_equal(u.single_action_space.low, -1.0)
    np.testing.assert_array_equal(u.single_action_space.high, 1.0)
    assert u.reward_mode == "sparse"  # the paper's reward is the default
    assert u.fixture_pose_names == ("x", "y", "theta")


@pytest.mark.parametrize("obs_mode", STEP_OBS_MODES)
@pytest.mark.parametrize("mode", FIXTURE_MODES)
def test_smoke_steps(task_id, mode, obs_mode, shared_env, fixture_mode_kwargs, task_poses):
    env = shared_env(task_id, obs_mode=obs_mode, **fixture_mode_kwargs(task_id, mode))
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    assert_obs_in_space(obs, u.single_observation_space)
    origin = truth(u, info)
    present = mode != "none"
    if present:
        assert_fixture_at(u, expected_task_pose(u, mode, task_poses, task_id), origin)
    else:
        torch.testing.assert_close(u.fixture.pose.p, torch.tensor([PARKED_POSITION]))
    assert u.fixture_present.tolist() == [present] and info["fixture_present"].tolist() == [present]
    assert info["fixture_mode"] == mode
    for a in random_actions(env, 5, seed=1):
        obs, reward, terminated, truncated, info = env.step(a[None])
        assert_obs_in_space(obs, u.single_observation_space)
        assert reward.shape == (1,) and bool(torch.isfinite(reward).all())
        assert terminated.dtype == torch.bool and truncated.dtype == torch.bool
    if present:  # a kinematic fixture stays where it was put, whatever hit it
        assert_fixture_at(u, expected_task_pose(u, mode, task_poses, task_id), origin)


def test_rgb_smoke_and_context_leaves_the_camera_alone(task_id, shared_env):
    env = shared_env(task_id, obs_mode="rgb", fixture="optimal")
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    images = {name: d["rgb"] for name, d in obs["sensor_data"].items()}
    assert images, "rgb obs has no camera"
    for name, img in images.items():
        assert img.dtype == torch.uint8 and img.shape[0] == 1 and img.shape[-1] == 3, (name, img.shape)
        assert float(img.float().std()) > 5.0, f"{name} renders a blank image"
    assert not any(k.endswith("_true") for k in obs["extra"]), "the truth leaked into the rgb obs"
    for a in random_actions(env, 2, seed=2):
        obs, reward, *_ = env.step(a[None])
    before = {n: d["rgb"].clone() for n, d in u.get_obs()["sensor_data"].items()}
    u.fixture_context()  # hides the robot, peg and fixture while it renders; must show them again
    after = {n: d["rgb"] for n, d in u.get_obs()["sensor_data"].items()}
    for n in before:
        assert torch.equal(before[n], after[n]), f"{n} changed after fixture_context()"
    if task_id == PEG_ID:
        assert images["base_camera"].shape == (1, 120, 160, 3)  # the paper's (H, W)


@pytest.mark.parametrize("obs_mode", STEP_OBS_MODES)
@pytest.mark.parametrize("mode", FIXTURE_MODES)
def test_same_seed_same_rollout(task_id, mode, obs_mode, shared_env, make_env, fixture_mode_kwargs):
    kwargs = dict(obs_mode=obs_mode, **fixture_mode_kwargs(task_id, mode))
    env = shared_env(task_id, **kwargs)
    actions = random_actions(env, 50, seed=7)

    def rollout(e, seed):
        obs, _ = e.reset(seed=seed)
        flat = [_flat(obs)]
        rewards = []
        for a in actions:
            obs, r, *_ = e.step(a[None])
            flat.append(_flat(obs))
            rewards.append(r.clone())
        return torch.stack(flat), torch.cat(rewards)

    o1, r1 = rollout(env, 11)
    o_other, _ = rollout(env, 12)
    o2, r2 = rollout(env, 11)
    o3, r3 = rollout(make_env(task_id, **kwargs), 11)
    assert torch.equal(o1, o2) and torch.equal(r1, r2), "two resets with one seed diverged in one env"
    assert torch.equal(o1, o3) and torch.equal(r1, r3), "two envs with one seed diverged"
    assert float((o1 - o_other).abs().max()) > 1e-3, "another seed gave the same episode"


def _flat(obs) -> torch.Tensor:
    if isinstance(obs, dict):
        return torch.cat([_flat(obs[k]) for k in sorted(obs)])
    return obs.reshape(-1).float().clone()


def test_motor_noise_is_seeded_and_acts(task_id, make_env):
    noisy = make_env(task_id, obs_mode="state", fixture="optimal", uncertainty=dict(motor_noise=0.2))
    clean = make_env(task_id, obs_mode="state", fixture="optimal")
    actions = torch.zeros(10, noisy.unwrapped.single_action_space.shape[0])

    def rollout(e, seed):
        e.reset(seed=seed)
        return torch.stack([e.step(a[None])[0][0].clone() for a in actions])

    a, b, c = rollout(noisy, 3), rollout(noisy, 3), rollout(clean, 3)
    assert torch.equal(a, b)
    # std 0.2 of the ±2 cm action range is ~4 mm of commanded motion per step; zero actions alone hold still
    assert float((a - c).abs().max()) > 5e-3


# --------------------------------------------------------------------------------------------- #
# check_env and make_single_env
# --------------------------------------------------------------------------------------------- #
def _single(task_id, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_single_env(task_id, **kwargs)


@pytest.mark.parametrize("obs_mode", STEP_OBS_MODES)
def test_check_env(task_id, obs_mode):
    env = _single(task_id, obs_mode=obs_mode, fixture="optimal")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_single_env_is_numpy_and_seeded(task_id):
    env = _single(task_id, obs_mode="state", fixture="optimal")
    try:
        obs, info = env.reset(seed=5)
        assert isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.ndim == 1
        assert env.observation_space.contains(obs)
        obs2, *_ = env.reset(seed=5)
        np.testing.assert_array_equal(obs, obs2)
        out = env.step(env.action_space.sample())
        assert isinstance(out[0], np.ndarray) and isinstance(out[1], float)
        assert isinstance(out[2], bool) and isinstance(out[3], bool) and isinstance(out[4], dict)
    finally:
        env.close()
    for bad in (dict(num_envs=2), dict(sim_backend="physx_cuda")):
        with pytest.raises(ValueError, match=f"do not pass {next(iter(bad))}"):
            make_single_env(task_id, **bad)


# --------------------------------------------------------------------------------------------- #
# bad input: each raises ValueError naming the bad value
# --------------------------------------------------------------------------------------------- #
def _bad_poses(u):
    space = u.fixture_spec.pose_space(u.fixture_frame)
    d = space.dim
    ok = list(u.optimal_fixture_pose[0].tolist())
    out_val = round(space.high[0] + 0.25, 3)
    return [
        ("shape", ok[:-1], rf"shape \({d},\) or \(1, {d}\).*got shape \({d - 1},\)"),
        ("batch", [ok, ok], rf"got shape \(2, {d}\)"),
        ("nan", [float("nan")] + ok[1:], r"NaN or inf: \[nan"),
        ("inf", ok[:-1] + [float("-inf")], r"NaN or inf: .*-inf\]"),
        ("bounds", [out_val] + ok[1:], rf"{space.names[0]}={out_val:g} {space.units[0]} is outside the pose space \[{space.low[0]:g}, {space.high[0]:g}\]"),
    ]


def test_bad_fixture_pose_on_reset_raises_and_env_recovers(task_id, shared_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    clean, _ = env.reset(seed=0)
    clean = clean.clone()
    for name, pose, pattern in _bad_poses(u):
        with pytest.raises(ValueError, match=pattern):
            env.reset(seed=0, options={"fixture_pose": pose})
    obs, _ = env.reset(seed=0)
    assert torch.equal(obs, clean), "a rejected reset left state behind"


@pytest.mark.parametrize("which", ["shape", "nan", "bounds"])
def test_bad_fixture_pose_at_construction(task_id, which, shared_env, make_env):
    u = shared_env(task_id, obs_mode="state", fixture="optimal").unwrapped
    u.reset(seed=0)
    _, pose, pattern = next(p for p in _bad_poses(u) if p[0] == which)
    with pytest.raises(ValueError, match=pattern):
        make_env(task_id, obs_mode="state", fixture="custom", fixture_pose=pose)


def _infeasible_pose(u) -> list[float]:
    """A pose inside the pose space whose fixture is infeasible in the current layout: the corners of the
    space and the ends of its axes hang over the edge of (or into) the task's bodies."""
    space = u.fixture_spec.pose_space(u.fixture_frame)
    lo, hi = np.asarray(space.low), np.asarray(space.high)
    candidates = [hi.copy(), lo.copy()]
    for i in range(space.dim):
        for end in (lo, hi):
            p = np.zeros(space.dim)
            p[i] = end[i]
            candidates.append(p)
    for p in candidates:
        if not bool(u.fixture_pose_feasible(p)[0]):
            return p.tolist()
    raise AssertionError(f"no infeasible pose among the pose space's corners and axis ends: {candidates}")


def test_feasibility_is_a_bool_per_env_and_infeasible_poses_raise(task_id, shared_env, make_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    env.reset(seed=0)
    ok = u.fixture_pose_feasible(u.optimal_fixture_pose)
    assert ok.dtype == torch.bool and ok.shape == (u.num_envs,) and ok.tolist() == [True]
    bad = _infeasible_pose(u)
    assert u.fixture_pose_feasible(bad).tolist() == [False]  # no exception: the outer loop scores it
    with pytest.raises(ValueError, match=r"is infeasible: the fixture would overlap") as e:
        env.reset(seed=0, options={"fixture_pose": bad})
    # the message names the pose (task frame; this env's frame is the task frame)
    named = re.match(r"fixture_pose \[([^\]]*)\]", str(e.value))
    assert named, str(e.value)
    np.testing.assert_allclose([float(v) for v in named.group(1).split(",")], bad, atol=1e-6)
    with pytest.raises(ValueError, match="outside the pose space"):  # out of the space is an error, not False
        u.fixture_pose_feasible([u.fixture_spec.pose_space("task").high[0] + 1.0] + [0.0] * (len(bad) - 1))
    with pytest.raises(ValueError, match="is infeasible"):
        make_env(task_id, obs_mode="state", fixture="custom", fixture_pose=bad)


def test_peg_feasibility_edges(shared_env):
    """The wall must stand on the box's top face; touching its edge is allowed."""
    env = shared_env(PEG_ID, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    env.reset(seed=0)
    edge = u.cfg.box_half_xy_m - u.cfg.wall_thickness_m / 2
    assert u.fixture_pose_feasible([edge, 0.0, 0.0]).tolist() == [True]  # flush with the edge
    assert u.fixture_pose_feasible([edge + 0.001, 0.0, 0.0]).tolist() == [False]  # 1 mm over it
    assert u.fixture_pose_feasible([0.0, 0.0, math.pi / 2]).tolist() == [True]
    # turned 90 deg at the edge, the 8 cm wall sticks 3.5 cm over
    assert u.fixture_pose_feasible([edge, 0.0, math.pi / 2]).tolist() == [False]


@pytest.mark.parametrize("where", ["construction", "reset"])
def test_unknown_fixture_mode(task_id, where, shared_env, make_env):
    pattern = r"unknown fixture mode 'bogus'; allowed: " + ", ".join(FIXTURE_MODES)
    if where == "construction":
        with pytest.raises(ValueError, match=pattern):
            make_env(task_id, obs_mode="state", fixture="bogus")
    else:
        env = shared_env(task_id, obs_mode="state", fixture="optimal")
        with pytest.raises(ValueError, match=pattern):
            env.reset(seed=0, options={"fixture": "bogus"})


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(fixture="custom"), r"fixture='custom' needs fixture_pose"),
        (dict(fixture="optimal", fixture_pose=(0.0, 0.0, 0.0)), r"only used with fixture='custom', got fixture='optimal'"),
        (dict(fixture="none", potential_field=True), r"potential_field=True needs a fixture pose"),
        (dict(fixture="optimal", fixture_frame="world"), r"unknown fixture frame 'world'; allowed: task, table"),
        (dict(fixture="optimal", field_config=dict(gain_m=-1.0)), r"PotentialFieldConfig.gain_m must be a finite number >= 0, got -1"),
        (dict(fixture="optimal", uncertainty=dict(sigma_along_m=-0.01)), r"UncertaintyConfig.sigma_along_m .* got -0.01"),
        (dict(fixture="optimal", uncertainty=dict(sigma_across_m=float("nan"))), r"UncertaintyConfig.sigma_across_m .* got nan"),
        (dict(fixture="optimal", uncertainty=dict(sigma=0.01)), r"bad uncertainty: .*'sigma'"),
        (dict(fixture="optimal", uncertainty="noisy"), r"uncertainty must be a UncertaintyConfig or a dict, got str"),
        (dict(fixture="optimal", layout_seed=[1, 2]), r"layout_seed must be one int .* got \[1, 2\]"),
    ],
    ids=["custom-no-pose", "pose-not-custom", "field-none", "frame", "field-gain", "sigma-neg", "sigma-nan",
         "uncertainty-key", "uncertainty-type", "layout-seed-count"],
)
def test_bad_construction_kwargs(task_id, kwargs, pattern, make_env):
    with pytest.raises(ValueError, match=pattern):
        make_env(task_id, obs_mode="state", **kwargs)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")], ids=["nan", "inf", "-inf"])
def test_nonfinite_action_is_rejected_before_the_simulator(task_id, bad, shared_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    env.reset(seed=0)
    env.step(random_actions(env, 1, seed=3))
    before = u.get_state().clone()
    steps = u.elapsed_steps.clone()
    action = torch.zeros(1, u.single_action_space.shape[0])
    action[0, -1] = bad
    with pytest.raises(ValueError, match=r"action contains NaN or inf: \[\[.*" + ("nan" if bad != bad else "inf")):
        env.step(action)
    assert torch.equal(u.get_state(), before), "the simulator moved on a rejected action"
    assert torch.equal(u.elapsed_steps, steps)


def test_bad_action_shape_and_clipping(task_id, shared_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    d = u.single_action_space.shape[0]
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"action must have shape \({d},\) or \(num_envs, {d}\), got \(1, {d + 1}\)"):
        env.step(torch.zeros(1, d + 1))
    # out-of-range actions are clipped to [-1, 1], as ManiSkill does: the same step as the clipped action
    big = torch.tensor([[5.0] + [-3.0] * (d - 1)])
    env.reset(seed=0)
    o_big = env.step(big)[0].clone()
    env.reset(seed=0)
    o_clip = env.step(big.clamp(-1, 1))[0]
    assert torch.equal(o_big, o_clip)


def test_unknown_reset_option(task_id, shared_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['fixture_psoe'\]; allowed: fixture, fixture_pose, layout_seed"):
        env.reset(seed=0, options={"fixture_psoe": [0.0, 0.0, 0.0]})
    env.reset(seed=0)  # still usable


@pytest.mark.parametrize("bad", [[1, 2], -1, 1.5, "abc", 2**32, True, [[3]]],
                         ids=["count", "negative", "float", "string", "too-big", "bool", "nested"])
def test_bad_layout_seed_reset_option(task_id, bad, shared_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    with pytest.raises(ValueError, match=r"layout_seed must be one int in \[0, 2\*\*32 - 1\].* got " + re.escape(repr(bad))):
        env.reset(seed=0, options={"layout_seed": bad})


@pytest.mark.parametrize(
    "kwargs, name",
    [(dict(sigma_along_m=-1.0), "sigma_along_m"), (dict(sigma_vertical_m=float("inf")), "sigma_vertical_m"),
     (dict(motor_noise=float("nan")), "motor_noise"), (dict(sigma_across_m="1mm"), "sigma_across_m")],
)
def test_uncertainty_config_validation(kwargs, name):
    with pytest.raises(ValueError, match=f"UncertaintyConfig.{name} must be a finite number >= 0"):
        UncertaintyConfig(**kwargs)
    o = UncertaintyConfig.oracle()
    assert (o.sigma_along_m, o.sigma_across_m, o.sigma_vertical_m, o.motor_noise) == (0.0, 0.0, 0.0, 0.0)


def test_placement_api_rejects_bad_values(task_id, make_env):
    env = make_env(task_id, obs_mode="state", fixture="optimal", potential_field=True)
    u = env.unwrapped
    env.reset(seed=0)
    for speed in (0.0, -1.0, float("nan"), "fast"):
        with pytest.raises(ValueError, match=r"speed_m_per_s must be a positive finite number, got"):
            u.move_fixture(u.optimal_fixture_pose, speed)
    with pytest.raises(ValueError, match="outside the pose space"):
        u.move_fixture([10.0] + [0.0] * (len(u.fixture_pose_names) - 1), 0.01)
    for scale in (-0.5, float("nan")):
        with pytest.raises(ValueError, match=r"field gain scale must be finite and >= 0, got"):
            u.set_field_gain_scale(scale)


# --------------------------------------------------------------------------------------------- #
# the policy never sees the truth
# --------------------------------------------------------------------------------------------- #
def test_state_vector_hides_the_true_reference(task_id, shared_env, make_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    ref = u.reference_name
    for seed in range(8):
        obs, info = env.reset(seed=seed)
        for step in range(3):
            true = truth(u, info)[0]
            est = observation_extras(u)[f"{ref}_pos_estimate"][0]
            state = obs[0]
            assert contains_window(state, est, atol=1e-7), "the noisy estimate is not in the state"
            # the estimate is off by the camera noise (sigma 1 mm at least on each axis), never the truth
            assert float((est - true).abs().max()) > 1e-5
            assert not contains_window(state, true, atol=1e-5), f"seed {seed}: the true {ref} is in the state"
            assert not contains_window(state, true[:2], atol=1e-6), f"seed {seed}: the true {ref} xy is in the state"
            obs, _, _, _, info = env.step(random_actions(env, 1, seed=seed * 10 + step))
    # the search finds the truth where it is there: with no noise the estimate is the truth
    oracle = make_env(task_id, obs_mode="state", fixture="optimal", uncertainty=UncertaintyConfig.oracle())
    obs, info = oracle.reset(seed=0)
    assert contains_window(obs[0], truth(oracle.unwrapped, info)[0], atol=1e-7)


@pytest.mark.parametrize("sigmas", [None, (0.02, 0.004, 0.0005)], ids=["default", "custom"])
def test_estimate_noise_matches_the_camera_model(task_id, sigmas, shared_env):
    if sigmas is None:  # the task's own defaults
        env = shared_env(task_id, obs_mode="state", fixture="optimal")
        u0 = type(env.unwrapped).default_uncertainty
        along, across, vertical = u0.sigma_along_m, u0.sigma_across_m, u0.sigma_vertical_m
    else:
        along, across, vertical = sigmas
        env = shared_env(task_id, obs_mode="state", fixture="optimal",
                         uncertainty=dict(sigma_along_m=along, sigma_across_m=across, sigma_vertical_m=vertical))
    u = env.unwrapped
    ax, ay = u.approach_dir_xy
    errs = []
    for seed in range(40):
        _, info = env.reset(seed=seed)
        errs.append(observation_extras(u)[f"{u.reference_name}_pos_estimate"][0] - truth(u, info)[0])
    e = torch.stack(errs).double()
    comp = torch.stack([e[:, 0] * ax + e[:, 1] * ay, -e[:, 0] * ay + e[:, 1] * ax, e[:, 2]], -1)
    std = comp.pow(2).mean(0).sqrt()  # about a zero mean
    # 40 samples: the sample std is within ~11% (1 s.e.) of sigma; [0.6, 1.5] x sigma is > 3.5 s.e. each side
    for got, want, axis in zip(std.tolist(), (along, across, vertical), ("along", "across", "vertical")):
        assert 0.6 * want < got < 1.5 * want, f"{axis}: std {got:.5f} m vs sigma {want} m"


def test_info_and_state_dict_extras(task_id, shared_env):
    env = shared_env(task_id, obs_mode="state_dict", fixture="optimal")
    u = env.unwrapped
    ref = u.reference_name
    obs, info = env.reset(seed=4)
    obs, reward, terminated, truncated, info = env.step(random_actions(env, 1, seed=4))
    for key in ("success", "fixture_mode", f"{ref}_pos_true", "fixture_present", "far", "fail"):
        assert key in info, key
    assert info["success"].dtype == torch.bool and info["success"].shape == (1,)
    assert info["fixture_mode"] == "optimal"
    extra = obs["extra"]
    for key in ("tcp_pose", f"{ref}_pos_estimate", f"{ref}_pos_true", "fixture_pose", "fixture_present"):
        assert key in extra, key
    torch.testing.assert_close(extra["tcp_pose"], u.agent.tcp.pose.raw_pose)
    torch.testing.assert_close(extra[f"{ref}_pos_true"], info[f"{ref}_pos_true"])
    torch.testing.assert_close(extra["fixture_pose"], u._reference_fixture_poses_task()["optimal"])  # task frame
    assert extra["fixture_present"].tolist() == [[1.0]]
    if task_id == PEG_ID:
        tip, hole = extra["peg_tip_pos"], info["hole_pos_true"]
        torch.testing.assert_close(info["peg_hole_distance"], torch.linalg.norm(tip - hole, dim=-1))
        torch.testing.assert_close(info["insertion_depth"], hole[:, 2] - tip[:, 2])
        assert extra["tcp_pose"].shape == (1, 7) and extra["peg_tip_pos"].shape == (1, 3)


# --------------------------------------------------------------------------------------------- #
# fixture modes, frames, layout seeds
# --------------------------------------------------------------------------------------------- #
def test_none_leaves_nothing_to_touch(task_id, shared_env, fixture_mode_kwargs, task_poses):
    env = shared_env(task_id, obs_mode="state_dict", fixture="none")
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    fixture_z = float(u.fixture.pose.p[0, 2])
    assert fixture_z < -1.0, f"an absent fixture sits at z={fixture_z} m, within reach"
    assert float(torch.linalg.norm(u.fixture.pose.p[0] - truth(u, info)[0])) > 1.0
    assert obs["extra"]["fixture_present"].tolist() == [[0.0]]
    assert bool((obs["extra"]["fixture_pose"] == 0).all())
    assert info["fixture_present"].tolist() == [False]
    # the reset option switches a fixture in and out of the same env
    _, info = env.reset(seed=0, options={"fixture": "optimal"})
    assert_fixture_at(u, expected_task_pose(u, "optimal", task_poses, task_id), truth(u, info))
    assert info["fixture_mode"] == "optimal" and info["fixture_present"].tolist() == [True]
    _, info = env.reset(seed=0, options={"fixture": "none"})
    assert float(u.fixture.pose.p[0, 2]) < -1.0
    assert info["fixture_mode"] == "none" and info["fixture_present"].tolist() == [False]


def _hover_slide(env, stop_dx: float, steps: int, hover_m: float = 0.007):
    """Peg: lower the tip to ``hover_m`` above the box top where it starts, then slide along +x (the approach)
    toward ``hole.x + stop_dx`` at up to 5 mm commanded per step. Returns the tip's path ``(steps, 3)``."""
    obs, info = env.reset(seed=1)
    hole = info["hole_pos_true"][0]
    path = []
    for t in range(steps):
        tip = obs["extra"]["peg_tip_pos"][0]
        a = torch.zeros(3)
        a[2] = ((hole[2] + hover_m) - tip[2]).clamp(-0.02, 0.02) / EE_DELTA_POS_LIMIT_M
        if t >= 12:
            a[0] = (hole[0] + stop_dx - tip[0]).clamp(0.0, 0.005) / EE_DELTA_POS_LIMIT_M
        obs, *_ = env.step(a[None])
        path.append(obs["extra"]["peg_tip_pos"][0].clone() - hole)
    return torch.stack(path)


@pytest.mark.parametrize("mode", ["optimal", "none"])
def test_peg_wall_stops_a_sliding_peg_and_none_lets_it_pass(mode, shared_env):
    env = shared_env(PEG_ID, obs_mode="state_dict", fixture=mode)
    u = env.unwrapped
    wall_x = float(u._reference_fixture_poses_task()["optimal"][0, 0])  # wall centre, from the hole centre
    face = wall_x - u.cfg.wall_thickness_m / 2
    path = _hover_slide(env, stop_dx=wall_x + 0.01, steps=60)
    reach = float(path[:, 0].max())
    if mode == "optimal":
        # the peg's side (radius 1 cm) stops at the wall's face; 1 mm for contact offset and a slight tilt
        assert reach <= face - u.cfg.peg_radius_m + 1e-3, f"tip reached x={reach:.4f}, face at {face:.4f}"
        assert reach >= face - u.cfg.peg_radius_m - 2e-3, "the peg stopped short of the wall"
    else:
        assert reach >= wall_x + 0.005, f"tip stopped at x={reach:.4f}: something where the wall would be"


def test_table_frame_round_trip(task_id, shared_env, make_env):
    task_env = shared_env(task_id, obs_mode="state_dict", fixture="optimal")
    table_env = shared_env(task_id, obs_mode="state_dict", fixture="optimal", fixture_frame="table")
    ut, ub = task_env.unwrapped, table_env.unwrapped
    tdims = list(ut.fixture_spec.parameterization.translation_dims)
    space_task, space_table = ut.fixture_pose_space, ub.fixture_pose_space
    assert bool((space_table.high[tdims] > space_task.high[tdims]).all())  # widened by the hole's range
    for seed in (0, 1, 2):
        _, info_t = task_env.reset(seed=seed)
        _, info_b = table_env.reset(seed=seed)
        origin = truth(ut, info_t)
        torch.testing.assert_close(origin, truth(ub, info_b))
        world_t = ut.fixture.pose.raw_pose.clone()
        opt_task, opt_table = ut.optimal_fixture_pose, ub.optimal_fixture_pose
        offset = origin - ut.nominal_reference_pos()[None]
        torch.testing.assert_close(opt_table[:, tdims], opt_task[:, tdims] + offset[:, : len(tdims)])
        other = [i for i in range(opt_task.shape[1]) if i not in tdims]
        torch.testing.assert_close(opt_table[:, other], opt_task[:, other])
        # the optimal pose, read in the table frame and placed as a custom pose, lands on the same world pose
        assert ub.fixture_pose_feasible(opt_table).tolist() == [True]
        obs, info = table_env.reset(seed=seed, options={"fixture_pose": opt_table})
        torch.testing.assert_close(ub.fixture.pose.raw_pose, world_t, atol=1e-6, rtol=0)
        torch.testing.assert_close(ub.fixture_pose, opt_table, atol=1e-6, rtol=0)
        torch.testing.assert_close(obs["extra"]["fixture_pose"], opt_task, atol=1e-6, rtol=0)  # obs: task frame
        assert info["fixture_mode"] == "custom"  # the episode's mode, not the construction's


def test_layout_seed_pins_the_layout_not_the_episode(task_id, make_env, shared_env):
    pinned = make_env(task_id, obs_mode="state_dict", fixture="optimal", layout_seed=7)
    u = pinned.unwrapped
    ref = u.reference_name
    holes, ests, tcps = [], [], []
    for seed in (0, 1, 2):
        obs, info = pinned.reset(seed=seed)
        holes.append(truth(u, info)[0].clone())
        ests.append(obs["extra"][f"{ref}_pos_estimate"][0].clone())
        tcps.append(obs["extra"]["tcp_pose"][0, :3].clone())
    for h in holes[1:]:
        assert torch.equal(h, holes[0]), "layout_seed did not pin the layout across seeds"
    for a, b in ((0, 1), (1, 2), (0, 2)):
        assert float((ests[a] - ests[b]).abs().max()) > 1e-5, "the estimate noise stopped varying"
        assert float((tcps[a] - tcps[b]).abs().max()) > 1e-4, "the start stopped varying"
    # the same layout from the reset option of a free env; another layout seed moves the hole
    free = shared_env(task_id, obs_mode="state_dict", fixture="optimal")
    _, info = free.reset(seed=5, options={"layout_seed": 7})
    assert torch.equal(truth(free.unwrapped, info)[0], holes[0])
    _, info = pinned.reset(seed=0, options={"layout_seed": 8})
    assert float((truth(u, info)[0] - holes[0]).abs().max()) > 1e-4
    # without a layout seed the layout follows the episode seed
    _, i0 = free.reset(seed=0)
    h0 = truth(free.unwrapped, i0)[0].clone()
    _, i1 = free.reset(seed=1)
    assert float((truth(free.unwrapped, i1)[0] - h0).abs().max()) > 1e-4


# --------------------------------------------------------------------------------------------- #
# state round trip
# --------------------------------------------------------------------------------------------- #
def test_state_dict_round_trip_of_fixture_and_field(task_id, make_env):
    # no motor noise: its generator is not physics state, and its draws after the restore would differ
    env = make_env(task_id, obs_mode="state_dict", fixture="optimal", potential_field=True, uncertainty=dict(motor_noise=0.0))
    u = env.unwrapped
    env.reset(seed=0)
    # +-5 mm (+-0.025 rad) targets: no violent contact. (At +-1 cm, +-0.05 rad the wrench's jaw, engaged on a bolt that
    # does not move, jammed against the head and the continued rollout's TCP differed by 1.3 mm; at +-5 mm by 0.07.)
    gentle = random_actions(env, 10, seed=9) * 0.25
    for a in gentle[:3]:
        env.step(a[None])
    # a fixture move in flight: the restore must carry its target and speed too
    target = u.suboptimal_fixture_pose.clone()
    target[:, u.fixture_spec.parameterization.translation_dims[0]] += 0.01
    u.move_fixture(target, 0.02)
    env.step(gentle[3][None])
    state = u.get_state_dict()
    snap = dict(
        fixture_raw=u.fixture.pose.raw_pose.clone(),
        fixture_pose=u.fixture_pose.clone(),
        field_pose=u.field_pose.clone(),
        field_active=u.field_active.clone(),
        present=u.fixture_present.clone(),
        reference=u.reference_pos_true().clone(),
        obs=_flat(u.get_obs()),
    )
    later = []
    for a in gentle[4:]:
        obs, *_ = env.step(a[None])
        later.append((u.fixture.pose.raw_pose.clone(), obs["extra"]["tcp_pose"].clone()))
    # the state dict is a snapshot, not a view: the fixture moved on since, the snapshot did not
    assert float((u.fixture_pose - snap["fixture_pose"]).abs().max()) > 1e-3
    torch.testing.assert_close(u._in_frame(state["fixture_bench"]["fx_current"]), snap["fixture_pose"], atol=0, rtol=0)
    # somewhere else entirely: another layout, another mode, no field
    env.reset(seed=1, options={"fixture": "none"})
    assert u.field_active.tolist() == [False]
    u.set_state_dict(state)
    torch.testing.assert_close(u.fixture.pose.raw_pose, snap["fixture_raw"], atol=0, rtol=0)
    torch.testing.assert_close(u.fixture_pose, snap["fixture_pose"], atol=0, rtol=0)
    torch.testing.assert_close(u.field_pose, snap["field_pose"], atol=0, rtol=0)
    assert torch.equal(u.field_active, snap["field_active"]) and u.field_active.tolist() == [True]
    assert torch.equal(u.fixture_present, snap["present"])
    # the layout (where the hole is) comes back with it: feasibility checks and rewards read it
    torch.testing.assert_close(u.reference_pos_true(), snap["reference"], atol=0, rtol=0)
    # the TCP's pose is PhysX's forward kinematics of the restored joints: equal to one float32 ulp (6e-8 seen)
    torch.testing.assert_close(_flat(u.get_obs()), snap["obs"], atol=1e-6, rtol=0)
    for (fx, tcp), a in zip(later, gentle[4:]):
        obs, *_ = env.step(a[None])
        # the kinematic fixture's motion is the task's own state: exactly reproduced
        torch.testing.assert_close(u.fixture.pose.raw_pose, fx, atol=1e-7, rtol=0)
        # the robot's: PhysX does not restore its contact caches, so the fingers' grip can differ by ~0.1 mm
        # (measured 0.09 mm over these steps); 1 mm still catches a restore that misses a body
        torch.testing.assert_close(obs["extra"]["tcp_pose"][:, :3], tcp[:, :3], atol=1e-3, rtol=0)
    dims = list(u.fixture_spec.parameterization.translation_dims)
    moved = torch.linalg.norm(u.field_pose[:, dims] - u.fixture_pose[:, dims], dim=-1)
    assert float(moved.max()) > 0.005  # the field stayed where it was placed while the fixture moved on


# --------------------------------------------------------------------------------------------- #
# the outer loop's context image
# --------------------------------------------------------------------------------------------- #
def test_fixture_context_shape_and_invisibility(task_id, shared_env):
    env = shared_env(task_id, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    cc = u.context_camera
    assert cc.coverage_x_m / cc.width <= 0.0025 + 1e-12  # <= 2.5 mm per pixel at table height
    env.reset(seed=3)
    ctx = u.fixture_context()
    assert ctx.dtype == torch.float32 and ctx.shape == (u.num_envs, cc.height, cc.width) == (1, 60, 80)
    assert bool(torch.isfinite(ctx).all())
    # metres, between the camera and the table (it hangs height_m above the table top)
    assert float(ctx.min()) > 0.05 and float(ctx.max()) <= cc.height_m + 0.002
    # the fixture, the robot and the held object are not in it
    env.reset(seed=3, options={"fixture": "none"})
    assert torch.equal(u.fixture_context(), ctx), "the fixture shows in the context"
    # lift the hand and what it holds (random actions would also turn the wrench task's bolt, which the context
    # rightly shows)
    lift = torch.zeros(1, u.single_action_space.shape[0])
    lift[0, 2] = 1.0
    for _ in range(8):
        env.step(lift)
    assert torch.equal(u.fixture_context(), ctx), "the robot or the held object shows in the context"
    env.reset(seed=4)
    assert not torch.equal(u.fixture_context(), ctx), "the context does not follow the layout"


def test_peg_context_shows_box_and_hole(shared_env):
    env = shared_env(PEG_ID, obs_mode="state", fixture="optimal")
    u = env.unwrapped
    cc, c = u.context_camera, u.cfg
    saw_table = False
    # the view (20 x 15 cm) shows the table beside the 24 cm box only for holes far off centre: go through
    # layouts until one does, checking every layout on the way
    for checked, seed in enumerate(range(3, 40)):
        if checked >= 2 and saw_table:
            break
        _, info = env.reset(seed=seed)
        hole = info["hole_pos_true"][0]
        ctx = u.fixture_context()[0]
        H, W = ctx.shape
        # where each pixel centre looks at box-top height: the camera looks straight down, image up = world +x,
        # image right = world -y; pixel size there = coverage / width * (distance to the top / height)
        top_depth = cc.height_m - c.box_height_m
        s = cc.coverage_x_m / cc.width * top_depth / cc.height_m
        r = torch.arange(H, dtype=torch.float32) + 0.5
        col = torch.arange(W, dtype=torch.float32) + 0.5
        wx = (cc.center_xy_m[0] + (H / 2 - r) * s)[:, None].expand(H, W)
        wy = (cc.center_xy_m[1] + (W / 2 - col) * s)[None, :].expand(H, W)
        dx, dy = (wx - hole[0]).abs(), (wy - hole[1]).abs()
        radial = torch.sqrt(dx**2 + dy**2)
        margin = 2 * s  # pixels straddling an edge see both sides
        box_top = (dx < c.box_half_xy_m - margin) & (dy < c.box_half_xy_m - margin) & (radial > u.hole_radius_m + margin)
        table = (dx > c.box_half_xy_m + margin) | (dy > c.box_half_xy_m + margin)
        assert int(box_top.sum()) > 1000
        # depth is quantised to whole millimetres by the shader
        torch.testing.assert_close(ctx[box_top], torch.full_like(ctx[box_top], top_depth), atol=1.5e-3, rtol=0)
        if bool(table.any()):
            saw_table = True
            torch.testing.assert_close(ctx[table], torch.full_like(ctx[table], cc.height_m), atol=1.5e-3, rtol=0)
        # nothing above the box top (robot, peg, wall) is visible
        assert float(ctx.min()) >= top_depth - 1.5e-3
        # the hole tells the outer loop where it is: its centre pixel looks into it
        centre = radial.flatten().argmin()
        assert float(ctx.flatten()[centre]) > top_depth + 0.5 * c.hole_depth_m
    assert saw_table, "no layout showed the table beside the box: the test checked no table pixel"


# --------------------------------------------------------------------------------------------- #
# the sparse reward
# --------------------------------------------------------------------------------------------- #
def _oracle_insert(env, seed: int, steps: int = 60):
    """Peg: with the true hole (privileged), move 1 cm above it, then push straight down, x-y left compliant
    (the chamfer centres the peg; steering the tip would fight it). Yields per step."""
    obs, info = env.reset(seed=seed)
    hole = info["hole_pos_true"][0]
    pushing = False
    for _ in range(steps):
        tip = obs["extra"]["peg_tip_pos"][0]
        pushing = pushing or bool(torch.linalg.norm(tip[:2] - hole[:2]) < 0.0015 and tip[2] < hole[2] + 0.015)
        if pushing:
            a = torch.tensor([0.0, 0.0, -0.01 / EE_DELTA_POS_LIMIT_M])  # 1 cm per step
        else:
            a = (hole + torch.tensor([0.0, 0.0, 0.01]) - tip).clamp(-0.02, 0.02) / EE_DELTA_POS_LIMIT_M
        obs, reward, terminated, truncated, info = env.step(a[None])
        yield reward, terminated, info
        if bool(terminated[0]):
            return


@pytest.mark.parametrize("mode", ["optimal", "none"])
def test_peg_sparse_reward_cases(mode, shared_env):
    env = shared_env(PEG_ID, obs_mode="state_dict", fixture=mode, reward_mode="sparse")
    seen = set()
    for seed in (0, 3):
        success = False
        for reward, terminated, info in _oracle_insert(env, seed):
            far = bool(info["peg_hole_distance"][0] > FAR_DISTANCE_M)
            ok = bool(info["success"][0])
            want = SUCCESS_REWARD if ok else (FAR_REWARD if far else 0.0)
            assert float(reward[0]) == want, (float(reward[0]), want, float(info["peg_hole_distance"][0]))
            assert bool(terminated[0]) == ok  # episodes end on success, not when far (default)
            seen.add(want)
            success = success or ok
        assert success, f"seed {seed}: the oracle descent never succeeded"
    assert seen == {SUCCESS_REWARD, FAR_REWARD, 0.0}


def test_peg_dense_reward_is_bounded_and_terminate_when_far(make_env, shared_env):
    env = shared_env(PEG_ID, obs_mode="state_dict", fixture="optimal", reward_mode="normalized_dense")
    rewards = [float(r[0]) for r, _, _ in _oracle_insert(env, 0)]
    assert all(0.0 <= r <= 1.0 for r in rewards) and rewards[-1] == 1.0  # 5 / 5 on success
    assert rewards[-2] > rewards[0]  # the shaping rises toward the hole
    # v2: no valley at the entrance (v1 paid 0.97 at 1 cm above it and 0.81 at it): on the oracle's descent along the
    # axis the reward never falls, and every step in the hole pays more than every step above it
    steps = [(float(r[0]), float(i["insertion_depth"][0]), float(i["peg_hole_radial_distance"][0]))
             for r, _, i in _oracle_insert(env, 3)]
    descent = [r for r, _, radial in steps if radial < 0.002]
    assert len(descent) >= 8 and descent == sorted(descent), descent
    above = [r for r, depth, _ in steps if depth <= 0]
    in_hole = [r for r, depth, radial in steps[:-1] if depth > 0 and radial <= env.unwrapped.hole_radius_m]
    assert above and in_hole and min(in_hole) > max(above), (max(above), in_hole)
    far_env = make_env(PEG_ID, obs_mode="state", fixture="optimal", terminate_when_far=True)
    far_env.reset(seed=0)
    _, reward, terminated, _, info = far_env.step(torch.zeros(1, 3))
    assert bool(info["far"][0]) and bool(info["fail"][0]) and bool(terminated[0]) and float(reward[0]) == FAR_REWARD
    plain = shared_env(PEG_ID, obs_mode="state", fixture="optimal")
    plain.reset(seed=0)
    _, _, terminated, _, info = plain.step(torch.zeros(1, 3))
    assert bool(info["far"][0]) and not bool(info["fail"][0]) and not bool(terminated[0])
