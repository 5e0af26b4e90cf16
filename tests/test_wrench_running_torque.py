"""FixtureWrench-v1's opt-in nut that runs down its thread (``WrenchConfig.bolt_running_torque_nm``): a constant
(Coulomb) resisting torque. Below it an applied torque does not turn the head; above it the head turns, accelerating
at (applied - running) / inertia; bad values are refused before anything is built."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch
from mani_skill.utils.structs.pose import Pose

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.tasks.wrench import BOLT_M8_PREVAILING_TORQUE_NM, WrenchConfig

T = BOLT_M8_PREVAILING_TORQUE_NM


@pytest.fixture(scope="module")
def running_env():
    env = gym.make("FixtureWrench-v1", num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   task_config={"bolt_running_torque_nm": T})
    yield env
    env.close()


def _turn_under(env, torque_nm: float, sim_steps: int) -> float:
    """Degrees the head turns (tightening positive) under ``torque_nm`` on it alone, the wrench moved away."""
    base = env.unwrapped
    env.reset(seed=4, options={"fixture": "none"})
    base.wrench.set_pose(Pose.create_from_pq(torch.tensor([[0.3, 0.3, 0.4]]), torch.tensor([[1.0, 0, 0, 0]])))
    head = base.head._bodies[0]
    a0 = float(base.bolt_angle[0])
    for _ in range(sim_steps):
        head.add_force_torque([0.0, 0.0, 0.0], [0.0, 0.0, -torque_nm])  # clockwise from above: tightening
        base.scene.px.step()
    return math.degrees(float(base.bolt_angle[0]) - a0)


@pytest.mark.parametrize("fraction", [0.5, 0.94], ids=["half_the_running_torque", "six_percent_below_it"])
def test_below_the_running_torque_the_head_does_not_turn(running_env, fraction):
    """1 s (100 physics steps) of a torque below T: the head turns less than 0.01 degree."""
    turned = _turn_under(running_env, fraction * T, 100)
    assert abs(turned) < 0.01, f"{fraction * T:.3f} N·m (below T = {T}) turned the head {turned:.4f} degrees"


@pytest.mark.parametrize("fraction", [1.06, 1.5], ids=["six_percent_above_it", "one_and_a_half_times_it"])
def test_above_the_running_torque_the_head_turns_against_it(running_env, fraction):
    """3 physics steps (0.03 s) of a torque above T: the head turns as the net torque (applied - T) accelerates its
    inertia, (applied - T) / I * t² / 2, within 25% (the solver's discrete steps; measured within a few %)."""
    base = running_env.unwrapped
    steps = 3
    turned = _turn_under(running_env, fraction * T, steps)
    t = steps / base.sim_freq
    # implicit Euler over n steps: the angle is accel * dt² * n (n + 1) / 2, not accel * t² / 2
    dt = 1 / base.sim_freq
    want = math.degrees((fraction - 1) * T / base.cfg.bolt_inertia_kgm2 * dt * dt * steps * (steps + 1) / 2)
    assert turned > 0.0, f"{fraction * T:.3f} N·m (above T = {T}) did not turn the head in {t} s"
    assert turned == pytest.approx(want, rel=0.25), f"{fraction * T:.3f} N·m turned the head {turned:.3f} degrees, want {want:.3f}"


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"bolt_running_torque_nm": 0.0}, "positive finite"),
    ({"bolt_running_torque_nm": -0.85}, "positive finite"),
    ({"bolt_running_torque_nm": float("inf")}, "positive finite"),
    ({"bolt_running_torque_nm": float("nan")}, "positive finite"),
    ({"bolt_running_torque_nm": True}, "positive finite"),
    ({"bolt_running_torque_nm": "0.85"}, "positive finite"),
    ({"bolt_running_torque_nm": 0.85, "bolt_damping_nms": 3.0}, "bolt_damping_nms=3.0 would be unused"),
    ({"bolt_running_torque_nm": 0.85, "bolt_torque_limit_nm": 2.0}, "bolt_torque_limit_nm=2.0 would be unused"),
], ids=["zero", "negative", "inf", "nan", "bool", "string", "with_a_changed_damping", "with_a_changed_limit"])
def test_bad_running_torques_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WrenchConfig(**kwargs)


def test_the_default_is_the_viscous_drive():
    assert WrenchConfig().bolt_running_torque_nm is None
    WrenchConfig(bolt_running_torque_nm=T)  # accepted
