"""The robot: ManiSkill's Panda plus control modes whose gripper is held closed (the paper's inner-loop
actions move only the end-effector; the object is already grasped)."""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from mani_skill.agents.controllers import PDJointPosMimicControllerConfig
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosMimicController
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda import Panda

GRIPPER_CLOSED_TARGET_M = -0.01
"""Finger target when held closed: below the fully closed position so the drive keeps squeezing a thin
object (ManiSkill's own trick); a command of 0 targets 0.015 m and drops a 2 cm peg."""


class HeldGripperController(PDJointPosMimicController):
    """A gripper controller with no action: it keeps the fingers driven toward ``GRIPPER_CLOSED_TARGET_M``."""

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(np.zeros(0, np.float32), np.zeros(0, np.float32), dtype=np.float32)

    def set_action(self, action):
        self._step = 0
        self._start_qpos = self.qpos
        self._target_qpos = torch.full_like(self.qpos, GRIPPER_CLOSED_TARGET_M)
        self.set_drive_targets(self._target_qpos)


@dataclass
class HeldGripperControllerConfig(PDJointPosMimicControllerConfig):
    controller_cls = HeldGripperController


@register_agent()
class PandaFixtureBench(Panda):
    """Panda with two extra control modes:

    - ``pd_ee_delta_pos_held``: 3-D end-effector translation in the robot-base frame, ±1 = ±10 cm target
      delta (ManiSkill's pd_ee_delta_pos), gripper held closed.
    - ``pd_ee_delta_pose_held``: 6-D delta pose (±10 cm, ±0.1 rad), gripper held closed.

    All of ManiSkill's Panda modes stay available.
    """

    uid = "panda_fixture_bench"
    # A firmer grip than ManiSkill's default: stiffness 5e3 squeezes with the full 100 N force limit (1e3
    # gave 20 N, and a peg pushed into the wall pivoted in the fingers and jammed in the hole: the wall
    # probe's success fell from 85% to 50%). 5e3 does not crush through at 50 solver iterations.
    gripper_stiffness = 5e3
    gripper_damping = 1e2
    gripper_force_limit = 100

    @property
    def _controller_configs(self):
        configs = super()._controller_configs
        held = HeldGripperControllerConfig(
            self.gripper_joint_names,
            lower=-0.01,
            upper=0.04,
            stiffness=self.gripper_stiffness,
            damping=self.gripper_damping,
            force_limit=self.gripper_force_limit,
            mimic={"panda_finger_joint2": {"joint": "panda_finger_joint1"}},
        )
        configs["pd_ee_delta_pos_held"] = dict(arm=deepcopy(configs["pd_ee_delta_pos"]["arm"]), gripper=held)
        configs["pd_ee_delta_pose_held"] = dict(arm=deepcopy(configs["pd_ee_delta_pose"]["arm"]), gripper=deepcopy(held))
        return configs
