"""A compliant Cartesian controller for the Panda: joint torques every physics step from a spring-damper on the
TCP's pose error (Cartesian impedance), or its operational-space form, instead of the tasks' stiff IK position
control. The paper ran its inner loop under operational-space control; ManiSkill 3 ships none.

Control law (base frame, every physics step)::

    e   = (p* - p,  log(q* q^-1))                  pose error: metres, and axis-angle radians about base axes
    xd  = J qd                                     TCP twist (linear m/s, angular rad/s)
    F   = K e - D xd                               impedance form  (K in N/m and N·m/rad, D in N·s/m and N·m·s/rad)
    F   = Lambda (K e - D xd),  Lambda = (J M^-1 J^T)^-1    operational-space form (K in 1/s^2, D in 1/s)
    tau = J^T F + N (k_ns (q0 - q) - d_ns qd) + c(q, qd)

``p*, q*`` is the accumulated impedance target (ManiSkill's ``use_target`` semantics: each action moves the
target, not the current TCP); ``q0`` the arm's posture at reset; ``N`` the null-space projector; ``c`` the
Coriolis and centrifugal torques (physx_cpu only). The arm's own gravity is balanced the way ManiSkill balances
it for every control mode: gravity is disabled on the robot's links when the mode is set.

Damping: all velocity terms together are one joint-space damping matrix B (tau_damp = -B qd). Where the mass matrix
M is known (physx_cpu) it is applied implicitly, tau_damp = -B (M + dt B)^-1 M qd, the torque after which the
velocity is (I + dt M^-1 B)^-1 qd (implicit Euler: stable at any dt, so at the tasks' 100 Hz); without M (physx_cuda)
it is explicit, -B qd, and needs about 1 kHz.

Backends: on physx_cpu (one env) the pose, Jacobian and mass matrix come from SAPIEN's Pinocchio model of the
simulated articulation; on physx_cuda (many envs) the pose and Jacobian come from ManiSkill's batched kinematics
(pytorch_kinematics on the GPU). Everything after that is the same batched torch code, and the torques go
through the articulation's ``qf`` (the arm's joint drives are set to zero stiffness and damping).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from gymnasium import spaces
from mani_skill.agents.controllers.base_controller import BaseController, ControllerConfig
from mani_skill.agents.controllers.utils.kinematics import Kinematics
from mani_skill.utils.geometry.rotation_conversions import (
    axis_angle_to_quaternion,
    matrix_to_quaternion,
    quaternion_invert,
    quaternion_multiply,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
)

FRANKA_TRANSLATIONAL_STIFFNESS = 150.0
"""N/m. libfranka ``examples/cartesian_impedance_control.cpp`` (``translational_stiffness{150.0}``)."""
FRANKA_ROTATIONAL_STIFFNESS = 10.0
"""N·m/rad. libfranka ``examples/cartesian_impedance_control.cpp`` (``rotational_stiffness{10.0}``)."""
FRANKA_NULLSPACE_STIFFNESS = 20.0
"""N·m/rad per joint. franka_ros ``cartesian_impedance_example_controller.h`` (``nullspace_stiffness_{20.0}``, its
law ``nullspace_stiffness_ (q_d - q) - 2 sqrt(nullspace_stiffness_) dq`` projected by I - J^T J^T+); its dynamic-
reconfigure default (``cfg/compliance_param.cfg``) is 0.5. libfranka's example has no null-space term."""

SERL_TARGET_LEAD_FORCE_N = 2000.0 * 0.01
"""N per axis: the most spring force SERL's Franka impedance controller (rail-berkeley/serl_franka_controllers,
``cfg/compliance_param.cfg``) lets its target exert: translational stiffness 2000 N/m times the error clip 0.01 m."""
SERL_TARGET_LEAD_TORQUE_NM = 150.0 * 0.05
"""N·m: the same for rotation, rotational stiffness 150 times the clip 0.05 of its quaternion-vector error."""

