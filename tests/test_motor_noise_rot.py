"""``UncertaintyConfig.motor_noise_rot``: Gaussian noise on the 6-D pose modes' rotation action (drx, dry, drz), off
by default; its own random stream, so the translation noise of a seed is the same with it or without; refused where the
action has no rotation and for bad values."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.tasks.base import UncertaintyConfig


def _perturbed_zero_actions(uncertainty: dict, steps: int = 3) -> torch.Tensor:
    env = gym.make("FixtureWrench-v1", num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   uncertainty=uncertainty)
    u = env.unwrapped
    env.reset(seed=7, options={"fixture": "none"})
    low = torch.as_tensor(u.single_action_space.low)
    high = torch.as_tensor(u.single_action_space.high)
    out = torch.stack([u._perturb_action(torch.zeros(1, 6), low, high)[0] for _ in range(steps)])
    env.close()
    return out


def test_rotation_noise_perturbs_only_the_rotation_and_leaves_the_translation_noise_as_it_was():
    plain = _perturbed_zero_actions({"motor_noise": 0.1})
    rot = _perturbed_zero_actions({"motor_noise": 0.1, "motor_noise_rot": 0.1})
    assert torch.equal(plain[:, 3:], torch.zeros_like(plain[:, 3:])), "without motor_noise_rot the rotation is untouched"
    assert torch.equal(rot[:, :3], plain[:, :3]), "the translation noise of the seed changed when the rotation noise was added"
    assert bool((rot[:, 3:].abs() > 0).all()), f"the rotation action was not perturbed: {rot[:, 3:]}"
    assert float(rot[:, 3:].abs().max()) < 0.6, "a 0.1 std draw of 6+ sigma: the noise is not the configured size"


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf")], ids=["negative", "nan", "inf"])
def test_bad_rotation_noise_is_refused(value):
    with pytest.raises(ValueError, match="motor_noise_rot"):
        UncertaintyConfig(motor_noise_rot=value)


@pytest.mark.parametrize(("env_id", "mode"), [("FixturePegInsertion-v2", None), ("FixturePegInsertion-v2", "pd_ee_impedance_pos_held")],
                         ids=["peg_ik_position_mode", "peg_impedance_position_mode"])
def test_a_mode_without_rotation_refuses_rotation_noise(env_id, mode):
    kwargs = {} if mode is None else {"control_mode": mode}
    with pytest.raises(ValueError, match="motor_noise_rot=0.1 perturbs the rotation action"):
        gym.make(env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                 uncertainty={"motor_noise_rot": 0.1}, **kwargs)
