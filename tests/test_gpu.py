"""The batched paths on the GPU backend (physx_cuda): 256 envs, a different fixture pose per env, partial
resets, the state round trip, and a fixture moving between substeps. Skipped without CUDA (see conftest).

Run on a GPU machine with ``python -m pytest tests/test_gpu.py -q``; SAPIEN renders there through the GPU's
Vulkan driver (``render_backend="gpu"``), which it needs even for state observations.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.tasks import TASK_IDS

pytestmark = [pytest.mark.gpu, pytest.mark.timeout(600)]

N = 256
"""The issue's minimum for a GPU check."""


@pytest.fixture(scope="module", params=TASK_IDS, ids=list(TASK_IDS))
def gpu_env(request):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(request.param, num_envs=N, sim_backend="physx_cuda", render_backend="gpu",
                       obs_mode="state_dict", fixture="optimal", reward_mode="sparse")
    yield env
    env.close()


def _sample_feasible_poses(u, seed: int = 0, rounds: int = 60) -> torch.Tensor:
    """One random feasible task-frame pose per env in the current layout, by batched rejection sampling."""
    space = u.fixture_spec.pose_space("task")
    low = torch.tensor(space.low, dtype=torch.float32)
    high = torch.tensor(space.high, dtype=torch.float32)
    g = torch.Generator().manual_seed(seed)
    draw = lambda: low + (high - low) * torch.rand(u.num_envs, space.dim, generator=g)  # noqa: E731
    poses = draw()
    ok = u.fixture_pose_feasible(poses).cpu()
    for _ in range(rounds):
        if bool(ok.all()):
            break
        poses = torch.where(ok[:, None], poses, draw())
        ok = u.fixture_pose_feasible(poses).cpu()
    assert bool(ok.all()), f"{int((~ok).sum())} envs found no feasible pose in {rounds} rounds"
    return poses


def _assert_fixtures_at(u, poses_task: torch.Tensor, origin: torch.Tensor, rows=None):
    pos, quat = u.fixture_spec.to_world(poses_task.to(u.device), origin)
    raw = u.fixture.pose.raw_pose
    if rows is not None:
        raw = raw[rows]
    torch.testing.assert_close(raw[:, :3], pos, atol=1e-5, rtol=0)
    dot = (raw[:, 3:] * quat).sum(-1).abs()
    assert bool((dot > 1 - 1e-5).all()), f"{int((dot <= 1 - 1e-5).sum())} fixtures have the wrong orientation"


def _all_finite(tree) -> bool:
    if isinstance(tree, dict):
        return all(_all_finite(v) for v in tree.values())
    if isinstance(tree, torch.Tensor) and tree.dtype.is_floating_point:
        return bool(torch.isfinite(tree).all())
    return True


def _truth(u, info):
    return info[f"{u.reference_name}_pos_true"]


def test_gpu_per_env_fixture_poses_reset_and_steps(gpu_env):
    env, u = gpu_env, gpu_env.unwrapped
    assert u.gpu_sim_enabled and u.num_envs == N
    env.reset(seed=0)
    poses = _sample_feasible_poses(u)
    assert torch.unique(poses, dim=0).shape[0] == N, "the envs do not all get a different pose"
    obs, info = env.reset(seed=0, options={"fixture_pose": poses})  # the same layout as the sampling saw
    origin = _truth(u, info)
    _assert_fixtures_at(u, poses, origin)
    torch.testing.assert_close(obs["extra"]["fixture_pose"].cpu(), poses, atol=1e-6, rtol=0)
    assert bool(u.fixture_present.all()) and info["fixture_mode"] == "custom"
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        action = torch.rand(N, *u.single_action_space.shape, generator=g) * 2 - 1
        obs, reward, terminated, truncated, info = env.step(action)
        assert _all_finite(obs), "NaN/inf in the observation"
        assert reward.shape == (N,) and bool(torch.isfinite(reward).all())
        assert terminated.shape == (N,) and truncated.shape == (N,)
    _assert_fixtures_at(u, poses, origin)  # kinematic: still where each was put
    info = u.evaluate()
    for k, v in info.items():
        if isinstance(v, torch.Tensor):
            assert v.shape[0] == N, f"info[{k!r}] has shape {tuple(v.shape)}"
    assert info["success"].dtype == torch.bool


