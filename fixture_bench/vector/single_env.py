"""One CPU environment with numpy in and out, seeded correctly, that passes gymnasium's ``check_env``."""

from __future__ import annotations

import copy
import dataclasses

import gymnasium as gym
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper


class SingleEnv(CPUGymWrapper):
    """ManiSkill's ``CPUGymWrapper`` (unbatched numpy) plus what ``check_env`` needs: a fresh observation
    object per call (camera intrinsics are otherwise shared between calls)."""

    @property
    def spec(self):
        """A spec that re-creates this env with ``make_single_env`` (gymnasium's ``check_env`` re-makes the env
        from its spec; the inner spec's ManiSkill ``TimeLimitWrapper`` cannot be re-created by gymnasium)."""
        inner = self.env.spec
        if inner is None:
            return None
        return dataclasses.replace(
            inner,
            entry_point="fixture_bench.vector.single_env:_make_from_spec",
            kwargs={"env_id": inner.id, "wrapper_kwargs": dict(self._wrapper_kwargs), **(inner.kwargs or {})},
            max_episode_steps=None,  # the time limit lives inside (ManiSkill's own wrapper)
            additional_wrappers=(),
        )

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
    single = SingleEnv(env, **wrapper_kwargs)
    single._wrapper_kwargs = wrapper_kwargs
    return single


def _make_from_spec(env_id: str, wrapper_kwargs: dict, **kwargs) -> SingleEnv:
    kwargs = {k: v for k, v in kwargs.items() if k not in ("num_envs", "sim_backend")}
    return make_single_env(env_id, **kwargs, **wrapper_kwargs)
