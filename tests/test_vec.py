"""fixture_bench.vector.vec_env: the one batch-of-envs helper (CPU AsyncVectorEnv with spawn; GPU ManiSkillVectorEnv, whose
code also runs here over one physx_cpu env as the ``batched-cpu`` backend)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fixture_bench.learners.nets import Encoder
from fixture_bench.tasks import TASK_IDS
from fixture_bench.vector.vec_env import BatchedVecEnv, make_vec_env, rgb_state_obs

pytestmark = pytest.mark.timeout(180)
EPISODE = 4
"""Short episodes (a max_episode_steps override) so a few steps reach an autoreset."""


@pytest.fixture(scope="module")
def cpu_vec():
    env = make_vec_env("FixturePegInsertion-v2", 2, env_kwargs=dict(fixture="optimal", max_episode_steps=EPISODE))
    yield env
    env.close()


def test_cpu_state_shapes_seeding_and_autoreset(cpu_vec):
    env = cpu_vec
    obs, _ = env.reset(seed=7)
    assert obs.shape == (2, 42) and obs.dtype == torch.float32
    again, _ = env.reset(seed=7)
    assert torch.equal(obs, again), "the same seed must give the same first observations"
    other, _ = env.reset(seed=8)
    assert not torch.equal(obs, other)
    assert not torch.equal(obs[0], obs[1]), "env i is seeded seed + i: the two envs must differ"

    obs, _ = env.reset(seed=7)
    first = obs
    zero = torch.zeros(2, 3)
    seen = [obs]
    for t in range(EPISODE):
        obs, reward, term, trunc, info = env.step(zero)
        assert reward.shape == (2,) and reward.dtype == torch.float32
        assert term.dtype == torch.bool and trunc.dtype == torch.bool and info["success"].dtype == torch.bool
        assert set(reward.tolist()) <= {-1.0, 0.0, 5.0}, "sparse reward is +5 / -1 / 0"
        if t < EPISODE - 1:
            assert not bool(info["done"].any()) and "episode" not in info
            assert torch.equal(info["final_obs"], obs), "without a reset the final obs is the obs"
            seen.append(obs)
    assert bool(trunc.all()) and bool(info["done"].all())
    assert torch.equal(info["episode"]["length"], torch.tensor([EPISODE, EPISODE]))
    assert torch.allclose(info["episode"]["return"], torch.full((2,), -1.0 * EPISODE))  # starts > 4 cm away
    # The per-episode constants (the noisy hole estimate, the fixture pose) tell the episodes apart: the final obs
    # keeps the finished episode's, the new first obs has new ones.
    constant = (torch.stack(seen) == first).all(dim=0).all(dim=0)
    assert int(constant.sum()) >= 4, "expected the estimate and fixture dims to stay constant within an episode"
    assert torch.equal(info["final_obs"][:, constant], first[:, constant])
    assert bool((obs[:, constant] != first[:, constant]).any(dim=1).all()), "the autoreset must start a new episode"
    # the next step continues the new episode
    obs, _, _, _, info = env.step(zero)
    assert not bool(info["done"].any())


def test_one_env_runs_in_this_process_and_matches_a_worker(cpu_vec):
    """One CPU env is a SyncVectorEnv in this process (no worker to spawn); it steps, autoresets and reports exactly
    as env 0 of the two workers does."""
    import gymnasium as gym

    one = make_vec_env("FixturePegInsertion-v2", 1, env_kwargs=dict(fixture="optimal", max_episode_steps=EPISODE))
    try:
        assert isinstance(one.env, gym.vector.SyncVectorEnv) and isinstance(cpu_vec.env, gym.vector.AsyncVectorEnv)
        a, _ = one.reset(seed=7)
        b, _ = cpu_vec.reset(seed=7)
        assert torch.equal(a[0], b[0])
        actions = torch.tensor([[0.5, -0.3, -1.0]] * EPISODE + [[-0.2, 0.4, 0.1]], dtype=torch.float32)
        for act in actions:
            ra = one.step(act[None])
            rb = cpu_vec.step(act[None].expand(2, 3))
            for x, y in zip(ra[:4], rb[:4]):
                assert torch.equal(x[0], y[0])
            for key in ("success", "final_obs", "done"):
                assert torch.equal(ra[4][key][0], rb[4][key][0]), key
            assert ("episode" in ra[4]) == ("episode" in rb[4])
            if "episode" in ra[4]:
                assert all(torch.equal(ra[4]["episode"][k][0], rb[4]["episode"][k][0]) for k in ("return", "length"))
        assert bool(ra[4]["done"].any()) is False and one.num_envs == 1
    finally:
        one.close()


def _rollout(env, steps: int, seed: int) -> dict:
    """Random actions (seeded) from a seeded reset: every tensor the env gives, per step."""
    g = torch.Generator().manual_seed(seed)
    obs, _ = env.reset(seed=seed)
    out = {"obs0": obs}
    for t in range(steps):
        act = torch.rand(env.num_envs, *env.single_action_space.shape, generator=g) * 2 - 1
        obs, reward, term, trunc, info = env.step(act)
        out[t] = (obs, reward, term, trunc, {k: v for k, v in info.items() if k != "episode"},
                  info.get("episode"))
    return out


@pytest.mark.parametrize("env_id", TASK_IDS, ids=list(TASK_IDS))
def test_batched_cpu_backend_steps_exactly_as_the_cpu_backend(env_id):
    """The GPU backend's code (ManiSkillVectorEnv: batched tensors, ManiSkill's own autoreset, final_info /
    final_observation) over one physx_cpu env gives, bit for bit, what the CPU backend gives, through an autoreset:
    the GPU path's plumbing is checked here without CUDA; only physx_cuda's own batching is left to tests/test_gpu.py."""
    kw = dict(env_kwargs=dict(fixture="optimal", max_episode_steps=EPISODE),
              info_keys=("reference_distance", "field_magnitude"))
    ref = make_vec_env(env_id, 1, backend="cpu", **kw)
    batched = make_vec_env(env_id, 1, backend="batched-cpu", **kw)
    try:
        assert isinstance(batched, BatchedVecEnv) and batched.backend == "batched-cpu"
        assert batched.device.type == "cpu" and batched.single_observation_space == ref.single_observation_space
        assert batched.single_action_space == ref.single_action_space
        a, b = _rollout(ref, 2 * EPISODE + 1, seed=11), _rollout(batched, 2 * EPISODE + 1, seed=11)
    finally:
        ref.close()
        batched.close()
    assert torch.equal(a["obs0"], b["obs0"])
    for t in range(2 * EPISODE + 1):
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), a[t][:4], b[t][:4]):
            assert x.dtype == y.dtype and torch.equal(x, y), f"step {t}: {name}"
        assert a[t][4].keys() == b[t][4].keys()
        for k in a[t][4]:
            assert a[t][4][k].dtype == b[t][4][k].dtype and torch.equal(a[t][4][k], b[t][4][k]), f"step {t}: info[{k!r}]"
        assert (a[t][5] is None) == (b[t][5] is None), f"step {t}: episode stats"
        if a[t][5] is not None:
            assert all(torch.equal(a[t][5][k], b[t][5][k]) for k in a[t][5])
    assert bool(a[EPISODE - 1][4]["done"].all()), "the rollout must pass through an autoreset"
    assert not torch.equal(a[EPISODE - 1][4]["final_obs"], a[EPISODE - 1][0]), "final_obs is the finished episode's"


def test_batched_cpu_backend_rgb_matches_the_cpu_backend():
    kw = dict(obs_mode="rgb", env_kwargs=dict(fixture="optimal", max_episode_steps=3,
                                              sensor_configs={"width": 32, "height": 24}))
    ref = make_vec_env("FixturePegInsertion-v2", 1, backend="cpu", **kw)
    batched = make_vec_env("FixturePegInsertion-v2", 1, backend="batched-cpu", **kw)
    try:
        assert batched.single_observation_space == ref.single_observation_space
        a, b = _rollout(ref, 4, seed=5), _rollout(batched, 4, seed=5)
    finally:
        ref.close()
        batched.close()
    assert a["obs0"]["rgb"].shape == (1, 24, 32, 3) and a["obs0"]["rgb"].dtype == torch.uint8
    for t in ["obs0", 0, 2, 3]:
        x, y = (a[t], b[t]) if t == "obs0" else (a[t][0], b[t][0])
        for k in ("rgb", "state"):
            assert x[k].dtype == y[k].dtype and torch.equal(x[k], y[k]), f"step {t}: {k}"
    assert bool(a[2][4]["done"].all())
    for k in ("rgb", "state"):
        assert torch.equal(a[2][4]["final_obs"][k], b[2][4]["final_obs"][k]), k


def test_batched_cpu_backend_bad_arguments_raise():
    with pytest.raises(ValueError, match=r"backend='batched-cpu' runs one physx_cpu env.*num_envs=2"):
        make_vec_env("FixturePegInsertion-v2", 2, backend="batched-cpu")
    with pytest.raises(ValueError, match=r"backend='batched-cpu' keeps tensors on the CPU; device='cuda'"):
        make_vec_env("FixturePegInsertion-v2", 1, backend="batched-cpu", device="cuda")
    with pytest.raises(ValueError, match="env_wrapper wraps single CPU envs; the batched-cpu backend"):
        make_vec_env("FixturePegInsertion-v2", 1, backend="batched-cpu", env_wrapper=lambda e: e)
    with pytest.raises(ValueError, match=r"backend='gpu' keeps tensors on its GPU; device='cpu' is not a cuda device"):
        make_vec_env("FixturePegInsertion-v2", 1, backend="gpu", device="cpu")


@pytest.mark.skipif(torch.cuda.is_available(),
                    reason="checks the error backend='gpu' gives without CUDA; with CUDA that backend works instead")
def test_gpu_backend_without_cuda_names_the_alternatives():
    with pytest.raises(ValueError, match=r"backend='gpu' needs a CUDA GPU.*'batched-cpu'"):
        make_vec_env("FixturePegInsertion-v2", 1, backend="gpu")


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="backend"):
        make_vec_env("FixturePegInsertion-v2", 1, backend="tpu")
    with pytest.raises(ValueError, match="obs_mode"):
        make_vec_env("FixturePegInsertion-v2", 1, obs_mode="depth")
    with pytest.raises(ValueError, match="num_envs"):
        make_vec_env("FixturePegInsertion-v2", 0)
    with pytest.raises(ValueError, match="NoSuchTask-v0"):
        make_vec_env("NoSuchTask-v0", 1)
    with pytest.raises(ValueError, match="reward_mode"):
        make_vec_env("FixturePegInsertion-v2", 1, env_kwargs=dict(reward_mode="dense"))


def _fake_rgb_obs(n: int, batched: bool, lib):
    rng = np.random.default_rng(0)
    arr = lambda *s, dt=np.float32: rng.uniform(0, 255, size=((n,) if batched else ()) + s).astype(dt)  # noqa: E731
    obs = {"agent": {"qpos": arr(9), "qvel": arr(9)}, "extra": {"tcp_pose": arr(7), "fixture_present": arr(1)},
           "sensor_param": {}, "sensor_data": {"base_camera": {"rgb": arr(6, 8, 3, dt=np.uint8)}}}
    if lib == "torch":
        conv = lambda d: {k: conv(v) if isinstance(v, dict) else torch.as_tensor(v) for k, v in d.items()}  # noqa: E731
        return conv(obs)
    return obs


def test_rgb_layout_is_the_same_on_numpy_and_torch():
    flat_np = rgb_state_obs(_fake_rgb_obs(1, True, "numpy"), batched=True)
    flat_t = rgb_state_obs(_fake_rgb_obs(1, True, "torch"), batched=True)
    assert flat_np["state"].shape == (1, 26) and flat_np["rgb"].shape == (1, 6, 8, 3) and flat_np["rgb"].dtype == np.uint8
    assert torch.equal(torch.as_tensor(flat_np["state"]), flat_t["state"])
    assert torch.equal(torch.as_tensor(flat_np["rgb"]), flat_t["rgb"])
    single = rgb_state_obs({k: v for k, v in _fake_rgb_obs(1, True, "numpy").items()}, batched=True)
    assert single["state"][0, :9].tolist() == _fake_rgb_obs(1, True, "numpy")["agent"]["qpos"][0].tolist()


def test_cnn_encoder_on_paper_sized_images():
    enc = Encoder({"state": (42,), "rgb": (120, 160, 3)})
    obs = {"rgb": torch.randint(0, 256, (4, 120, 160, 3), dtype=torch.uint8), "state": torch.randn(4, 42)}
    out = enc(obs)
    assert out.shape == (4, enc.out_dim) and enc.out_dim == 256 + 42
    out.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in enc.parameters())


@pytest.mark.gpu
def test_gpu_vec_shapes_and_autoreset():
    env = make_vec_env("FixturePegInsertion-v2", 256, backend="gpu", env_kwargs=dict(fixture="optimal", max_episode_steps=EPISODE))
    try:
        obs, _ = env.reset(seed=3)
        assert obs.shape == (256, 42) and obs.device.type == "cuda"
        for _ in range(EPISODE):
            obs, reward, term, trunc, info = env.step(torch.zeros(256, 3, device="cuda"))
        assert reward.device.type == "cuda" and bool(info["done"].all())
        assert info["final_obs"].shape == obs.shape and not torch.equal(info["final_obs"], obs)
        assert torch.equal(info["episode"]["length"].cpu(), torch.full((256,), EPISODE))
    finally:
        env.close()
