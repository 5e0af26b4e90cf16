"""The robot: ManiSkill's Panda plus control modes whose gripper is held closed (the paper's inner-loop
actions move only the end-effector; the object is already grasped)."""

from __future__ import annotations

import dataclasses
import functools
import math
from copy import deepcopy
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from mani_skill.agents.controllers import PDJointPosMimicControllerConfig
from mani_skill.agents.controllers.pd_ee_pose import PDEEPoseController, PDEEPoseControllerConfig
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosMimicController
from mani_skill.utils.geometry.rotation_conversions import matrix_to_quaternion, quaternion_to_matrix
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils import gym_utils
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda import Panda

from fixture_bench.scene.impedance import (
    FRANKA_ROTATIONAL_STIFFNESS,
    FRANKA_TRANSLATIONAL_STIFFNESS,
    SERL_TARGET_LEAD_FORCE_N,
    SERL_TARGET_LEAD_TORQUE_NM,
    EEImpedanceControllerConfig,
)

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


class SignedPDEEPoseController(PDEEPoseController):
    """ManiSkill 3.0.1's delta-pose controller with the rotation's sign fixed: it scales the norm-clipped rotation
    action by ``rot_lower`` (negative), so +1 about z turned the hand clockwise (ManiSkill issue #1469, fix
    proposed in PR #1472: scale by ``rot_upper``). Here +droll/dpitch/dyaw rotate positively about the base's axes."""

    def _clip_and_scale_action(self, action):
        pos = gym_utils.clip_and_scale_action(action[:, :3], self.action_space_low[:3], self.action_space_high[:3])
        rot = action[:, 3:].clone()
        norm = torch.linalg.norm(rot, dim=1, keepdim=True)
        rot = torch.where(norm > 1, rot / norm.clamp(min=1e-12), rot)  # clipped by its norm, as upstream
        return torch.hstack([pos, rot * torch.as_tensor(self.config.rot_upper, dtype=rot.dtype, device=rot.device)])


@dataclass
class SignedPDEEPoseControllerConfig(PDEEPoseControllerConfig):
    controller_cls = SignedPDEEPoseController


class BinaryGripperController(PDJointPosMimicController):
    """A one-dimensional open/close command: an action > 0 opens the fingers fully (target ``upper``), any other
    value closes them onto the held object (target ``lower``, below fully closed so the drive keeps squeezing).
    A threshold, not ManiSkill's linear map: a half-open target would neither hold nor release a thin object."""

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(-np.ones(1, np.float32), np.ones(1, np.float32), dtype=np.float32)

    def set_action(self, action):
        action = self._preprocess_action(action)
        self._step = 0
        self._start_qpos = self.qpos
        opened = (action[:, :1] > 0).expand_as(self.qpos)
        self._target_qpos = torch.where(opened, torch.full_like(self.qpos, self.config.upper),
                                        torch.full_like(self.qpos, self.config.lower))
        self.set_drive_targets(self._target_qpos)


@dataclass
class BinaryGripperControllerConfig(PDJointPosMimicControllerConfig):
    normalize_action: bool = False
    controller_cls = BinaryGripperController


class PlanarPitchEEController(SignedPDEEPoseController):
    """End-effector motion in one vertical plane of the robot base: a 3-D action (dx, dz, dpitch), ±1 = ±``pos_upper``
    metres and ±``rot_upper`` radians; pitch is a positive rotation about the base's y axis. The target keeps the
    TCP at ``plane_y_m`` in the base frame and the hand's roll and yaw at those of ``reference_quat`` (the rest
    orientation), so contact forces across the plane are resisted instead of accumulating as drift."""

    config: "PlanarPitchEEControllerConfig"

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(-np.ones(3, np.float32), np.ones(3, np.float32), dtype=np.float32)

    def _clip_and_scale_action(self, action):
        # the 3-D action becomes ManiSkill's 6-D delta pose (dx, 0, dz, 0, dpitch, 0)
        a = torch.clamp(action, -1.0, 1.0)
        z = torch.zeros_like(a[:, :1])
        pos = torch.cat([a[:, :1], z, a[:, 1:2]], -1) * float(self.config.pos_upper)
        rot = torch.cat([z, a[:, 2:3] * float(self.config.rot_upper), z], -1)
        return torch.hstack([pos, rot])

    def compute_target_pose(self, prev_ee_pose_at_base, action):
        ref = torch.as_tensor(self.config.reference_quat, dtype=action.dtype, device=action.device).expand(action.shape[0], 4)
        r_ref = quaternion_to_matrix(ref)
        rel = quaternion_to_matrix(prev_ee_pose_at_base.q) @ r_ref.transpose(-1, -2)
        pitch = torch.atan2(rel[:, 0, 2], rel[:, 2, 2]) + action[:, 4]
        c, s, zero, one = torch.cos(pitch), torch.sin(pitch), torch.zeros_like(pitch), torch.ones_like(pitch)
        r_y = torch.stack([torch.stack([c, zero, s], -1), torch.stack([zero, one, zero], -1), torch.stack([-s, zero, c], -1)], -2)
        q = matrix_to_quaternion(r_y @ r_ref)
        p = prev_ee_pose_at_base.p + action[:, :3]
        p = torch.cat([p[:, :1], torch.full_like(p[:, 1:2], float(self.config.plane_y_m)), p[:, 2:]], -1)
        return Pose.create_from_pq(p, q)


