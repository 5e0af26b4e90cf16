"""The peg's and the wrench's opt-in finger force (``PegInsertionConfig.grip_force_limit_n``,
``WrenchConfig.grip_force_limit_n``): bad values refused, and what the fingers do with it measured (squeeze force on
the held object, finger gap against the peg's 20 mm and the wrench handle's 12 mm), as shipped and at the Franka Hand's
70 N."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.tasks.base import FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N
from fixture_bench.tasks.peg_insertion import PegInsertionConfig
from fixture_bench.tasks.wrench import WrenchConfig


@pytest.mark.parametrize("value", [0, -70.0, math.nan, math.inf, True, "70", [70]],
                         ids=["zero", "negative", "nan", "inf", "bool", "string", "list"])
@pytest.mark.parametrize("config", [PegInsertionConfig, WrenchConfig], ids=["peg", "wrench"])
def test_bad_grip_force_is_refused(value, config):
    with pytest.raises(ValueError, match=rf"{config.__name__}.grip_force_limit_n must be None \(the robot's finger drive as it is\) or a "
                                         r"positive finite number in newtons \(the Franka Hand's continuous grasp force "
                                         r"is 70\), got "):
        config(grip_force_limit_n=value)


def _grip(env_id: str, mode: str, grip, rebuild: bool = False) -> tuple[float, float, float]:
    """(the smaller and the larger finger's contact force on the held object N, finger gap mm) after 3 still control
    steps."""
    kw = {} if grip is None else {"task_config": {"grip_force_limit_n": grip}}
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="cpu", obs_mode="state",
                   control_mode=mode, fixture="none", **kw)
    try:
        u = env.unwrapped
        env.reset(seed=0)
        if rebuild:
            env.reset(seed=0, options={"reconfigure": True})
        a = torch.zeros(u.single_action_space.shape)
        for _ in range(3):
            env.step(a)
        held = u.peg if env_id == "FixturePegInsertion-v2" else u.wrench
        forces = [float(np.linalg.norm(u.scene.get_pairwise_contact_forces(f, held)[0].numpy()))
                  for f in (u.agent.finger1_link, u.agent.finger2_link)]
        q = u.agent.robot.get_qpos()[0].numpy()
        return min(forces), max(forces), 1000 * float(q[7] + q[8])
    finally:
        env.close()


PEG, WRENCH = "FixturePegInsertion-v2", "FixtureWrench-v1"
F70 = FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N


@pytest.mark.parametrize("env_id, mode, grip, rebuild, force_n, gap_mm", [
    # as shipped: the drive (1e4 N/m, target 1 cm beyond closed) squeezes 172 N and sinks the fingers 5.4 mm into the peg
    (PEG, "pd_ee_delta_pos_held", None, False, (165, 180), (14.0, 15.5)),
    (PEG, "pd_ee_impedance_pos_held", None, False, (165, 180), (14.0, 15.5)),
    # at the Franka Hand's continuous 70 N the fingers squeeze 70 N and stay on the peg's surface
    (PEG, "pd_ee_delta_pos_held", F70, False, (68, 72), (19.5, 20.5)),
    (PEG, "pd_ee_impedance_pos_held", F70, False, (68, 72), (19.5, 20.5)),
    (PEG, "pd_ee_impedance_pos_held", F70, True, (68, 72), (19.5, 20.5)),  # kept on a rebuild
    # the wrench's 12 mm handle as shipped: 146 N, the fingers 2.8 mm into it (measured 2026-12-25)
    (WRENCH, "pd_ee_delta_pose_held", None, False, (140, 152), (8.7, 9.7)),
    (WRENCH, "pd_ee_impedance_pose_held", None, False, (140, 152), (8.7, 9.7)),
    # at 70 N on its surface
    (WRENCH, "pd_ee_delta_pose_held", F70, False, (68, 72), (11.5, 12.5)),
    (WRENCH, "pd_ee_impedance_pose_held", F70, False, (68, 72), (11.5, 12.5)),
], ids=["peg-ik-as-shipped", "peg-impedance-as-shipped", "peg-ik-70N", "peg-impedance-70N", "peg-impedance-70N-after-rebuild",
        "wrench-ik-as-shipped", "wrench-impedance-as-shipped", "wrench-ik-70N", "wrench-impedance-70N"])
def test_grip_force_and_finger_gap(env_id, mode, grip, rebuild, force_n, gap_mm):
    lo, hi, gap = _grip(env_id, mode, grip, rebuild)
    assert force_n[0] <= lo <= hi <= force_n[1], (lo, hi)
    assert gap_mm[0] <= gap <= gap_mm[1], gap
