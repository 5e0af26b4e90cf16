"""One CPU environment with numpy in and out, seeded correctly, that passes gymnasium's ``check_env``."""

from __future__ import annotations

import copy

import gymnasium as gym
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper


class SingleEnv(CPUGymWrapper):
    """ManiSkill's ``CPUGymWrapper`` (unbatched numpy) plus what ``check_env`` needs: a fresh observation
    object per call (camera intrinsics are otherwise shared between calls)."""

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        return copy.deepcopy(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return copy.deepcopy(obs), float(reward), bool(terminated), bool(truncated), info


def make_single_env(env_id: str, **kwargs) -> SingleEnv:
    """``gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="cpu", **kwargs)`` wrapped as a
    single numpy env. ``ignore_terminations`` and ``record_metrics`` go to the wrapper."""
    for k in ("num_envs", "sim_backend"):
        if k in kwargs:
            raise ValueError(f"make_single_env makes one physx_cpu env; do not pass {k}={kwargs[k]!r}")
    wrapper_kwargs = {k: kwargs.pop(k) for k in ("ignore_terminations", "record_metrics") if k in kwargs}
    kwargs.setdefault("render_backend", "cpu")
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", **kwargs)
    return SingleEnv(env, **wrapper_kwargs)