@dataclass
class PlanarPitchEEControllerConfig(SignedPDEEPoseControllerConfig):
    plane_y_m: float = 0.0
    """The TCP's y in the robot-base frame that the target holds, metres."""
    reference_quat: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    """The hand orientation (wxyz, base frame) whose roll and yaw the target keeps: pointing down, fingers
    closing along the base's y axis (the TCP at ``PANDA_REST_QPOS``)."""
    controller_cls = PlanarPitchEEController


# Robot geometry, measured: with ManiSkill's Panda rest joint angles the TCP sits this far from the base,
# pointing straight down, fingers closing along world y. Tasks place the base so the TCP starts where they want.
PANDA_REST_QPOS = (0.0, math.pi / 8, 0.0, -math.pi * 5 / 8, 0.0, math.pi * 3 / 4, math.pi / 4)
PANDA_REST_TCP_OFFSET = (0.615, 0.0, 0.1698)
PANDA_REST_LINK6_OFFSET = (0.5270, 0.0, 0.3802)
"""Where ``panda_link6`` (the origin of joint 6, whose axis is parallel to the base's y at rest) sits from the base
at ``PANDA_REST_QPOS``, measured: adding d to joint 6 pitches the hand by -d about y around this point."""
NOMINAL_BASE = (-0.615, 0.0, 0.0)
"""Where the base is built: the rest TCP then sits over the world origin."""

EE_DELTA_POS_LIMIT_M = 0.02
"""The held modes' end-effector translation per control step at action ±1, metres (0.4 m/s at 20 Hz).
ManiSkill's pd_ee_delta_pos allows ±10 cm (2 m/s): random actions then drive a grasped peg into the box at
1-2 m/s and PhysX squeezes it out of the fingers at several m/s. The paper's public code moves the hand at most
1 cm per step (dv = 0.01); every scripted policy here commands at most 2 cm."""


IMPEDANCE_TARGET_LEAD_M = SERL_TARGET_LEAD_FORCE_N / FRANKA_TRANSLATIONAL_STIFFNESS
"""The impedance modes' bound on the target's lead over the TCP, metres per axis (0.133): the lead at which
libfranka's 150 N/m exerts the 20 N that SERL's real-Franka controller caps its spring at."""
IMPEDANCE_TARGET_LEAD_RAD = SERL_TARGET_LEAD_TORQUE_NM / FRANKA_ROTATIONAL_STIFFNESS
"""The same for rotation, radians (0.75): libfranka's 10 N·m/rad exerts SERL's 7.5 N·m cap there."""