def test_gpu_partial_reset_places_and_checks_each_env_against_its_own_layout(gpu_env):
    env, u = gpu_env, gpu_env.unwrapped
    _, info = env.reset(seed=2)
    before = u.fixture.pose.raw_pose.clone()
    idx = torch.arange(N // 2, N, device=u.device)
    # random feasible poses, many near the box's edges: feasible for each env's own hole and peg, while
    # checked against another env's (up to 8 cm away) many would be rejected
    poses = _sample_feasible_poses(u, seed=3)[N // 2:]
    # the same seed re-draws the same layout for the envs reset (ManiSkill re-seeds every env's episode RNG)
    _, info = env.reset(seed=2, options={"env_idx": idx, "fixture_pose": poses})
    _assert_fixtures_at(u, poses, u._ref_origin[idx], rows=idx)
    torch.testing.assert_close(u.fixture.pose.raw_pose[: N // 2], before[: N // 2], atol=0, rtol=0)  # untouched
    # one infeasible pose among them is named by its env index
    bad = poses.clone()
    bad[5] = torch.tensor(u.fixture_spec.pose_space("task").high)
    assert not bool(u.fixture_pose_feasible(torch.cat([poses[: N // 2], bad]))[N // 2 + 5])
    with pytest.raises(ValueError, match=rf"env {N // 2 + 5}\) is infeasible"):
        env.reset(seed=2, options={"env_idx": idx, "fixture_pose": bad})
    env.reset(seed=2)  # a rejected reset leaves the env to be reset again


def test_gpu_state_round_trip(gpu_env):
    env, u = gpu_env, gpu_env.unwrapped
    env.reset(seed=4)
    poses = _sample_feasible_poses(u, seed=5)
    env.reset(seed=4, options={"fixture_pose": poses})
    g = torch.Generator().manual_seed(6)
    for _ in range(3):
        env.step(torch.rand(N, *u.single_action_space.shape, generator=g) * 0.2 - 0.1)
    state = u.get_state_dict()
    fixture_raw = u.fixture.pose.raw_pose.clone()
    peg_like = {name: a.pose.raw_pose.clone() for name, a in u.scene.actors.items()}
    task_state = {k: getattr(u, k).clone() for k in u._TASK_STATE}
    env.reset(seed=7, options={"fixture": "suboptimal"})
    assert float((u.fixture.pose.raw_pose - fixture_raw).abs().max()) > 1e-3
    u.set_state_dict(state)
    torch.testing.assert_close(u.fixture.pose.raw_pose, fixture_raw, atol=1e-6, rtol=0)
    for name, raw in peg_like.items():
        torch.testing.assert_close(u.scene.actors[name].pose.raw_pose, raw, atol=1e-6, rtol=0, msg=name)
    for k, v in task_state.items():
        assert torch.equal(getattr(u, k), v), k
    assert u._fx_mode_label == "custom"


def test_gpu_moving_fixture_keeps_the_other_bodies_in_step(gpu_env):
    """A fixture moved substep by substep (move_fixture, schedules) must move only itself: the held object
    must follow the hand exactly as it does while the fixture stands still."""
    env, u = gpu_env, gpu_env.unwrapped
    env.reset(seed=8)
    up = torch.zeros(N, *u.single_action_space.shape)
    up[:, 2] = 0.1  # 1 cm up per step: free motion, far above the fixture
    state = u.get_state_dict()

    target = u.optimal_fixture_pose.clone()
    target[:, u.fixture_spec.parameterization.translation_dims[0]] += 0.02

    def run(move: bool):
        u.set_state_dict(state)
        if move:
            u.move_fixture(target, 0.05)  # 2 cm at 5 cm/s: 8 control steps, 40 substeps
        tips = []
        for _ in range(10):
            env.step(up)
            tips.append(u.held_object_points()[:, 0].clone())
        return torch.stack(tips)

    still = run(False)
    moving = run(True)
    # the same physics up to solver noise (on the CPU a restored grasp differs by ~0.1 mm); a stale body
    # buffer re-applied at substeps 2-5 would set the held object back to its pose at the start of each
    # control step, a lag of ~3 mm per step behind a hand rising 4 mm per step
    err = float((moving - still).abs().max())
    assert err < 2e-3, f"the held object moved {err * 1000:.2f} mm differently while the fixture moved"
    assert float(moving[-1, :, 2].mean() - moving[0, :, 2].mean()) > 0.02  # it did rise with the hand
    torch.testing.assert_close(u.fixture_pose, target, atol=1e-5, rtol=0)