MIN_SIM_FREQ_HZ_IMPLICIT = 100
"""The lowest physics rate accepted where the damping is implicit (physx_cpu, the mass matrix known): the tasks' rate."""
MIN_SIM_FREQ_HZ_EXPLICIT = 1000
"""The lowest physics rate accepted where the damping is explicit (physx_cuda, no mass matrix): explicit damping
diverges unless dt < 2 x inertia / damping on every mode, and the hand's inertia about its own axis is small
(docs/impedance.md)."""


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _short_way(q: torch.Tensor) -> torch.Tensor:
    # q and -q are the same rotation; the one with w >= 0 has the angle in [0, pi]
    return torch.where(q[..., :1] < 0, -q, q)


def _critical_damping(stiffness: float) -> float:
    # libfranka's choice: damping ratio 1 for a unit mass (D = 2 sqrt(K))
    return 2.0 * math.sqrt(stiffness)


@dataclass
class EEImpedanceControllerConfig(ControllerConfig):
    """A Cartesian impedance (or operational-space) controller of one end-effector link; the action is a delta of
    the accumulated impedance target in the robot-base frame, each dimension in [-1, 1]."""

    ee_link: str = None
    """The controlled link (the Panda's ``panda_hand_tcp``)."""
    urdf_path: str = None
    """The robot's URDF, for ManiSkill's batched kinematics on physx_cuda."""
    rotation_action: bool = False
    """False: a 3-D action (dx, dy, dz), the orientation target held where it was at reset. True: a 6-D action
    (dx, dy, dz, drx, dry, drz), the rotation a rotation vector about the base's axes applied to the target."""
    planar_pitch: bool = False
    """True: a 3-D action (dx, dz, dpitch), the planar action of ``pd_ee_planar_pitch_gripper``: translation in the
    base's x-z plane and pitch about the base's y axis. The target's y stays at its reset value and its roll and yaw
    at the reset orientation's (target = R_y(pitch) x the orientation at reset): the spring resists motion across
    the plane, it does not servo it. Not with ``rotation_action``."""
    pos_limit_m: float = 0.02
    """Target translation per control step at action ±1, metres (the held IK modes' ``EE_DELTA_POS_LIMIT_M``)."""
    rot_limit_rad: float = 0.1
    """Target rotation per control step at action ±1 on one axis, radians (the held IK pose mode's 0.1)."""
    translational_stiffness: tuple[float, float, float] = (FRANKA_TRANSLATIONAL_STIFFNESS,) * 3
    """K for x, y, z of the base frame, N/m (1/s^2 with ``operational_space``). Default: libfranka's
    cartesian_impedance_control example, 150 N/m."""
    rotational_stiffness: tuple[float, float, float] = (FRANKA_ROTATIONAL_STIFFNESS,) * 3
    """K about x, y, z of the base frame, N·m/rad (1/s^2 with ``operational_space``). Default: libfranka's example,
    10 N·m/rad. libfranka's rotation error is the error quaternion's vector part, sin(angle/2) x axis, so its
    small-angle stiffness is half this; here the error is the axis-angle, so a torque M deflects by M/K."""
    translational_damping: tuple[float, float, float] = (_critical_damping(FRANKA_TRANSLATIONAL_STIFFNESS),) * 3
    """D for x, y, z, N·s/m (1/s with ``operational_space``). Default: libfranka's 2 sqrt(150) = 24.49."""
    rotational_damping: tuple[float, float, float] = (_critical_damping(FRANKA_ROTATIONAL_STIFFNESS),) * 3
    """D about x, y, z, N·m·s/rad (1/s with ``operational_space``). Default: libfranka's 2 sqrt(10) = 6.32."""
    nullspace_stiffness: float = FRANKA_NULLSPACE_STIFFNESS
    """Pull of each arm joint toward its angle at reset inside the task's null space, N·m/rad (franka_ros, 20)."""
    nullspace_damping: float = _critical_damping(FRANKA_NULLSPACE_STIFFNESS)
    """Joint damping inside the null space, N·m·s/rad (franka_ros: 2 sqrt(20) = 8.94)."""
    operational_space: bool = False
    """True: the full operational-space form, F = Lambda (K e - D xd) with Lambda = (J M^-1 J^T)^-1 from the
    mass matrix, and the dynamically consistent null space; the gains are then per unit of task-space inertia
    (1/s^2, 1/s), so each axis responds as the same second-order system whatever the posture. Needs the
    joint-space mass matrix: physx_cpu only (SAPIEN's Pinocchio model)."""
    torque_limit_nm: Optional[tuple[float, ...]] = None
    """Per-joint torque clip, N·m (one value per controlled joint); None: no clip."""
    target_low_m: Optional[tuple[float, float, float]] = None
    """Lower corner of the box (robot-base frame, metres) the position target is clamped to; None with
    ``target_high_m`` None: unclamped (a task sets its workspace here)."""
    target_high_m: Optional[tuple[float, float, float]] = None
    """Upper corner of that box, metres."""
    explicit_damping: bool = False
    """True: the damping explicit (-B qd) on physx_cpu too, the law physx_cuda always runs (it has no mass matrix);
    it then needs ``min_sim_freq_hz_explicit``. False: implicit wherever the mass matrix is known."""
    min_sim_freq_hz: int = MIN_SIM_FREQ_HZ_IMPLICIT
    """The lowest physics rate (Hz) accepted on physx_cpu, where the damping is integrated implicitly with the mass
    matrix: building the controller under a slower simulation raises ValueError."""
    min_sim_freq_hz_explicit: int = MIN_SIM_FREQ_HZ_EXPLICIT
    """The same on physx_cuda, where the damping is explicit (no mass matrix there), Hz."""
    target_lead_limit_m: Optional[float] = None
    """Bound on the position target's lead over the TCP, metres per base axis (a box around the TCP): each action's
    new target is clamped to within it of the TCP's position at that control step, then to the target box. None:
    unbounded (the target accumulates freely)."""
    target_lead_limit_rad: Optional[float] = None
    """Bound on the orientation target's lead over the TCP, radians: the norm of the axis-angle from the TCP's
    orientation to the new target is clipped to it at each action. None: unbounded."""
    jacobian_damping: float = 1e-4
    """Tikhonov term (m^2) in the pseudo-inverse of the null-space projector: keeps it finite near singularities."""
    controller_cls = None  # set below, after the controller class

    def __post_init__(self):
        for name in ("rotation_action", "planar_pitch", "operational_space", "explicit_damping"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.rotation_action and self.planar_pitch:
            raise ValueError("rotation_action=True (6-D pose action) and planar_pitch=True (3-D dx, dz, dpitch) are two "
                             "action spaces: give one")
        for name in ("translational_stiffness", "rotational_stiffness", "translational_damping", "rotational_damping"):
            value = getattr(self, name)
            if not isinstance(value, (tuple, list)) or len(value) != 3 or not all(_is_number(v) and v >= 0 for v in value):
                raise ValueError(f"{name} must be three finite numbers >= 0 (x, y, z), got {value!r}")
        for name in ("pos_limit_m", "rot_limit_rad", "nullspace_stiffness", "nullspace_damping", "jacobian_damping"):
            value = getattr(self, name)
            if not _is_number(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("target_lead_limit_m", "target_lead_limit_rad"):
            value = getattr(self, name)
            if value is not None and (not _is_number(value) or value <= 0):
                raise ValueError(f"{name} must be a finite number > 0 or None (unbounded), got {value!r}")
        for name in ("min_sim_freq_hz", "min_sim_freq_hz_explicit"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer (Hz), got {value!r}")
        if (self.target_low_m is None) != (self.target_high_m is None):
            raise ValueError(f"target_low_m and target_high_m must both be set or both None, got "
                             f"{self.target_low_m!r} and {self.target_high_m!r}")
        if self.target_low_m is not None:
            boxes = (self.target_low_m, self.target_high_m)
            if not all(isinstance(b, (tuple, list)) and len(b) == 3 and all(_is_number(v) for v in b) for b in boxes) or not all(
                    lo <= hi for lo, hi in zip(*boxes)):
                raise ValueError(f"target_low_m / target_high_m must be three numbers each with low <= high, got "
                                 f"{self.target_low_m!r} and {self.target_high_m!r}")
        if self.torque_limit_nm is not None and (not isinstance(self.torque_limit_nm, (tuple, list)) or len(
                self.torque_limit_nm) != len(self.joint_names) or not all(_is_number(v) and v > 0 for v in self.torque_limit_nm)):
            raise ValueError(f"torque_limit_nm must be one positive number per joint ({len(self.joint_names)}: "
                             f"{list(self.joint_names)}) or None, got {self.torque_limit_nm!r}")

    def required_sim_freq_hz(self, gpu: bool) -> int:
        """The lowest physics rate (Hz) this config runs at: ``min_sim_freq_hz_explicit`` where the damping is explicit
        (physx_cuda, which has no mass matrix, or ``explicit_damping``), else ``min_sim_freq_hz``."""
        return self.min_sim_freq_hz_explicit if gpu or self.explicit_damping else self.min_sim_freq_hz

    def record(self) -> dict:
        """The config as a result file records it: every field that shapes the law (gains with their units in the
        names, limits, options, rates), JSON-ready; not the URDF's path (a machine's install location)."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name in ("urdf_path", "controller_cls"):
                continue
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

class EEImpedanceController(BaseController):
    """Cartesian impedance / operational-space control of ``config.ee_link`` through joint torques (see the
    module docstring for the law). ``set_action`` moves the target once per control step;
    ``before_simulation_step`` computes and applies the torques before every physics step."""

    config: EEImpedanceControllerConfig
    sets_target_qpos = False
    sets_target_qvel = False

    def __init__(self, config, articulation, control_freq, sim_freq=None, scene=None):
        if sim_freq is None:
            sim_freq = round(1.0 / articulation.px.timestep)
        self._explicit = articulation.device.type == "cuda" or config.explicit_damping
        needed = config.required_sim_freq_hz(articulation.device.type == "cuda")
        if sim_freq < needed:
            raise ValueError(
                f"the impedance controller needs a physics rate of at least {needed} Hz with "
                f"{'explicit damping (it diverges on the light wrist below it)' if self._explicit else 'implicit damping'}, "
                f"got sim_freq {sim_freq} Hz: pass sim_config=dict(sim_freq={needed}) or faster")
        self._dt = 1.0 / sim_freq
        self._target_p = None
        self._target_q = None
        self._posture = None
        self._planar_q0 = None  # planar_pitch: the orientation at reset, whose roll and yaw the target keeps
        self._planar_pitch = None  # planar_pitch: the target's pitch about the base's y from that orientation, rad
        super().__init__(config, articulation, control_freq, sim_freq=sim_freq, scene=scene)

    # ------------------------------------------------------------------ setup
    def _initialize_joints(self):
        super()._initialize_joints()
        if self.config.ee_link is None:
            raise ValueError("EEImpedanceControllerConfig.ee_link must name the controlled link, got None")
        if self.config.ee_link not in self.articulation.links_map:
            raise ValueError(f"ee_link {self.config.ee_link!r} is not a link of {self.articulation.name}; its links: "
                             f"{sorted(self.articulation.links_map)}")
        self.ee_link = self.articulation.links_map[self.config.ee_link]
        self._gpu = self.device.type == "cuda"
        if self.config.operational_space and self._gpu:
            raise ValueError("operational_space=True needs the joint-space mass matrix (SAPIEN's Pinocchio model), "
                             "which physx_cuda does not offer: use operational_space=False on the GPU")
        n = len(self.joints)
        f = dict(dtype=torch.float32, device=self.device)
        self._K = torch.tensor([*self.config.translational_stiffness, *self.config.rotational_stiffness], **f)
        self._D = torch.tensor([*self.config.translational_damping, *self.config.rotational_damping], **f)
        self._eye_n = torch.eye(n, **f)
        self._eye6 = torch.eye(6, **f)
        self._D_matrix = torch.diag(self._D)
        self._tau_limit = (None if self.config.torque_limit_nm is None
                           else torch.tensor(self.config.torque_limit_nm, **f))
        self._bounds = (None if self.config.target_low_m is None else
                        (torch.tensor(self.config.target_low_m, **f), torch.tensor(self.config.target_high_m, **f)))
        if self._gpu:
            self.kinematics = Kinematics(self.config.urdf_path, self.config.ee_link, self.articulation,
                                         self.active_joint_indices)
            if list(self.kinematics.active_ancestor_joint_idxs) != [int(i) for i in self.active_joint_indices]:
                raise ValueError(f"the controlled joints {list(self.config.joint_names)} must be exactly the chain "
                                 f"from the root to {self.config.ee_link!r}, in order")
        else:
            art = self.articulation._objs[0]
            self._pm = art.create_pinocchio_model()
            self._ee_index = self.ee_link._objs[0].index
            self._arm_idx = self.active_joint_indices.cpu().numpy()
            self._arm_block = np.ix_(self._arm_idx, self._arm_idx)
            self._qf = np.zeros(art.dof, np.float32)  # the other joints (the fingers) get no torque

    def _initialize_action_space(self):
        dim = 6 if self.config.rotation_action else 3  # planar_pitch: (dx, dz, dpitch)
        self.single_action_space = spaces.Box(-np.ones(dim, np.float32), np.ones(dim, np.float32), dtype=np.float32)

    def set_drive_property(self):
        # torques replace the drives: a drive left stiff would fight the spring
        for joint in self.joints:
            joint.set_drive_properties(0.0, 0.0, force_limit=0.0, mode="force")
            joint.set_friction(0.0)

    # ------------------------------------------------------------------ kinematics
    def _kinematics(self):
        """(p (n,3), q wxyz (n,4), J (n,6,dof), qd (n,dof), q (n,dof)) of the TCP in the robot-base frame; on CPU also
        the mass matrix (n,dof,dof) and Coriolis torques (n,dof) (None on the GPU)."""
        if self._gpu:
            px = self.scene.px
            px.gpu_fetch_articulation_qpos()  # ManiSkill fetches once per control step; torques need each physics step
            px.gpu_fetch_articulation_qvel()
            qpos = self.articulation.get_qpos()[:, self.active_joint_indices]
            qvel = self.articulation.get_qvel()[:, self.active_joint_indices]
            chain = self.kinematics.pk_chain
            T = chain.forward_kinematics(qpos).get_matrix()
            J = chain.jacobian(qpos)
            return T[:, :3, 3], matrix_to_quaternion(T[:, :3, :3]), J, qvel, qpos, None, None
        art = self.articulation._objs[0]
        q_all = art.get_qpos()
        qd_all = art.get_qvel()
        pm = self._pm
        pm.compute_forward_kinematics(q_all)
        pose = pm.get_link_pose(self._ee_index)
        R = pose.to_transformation_matrix()[:3, :3]
        J_local = pm.compute_single_link_local_jacobian(q_all, self._ee_index)[:, self._arm_idx]
        J = np.vstack([R @ J_local[:3], R @ J_local[3:]])  # link frame -> base frame, at the TCP
        M = torch.from_numpy(pm.compute_generalized_mass_matrix(q_all)[self._arm_block]).float()[None]
        c = torch.from_numpy(art.compute_passive_force(gravity=False, coriolis_and_centrifugal=True)[self._arm_idx]).float()[None]
        t = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32))[None]
        return t(pose.p), t(pose.q), t(J), t(qd_all[self._arm_idx]), t(q_all[self._arm_idx]), M, c

    def tcp_pose_at_base(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The TCP's position (n, 3) and wxyz quaternion (n, 4) in the robot-base frame, from the kinematics the
        torques use."""
        p, q = self._kinematics()[:2]
        return p, q

    def operational_space_inertia(self) -> torch.Tensor:
        """Lambda = (J M^-1 J^T)^-1 (n, 6, 6) at the current posture: the hand's apparent mass (kg) and inertia
        (kg·m²) in the base frame. physx_cpu only (the mass matrix)."""
        _, _, J, _, _, M, _ = self._kinematics()
        if M is None:
            raise ValueError("operational_space_inertia needs the joint-space mass matrix, which physx_cuda does not offer")
        return torch.linalg.inv(J @ torch.linalg.inv(M) @ J.transpose(1, 2))

    @property
    def target_pose_at_base(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The impedance target: position (n, 3) and wxyz quaternion (n, 4), robot-base frame."""
        return self._target_p.clone(), self._target_q.clone()

    def set_target_box(self, low_m, high_m) -> None:
        """Clamp the position target to the box ``low_m``..``high_m`` (robot-base frame, metres; a task's workspace)
        from the next action on; recorded in ``config`` (``target_low_m``, ``target_high_m``)."""
        low, high = tuple(float(v) for v in low_m), tuple(float(v) for v in high_m)
        dataclasses.replace(self.config, target_low_m=low, target_high_m=high)  # checks the box as the config does
        self.config.target_low_m, self.config.target_high_m = low, high
        f = dict(dtype=torch.float32, device=self.device)
        self._bounds = (torch.tensor(low, **f), torch.tensor(high, **f))

    # ------------------------------------------------------------------ control
    def reset(self):
        p, q, _, _, qpos, _, _ = self._kinematics()
        if self._target_p is None:
            self._target_p, self._target_q, self._posture = p.clone(), q.clone(), qpos.clone()
            self._planar_q0, self._planar_pitch = q.clone(), torch.zeros(p.shape[0], device=p.device, dtype=p.dtype)
        else:
            m = self.scene._reset_mask
            self._target_p[m], self._target_q[m], self._posture[m] = p[m], q[m], qpos[m]
            self._planar_q0[m], self._planar_pitch[m] = q[m], 0.0

    def set_action(self, action):
        action = torch.clamp(self._preprocess_action(torch.as_tensor(action, device=self.device).float()), -1.0, 1.0)
        lead_m, lead_rad = self.config.target_lead_limit_m, self.config.target_lead_limit_rad
        tcp_p, tcp_q = self.tcp_pose_at_base() if lead_m is not None or lead_rad is not None else (None, None)
        planar = self.config.planar_pitch
        if planar:
            # (dx, dz, dpitch) -> the translation (dx, 0, dz); the pitch goes to the orientation below
            move = torch.stack([action[:, 0], torch.zeros_like(action[:, 0]), action[:, 1]], -1)
        else:
            move = action[:, :3]
        p = self._target_p + move * self.config.pos_limit_m
        if lead_m is not None:
            p = torch.clamp(p, tcp_p - lead_m, tcp_p + lead_m)
        if planar:
            p = torch.cat([p[:, :1], self._target_p[:, 1:2], p[:, 2:]], -1)  # y held where it was (its reset value)
        if self._bounds is not None:
            # last, so the target stays in the workspace; per axis, the result lies in both boxes wherever they overlap
            p = torch.clamp(p, self._bounds[0], self._bounds[1])
        self._target_p = p
        if planar:
            pitch = self._planar_pitch + action[:, 2] * self.config.rot_limit_rad
            if lead_rad is not None:
                # the bound on the pitch alone: within lead_rad of the TCP's pitch from the reset orientation
                rel = quaternion_to_matrix(quaternion_multiply(tcp_q, quaternion_invert(self._planar_q0)))
                tcp_pitch = torch.atan2(rel[:, 0, 2], rel[:, 2, 2])
                pitch = torch.clamp(pitch, tcp_pitch - lead_rad, tcp_pitch + lead_rad)
            self._planar_pitch = pitch
            zero = torch.zeros_like(pitch)
            q = quaternion_multiply(axis_angle_to_quaternion(torch.stack([zero, pitch, zero], -1)), self._planar_q0)
            self._target_q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
        elif self.config.rotation_action:
            dq = axis_angle_to_quaternion(action[:, 3:6] * self.config.rot_limit_rad)
            q = quaternion_multiply(dq, self._target_q)  # about the base's axes, as the held pose mode
            q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
            if lead_rad is not None:
                # the target's rotation from the TCP, its angle clipped to the bound about the same axis
                lead = quaternion_to_axis_angle(_short_way(quaternion_multiply(q, quaternion_invert(tcp_q))))
                angle = torch.linalg.norm(lead, dim=-1, keepdim=True)
                shrink = torch.where(angle > lead_rad, lead_rad / angle.clamp(min=1e-12), 1.0)
                q = quaternion_multiply(axis_angle_to_quaternion(lead * shrink), tcp_q)
                q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
            self._target_q = q

    def compute_torques(self) -> torch.Tensor:
        """Joint torques (n, dof) for the current state and target (the control law of the module docstring)."""
        p, q, J, qd, qpos, M, c = self._kinematics()
        # dq = q* (x) q^-1, written out (ManiSkill's product standardises and restacks: slower per physics step)
        w1, v1, w2, v2 = self._target_q[:, :1], self._target_q[:, 1:], q[:, :1], -q[:, 1:]
        dq = torch.cat([w1 * w2 - (v1 * v2).sum(-1, keepdim=True), w1 * v2 + w2 * v1 + torch.linalg.cross(v1, v2)], -1)
        dq = dq * torch.where(dq[:, :1] < 0, -1.0, 1.0)  # the short way round
        sin_half = torch.linalg.norm(dq[:, 1:], dim=-1, keepdim=True)
        # axis-angle = axis x 2 atan2(sin, cos) of the half angle; the ratio tends to 2 at zero rotation
        scale = torch.where(sin_half > 1e-8, 2.0 * torch.atan2(sin_half, dq[:, :1]) / sin_half.clamp(min=1e-8), 2.0)
        e = torch.cat([self._target_p - p, dq[:, 1:] * scale], -1)
        Jt = J.transpose(1, 2)
        D = self._D_matrix
        if self.config.operational_space:
            M_inv = torch.linalg.inv(M)
            Lam = torch.linalg.pinv(J @ M_inv @ Jt)
            J_bar_t = Lam @ J @ M_inv  # transpose of the dynamically consistent inverse M^-1 J^T Lambda
            spring, D = (Lam @ (self._K * e)[..., None])[..., 0], Lam @ D
        else:
            spring = self._K * e
            J_bar_t = torch.linalg.solve(J @ Jt + self.config.jacobian_damping * self._eye6, J)
        null = self._eye_n - Jt @ J_bar_t
        # every velocity term as one joint-space damping matrix B: tau_damp = -B qd
        B = Jt @ D @ J + self.config.nullspace_damping * null
        v = qd[..., None]
        if not self._explicit:
            # implicit Euler: the damping torque that leaves qd_next = (I + dt M^-1 B)^-1 qd, stable at any dt
            v = torch.linalg.solve(M + self._dt * B, M @ v)
        posture = (self.config.nullspace_stiffness * (self._posture - qpos))[..., None]
        tau = (Jt @ spring[..., None] + null @ posture - B @ v)[..., 0]
        if c is not None:
            tau = tau + c
        if self._tau_limit is not None:
            tau = torch.clamp(tau, -self._tau_limit, self._tau_limit)
        return tau

    def before_simulation_step(self):
        tau = self.compute_torques()
        if self._gpu:
            qf = torch.zeros_like(self.articulation.get_qpos())
            qf[:, self.active_joint_indices] = tau.to(qf.dtype)
            self.articulation.set_qf(qf)
            self.scene.px.gpu_apply_articulation_qf()
        else:
            self._qf[self._arm_idx] = tau[0].numpy()
            self.articulation._objs[0].set_qf(self._qf)

    def get_state(self) -> dict:
        state = {"target_pose": torch.cat([self._target_p, self._target_q], -1), "posture": self._posture.clone()}
        if self.config.planar_pitch:
            state |= {"planar_q0": self._planar_q0.clone(), "planar_pitch": self._planar_pitch.clone()}
        return state

    def set_state(self, state: dict):
        self._target_p, self._target_q = state["target_pose"][:, :3].clone(), state["target_pose"][:, 3:].clone()
        self._posture = state["posture"].clone()
        if self.config.planar_pitch:
            self._planar_q0, self._planar_pitch = state["planar_q0"].clone(), state["planar_pitch"].clone()

    def __repr__(self):
        return (f"{self.__class__.__name__}(dof={self.single_action_space.shape[0]}, end_link={self.config.ee_link}, "
                f"operational_space={self.config.operational_space}, joints=({', '.join(j.name for j in self.joints)}))")


EEImpedanceControllerConfig.controller_cls = EEImpedanceController