@register_agent()
class PandaFixtureBench(Panda):
    """Panda with extra control modes:

    - ``pd_ee_delta_pos_held``: 3-D end-effector translation in the robot-base frame, ±1 = ±2 cm target
      delta (``EE_DELTA_POS_LIMIT_M``; ManiSkill's pd_ee_delta_pos with a smaller range), gripper held closed.
    - ``pd_ee_delta_pose_held``: 6-D delta pose (±2 cm, ±0.1 rad), gripper held closed; rotation about the
      base's axes with the sign ManiSkill 3.0.1's ``pd_ee_delta_pose`` inverts (``SignedPDEEPoseController``).
    - ``pd_ee_planar_pitch_gripper``: 4-D (dx, dz, dpitch, gripper): translation in the base's x-z plane (±2 cm)
      and pitch about its y axis (±0.1 rad) per step, the TCP held at y = 0 and the hand's roll and yaw at rest
      (``PlanarPitchEEController``), plus a gripper command (> 0 opens, otherwise closed and squeezing).
    - ``pd_ee_impedance_pos_held`` / ``pd_ee_impedance_pose_held``: Cartesian impedance control through joint
      torques (``fixture_bench.scene.impedance``), 3-D / 6-D deltas of the impedance target (±2 cm, ±0.1 rad), gripper
      held closed, the target's lead over the TCP bounded (``IMPEDANCE_TARGET_LEAD_M``, ``IMPEDANCE_TARGET_LEAD_RAD``);
      physics at 100 Hz or faster on physx_cpu, 1 kHz on physx_cuda. FixturePegInsertion-v2 offers
      ``pd_ee_impedance_pos_held`` and FixtureWrench-v1 ``pd_ee_impedance_pose_held`` opt-in (their defaults stay IK).
    - ``pd_ee_impedance_planar_pitch_gripper``: 4-D, the planar action of ``pd_ee_planar_pitch_gripper`` (dx, dz,
      dpitch about the base's y; ±2 cm, ±0.1 rad) as a delta of the impedance target, its y and its roll and yaw held
      at reset (``EEImpedanceControllerConfig.planar_pitch``), the same lead bound, plus the same gripper command
      (> 0 opens). FixtureShallowInsertion-v1 offers it opt-in.

    All of ManiSkill's Panda modes stay available.
    """

    uid = "panda_fixture_bench"
    # A firmer grip than ManiSkill's default (stiffness 1e3, 20 N of squeeze): a peg that stops against the
    # wall tilts in the fingers, and in the 0.3 mm bore a peg tilted by a few degrees jams. At 5e3 / 100 N
    # the probe reached 0.70 (30 seeds, sigma_along 2 cm), at 1e4 / 200 N 0.83. 1e4 does not crush through
    # at 50 solver iterations (it does at 15). Franka's hand squeezes 70 N continuous, 140 N peak: 200 N is
    # a stiffer industrial gripper.
    gripper_stiffness = 1e4
    gripper_damping = 1e2
    gripper_force_limit = 200
    # Franka's joint torque limits (datasheet: 87 N·m for joints 1-4, 12 N·m for 5-7) instead of ManiSkill's 100
    # for all: random actions that press the peg into the box squeeze it out of the fingers less often
    # (robustness run, 1000 episodes: peg out of the workspace in 8 vs 12, reported-velocity spikes in 20 vs 43);
    # the probe and the searches do not notice (40 seeds: probe 0.88, best search 0.12).
    arm_force_limit = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)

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
        pos_arm = deepcopy(configs["pd_ee_delta_pos"]["arm"])
        pos_arm.pos_lower, pos_arm.pos_upper = -EE_DELTA_POS_LIMIT_M, EE_DELTA_POS_LIMIT_M
        configs["pd_ee_delta_pos_held"] = dict(arm=pos_arm, gripper=held)
        pose_arm = SignedPDEEPoseControllerConfig(**{f.name: getattr(configs["pd_ee_delta_pose"]["arm"], f.name)
                                                      for f in dataclasses.fields(PDEEPoseControllerConfig)})
        pose_arm.pos_lower, pose_arm.pos_upper = -EE_DELTA_POS_LIMIT_M, EE_DELTA_POS_LIMIT_M
        configs["pd_ee_delta_pose_held"] = dict(arm=pose_arm, gripper=deepcopy(held))
        planar_arm = PlanarPitchEEControllerConfig(**{f.name: getattr(pose_arm, f.name) for f in dataclasses.fields(PDEEPoseControllerConfig)})
        planar_arm.rot_lower, planar_arm.rot_upper = -pose_arm.rot_upper, pose_arm.rot_upper
        gripper = BinaryGripperControllerConfig(
            self.gripper_joint_names, lower=GRIPPER_CLOSED_TARGET_M, upper=0.04, stiffness=self.gripper_stiffness,
            damping=self.gripper_damping, force_limit=self.gripper_force_limit,
            mimic={"panda_finger_joint2": {"joint": "panda_finger_joint1"}},
        )
        configs["pd_ee_planar_pitch_gripper"] = dict(arm=planar_arm, gripper=gripper)
        for mode, rotation in (("pd_ee_impedance_pos_held", False), ("pd_ee_impedance_pose_held", True)):
            arm = EEImpedanceControllerConfig(self.arm_joint_names, ee_link=self.ee_link_name, urdf_path=self.urdf_path,
                                              rotation_action=rotation, pos_limit_m=EE_DELTA_POS_LIMIT_M,
                                              rot_limit_rad=float(pose_arm.rot_upper), torque_limit_nm=self.arm_force_limit,
                                              target_lead_limit_m=IMPEDANCE_TARGET_LEAD_M,
                                              target_lead_limit_rad=IMPEDANCE_TARGET_LEAD_RAD)
            configs[mode] = dict(arm=arm, gripper=deepcopy(held))
        # the planar IK mode's action (dx, dz, dpitch) as a delta of the impedance target, and its gripper command
        planar_imp = dataclasses.replace(configs["pd_ee_impedance_pos_held"]["arm"], planar_pitch=True)
        configs["pd_ee_impedance_planar_pitch_gripper"] = dict(arm=planar_imp, gripper=deepcopy(gripper))
        return configs


IMPEDANCE_MODES = ("pd_ee_impedance_pos_held", "pd_ee_impedance_pose_held", "pd_ee_impedance_planar_pitch_gripper")
"""The robot's Cartesian impedance modes (``fixture_bench.impedance``): torques every physics step, a physics rate
they need (``EEImpedanceControllerConfig.required_sim_freq_hz``)."""


def impedance_config(mode: str) -> EEImpedanceControllerConfig:
    """The arm's controller config of the impedance mode ``mode`` (one of ``IMPEDANCE_MODES``), without a scene."""
    if mode not in IMPEDANCE_MODES:
        raise ValueError(f"{mode!r} is not an impedance control mode; those: {', '.join(IMPEDANCE_MODES)}")
    return PandaFixtureBench._controller_configs.fget(object.__new__(PandaFixtureBench))[mode]["arm"]


@functools.lru_cache(maxsize=None)
def control_modes() -> tuple[str, ...]:
    """Every control mode of ``PandaFixtureBench`` (ManiSkill's Panda modes, the three task modes above and the three impedance modes), sorted."""
    # the configs read class attributes only, so an instance without a scene lists them without building a robot
    return tuple(sorted(PandaFixtureBench._controller_configs.fget(object.__new__(PandaFixtureBench))))


def _describe(value, limit: int = 80) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= limit else text[:limit] + '...'}"


def as_action_tensor(action, device=None) -> torch.Tensor:
    """An action (torch tensor, numpy array, nested list or tuple of numbers) as a float32 tensor on ``device``
    (None: a tensor stays where it is, anything else goes to the CPU), without changing its shape. ``TypeError``
    naming the value when it is not real numbers (a string, an object, complex or bool values); ``ValueError``
    for a ragged list. One isinstance and one dtype check: this runs every step."""
    if isinstance(action, torch.Tensor):
        if action.is_complex() or action.dtype == torch.bool:
            raise TypeError(f"action must hold real numbers (a float or int array), got a tensor of dtype {action.dtype}: "
                            f"{_describe(action)}")
        return action.to(dtype=torch.float32) if device is None else action.to(device=device, dtype=torch.float32)
    given = action
    if not isinstance(action, np.ndarray):
        if isinstance(action, bool) or not isinstance(action, (list, tuple, int, float, np.number)):
            raise TypeError(f"action must be an array of real numbers (a float or int tensor, array or list), got "
                            f"{_describe(action)}")
        try:
            action = np.asarray(action)
        except ValueError as e:
            raise ValueError(f"action must be a rectangular array of numbers, got {_describe(action)}") from e
    if action.dtype.kind not in "iuf":
        raise TypeError(f"action must hold real numbers (a float or int array), got an array of dtype {action.dtype}: "
                        f"{_describe(given)}")
    arr = np.asarray(action, dtype=np.float32)
    t = torch.from_numpy(arr if arr.flags.c_contiguous else arr.copy())  # from_numpy refuses negative strides
    return t if device is None else t.to(device)
