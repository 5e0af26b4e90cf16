"""FixtureShallowInsertion-v1: rotate a grasped thin cuboid (a phone battery) down into a shallow slot, with a stop
block as the fixture (the paper's SD insertion, after Kim & Seo 2019)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal, Optional

import sapien
import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_apply
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose

from fixture_bench.scene.agents import (EE_DELTA_POS_LIMIT_M, IMPEDANCE_MODES, PANDA_REST_LINK6_OFFSET, PANDA_REST_QPOS,
                                        PANDA_REST_TCP_OFFSET)
from fixture_bench.scene.fixtures import (BoxGeometry, FixtureSpec, PlanarXYYaw, boxes_overlap_sat, footprint_inside_rect, quat_to_yaw)
from fixture_bench.tasks.base import (FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N, ContextCameraConfig, FixtureTaskEnv, UncertaintyConfig,
                                      _as_config, face_tilt)
from fixture_bench.tasks.checks import check_fields, check_nonnegative, check_positive

CONTROL_MODE = "pd_ee_planar_pitch_gripper"
IMPEDANCE_CONTROL_MODE = "pd_ee_impedance_planar_pitch_gripper"
"""The opt-in compliant mode: the same 4-D action as a delta of the impedance target (docs/impedance.md)."""
GRASPS = ("sides", "face_pinch")
FRANKA_HAND_CONTINUOUS_FORCE_N = FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N
"""The Franka Hand's continuous grasping force (Franka Emika, Franka Hand datasheet / FCI docs: 70 N continuous,
140 N maximum); the one constant of ``fixture_bench.tasks.base``, kept under this name for the task's config."""
FRANKA_HAND_MAX_FORCE_N = 140.0
FACE_PINCH_REFERENCE_QUAT = (0.0, math.sqrt(0.5), -math.sqrt(0.5), 0.0)
"""The face pinch's unpitched hand orientation (wxyz, base frame): pointing down, rolled 90 deg about its own axis
(joint 7 + pi/2) so the fingers close along the base's x axis; the planar controller keeps its roll and yaw."""
MOUNT_COLLISION_BIT = 29
"""PhysX collision-group bit (group 2) shared by the table and the arm's mount links under a face pinch: no contacts."""
MOUNT_LINKS = ("panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4")
FACE_PINCH_MIN_TILT_DEG = 10.0
"""Flattest hand pitch a face pinch reaches: joint 6 at 5*pi/4 - tilt hits its 3.7525 rad limit at 10 deg."""


@dataclass(frozen=True)
class ShallowInsertionConfig:
    """Geometry, randomization and simulation settings of FixtureShallowInsertion-v1 (metres, degrees, kg/m³)."""

    battery_length_m: float = 0.065
    """Length of the battery (along the slot, world x): a phone battery's 6-7 cm."""
    battery_width_m: float = 0.040
    """Width of the battery (across the slot, world y; the fingers close across it)."""
    battery_thickness_m: float = 0.005
    """Thickness of the battery."""
    battery_density_kg_m3: float = 2500.0
    """Density of the battery (a Li-ion pouch cell: ~2.5 g/cm³; 33 g here)."""
    battery_friction: float = 0.5
    """Static and dynamic friction coefficient of the battery."""
    phone_friction: float = 0.5
    """Static and dynamic friction coefficient of the phone's top face, slot walls and floor."""
    slot_clearance_m: float = 0.001
    """Gap between the battery and the slot's walls on each side, when centred."""
    slot_depth_m: float = 0.003
    """Depth of the slot: shallower than the battery is thick, so a seated battery stands 2 mm proud."""
    phone_half_x_m: float = 0.07
    """Half length of the phone's top face (along the slot): room for the stop block behind the slot's end."""
    phone_half_y_m: float = 0.04
    """Half width of the phone's top face."""
    phone_height_m: float = 0.015
    """Height of the phone's top face above the table."""
    stop_thickness_m: float = 0.01
    """Thickness of the stop-block fixture (along the slot at yaw 0)."""
    stop_width_m: float = 0.06
    """Width of the stop block (across the slot at yaw 0): wider than the battery."""
    stop_height_m: float = 0.008
    """Height of the stop block above the phone's top face: above the sliding edge (3 mm over the top), below the
    battery's lower edge at reset (>= 12 mm over the top)."""
    phone_xy_range_m: float = 0.04
    """The slot's centre is uniform in ±this around its nominal position, per axis (the paper's public code)."""
    tilt_deg: tuple[float, float] = (20.0, 40.0)
    """Range of the battery's tilt from horizontal at reset (its lower edge toward +x, away from the robot), degrees."""
    start_along_m: tuple[float, float] = (0.005, 0.02)
    """Range of the lower edge's start offset from the slot's +x end wall, toward -x (over the slot)."""
    start_across_m: tuple[float, float] = (-0.0005, 0.0005)
    """Range of the battery's start offset across the slot (the hand's plane of motion holds it)."""
    start_height_m: tuple[float, float] = (0.012, 0.025)
    """Range of the lower edge's start height above the phone's top face."""
    grasp_from_end_m: float = 0.012
    """Distance from the battery's upper short end to the TCP, along the battery."""
    success_tilt_deg: float = 5.0
    """Success: the battery within this many degrees of horizontal (the public code's pi/36)."""
    success_height_m: float = 0.01
    """Success: the battery's lowest point within this of the slot floor's height (the public code's 1 cm)."""
    success_lateral_m: float = 0.005
    """Success: the battery's centre horizontally within this of the slot's centre (the public code's 5 mm)."""
    sim_freq: int = 100
    """Physics steps per second."""
    control_freq: int = 20
    """Control steps per second."""
    solver_position_iterations: int = 50
    """PhysX position iterations (as the peg task: fewer let the fingers sink into the held object)."""
    tcp_workspace_low_m: tuple[float, float, float] = (-0.20, -0.02, -0.15)
    """Lower corner of the box the commanded TCP target is clamped to, relative to the TCP's rest position over the
    robot's base (the base moves with the start pose; the pitched start sits up to 11 cm behind it and 2 cm below)."""
    tcp_workspace_high_m: tuple[float, float, float] = (0.10, 0.02, 0.10)
    """Upper corner of that box."""
    grasp: Literal["sides", "face_pinch"] = "sides"
    """How the hand holds the battery. ``sides``: fingers closing across its width (world y), pointing down.
    ``face_pinch``: Kim & Seo's grasp, fingers closing through its thickness (along the battery's normal), pointing
    along it toward its lower edge, the hand on the robot's side of its upper end (needs ``jig_height_m``)."""
    jig_height_m: float = 0.0
    """Height of a jig block (the phone's footprint) the phone stands on, metres; 0: the phone on the table. A face
    pinch's hand spans about +-10 cm across the battery's plane and would reach into the table without it."""
    pad_friction: float = 1.0
    """Face pinch only: static and dynamic friction coefficient of the finger pads (rubber-like pad, ~0.5-1; PhysX
    averages it with the battery's, 0.75 against 0.5). ``sides`` keeps ManiSkill's finger material (2.0)."""
    squeeze_force_n: float = FRANKA_HAND_CONTINUOUS_FORCE_N
    """Face pinch only: the finger drive's force limit, newtons, i.e. the squeeze on the battery (the Franka Hand's
    continuous 70 N). ``sides`` keeps the task's 200 N drive."""
    face_pinch_open_gap_m: float = 0.004
    """Face pinch only: how much wider than the battery's thickness the fingers open on an open command, metres
    (Kim & Seo's opening = thickness + a few mm; a full 8 cm opening would drive the lower finger into the phone)."""

    def __post_init__(self):
        check_fields(self, "ShallowInsertionConfig", (
            "battery_length_m", "battery_width_m", "battery_thickness_m", "battery_density_kg_m3", "slot_clearance_m",
            "slot_depth_m", "phone_half_x_m", "phone_half_y_m", "phone_height_m", "stop_thickness_m", "stop_width_m",
            "stop_height_m", "grasp_from_end_m"))
        if self.slot_depth_m >= min(self.battery_thickness_m, self.phone_height_m):
            raise ValueError(f"slot_depth_m must be < the battery's thickness and the phone's height, got {self.slot_depth_m}")
        lo, hi = self.tilt_deg
        if not 0 < lo <= hi < 90:
            raise ValueError(f"tilt_deg must be (low, high) with 0 < low <= high < 90, got {self.tilt_deg!r}")
        if self.battery_width_m / 2 > 0.04:
            raise ValueError(f"battery_width_m must fit the Panda's 8 cm opening, got {self.battery_width_m}")
        if self.grasp not in GRASPS:
            raise ValueError(f"ShallowInsertionConfig.grasp must be one of {', '.join(GRASPS)}, got {self.grasp!r}")
        check_nonnegative("ShallowInsertionConfig.jig_height_m", self.jig_height_m, unit="metres", at_most=0.3)
        check_positive("ShallowInsertionConfig.pad_friction", self.pad_friction, at_most=2.0)
        check_positive("ShallowInsertionConfig.squeeze_force_n", self.squeeze_force_n, unit="newtons",
                       at_most=FRANKA_HAND_MAX_FORCE_N, why="the Franka Hand's maximum")
        check_positive("ShallowInsertionConfig.face_pinch_open_gap_m", self.face_pinch_open_gap_m, unit="metres",
                       at_most=0.08 - self.battery_thickness_m, why="the Panda's 8 cm opening less the battery's thickness")
        if self.grasp == "face_pinch":
            if self.jig_height_m <= 0:
                raise ValueError("ShallowInsertionConfig.grasp='face_pinch' needs jig_height_m > 0 (the hand reaches below the "
                                 f"table top without a jig; docs/tasks/shallow_insertion.md), got {self.jig_height_m!r}")
            if self.tilt_deg[0] < FACE_PINCH_MIN_TILT_DEG:
                raise ValueError(f"ShallowInsertionConfig.grasp='face_pinch' needs tilt_deg >= {FACE_PINCH_MIN_TILT_DEG} "
                                 f"(joint 6's limit), got {self.tilt_deg!r}")


@register_env("FixtureShallowInsertion-v1", max_episode_steps=50)
class FixtureShallowInsertionEnv(FixtureTaskEnv):
    """
    **Task Description:**
    A Panda holds a thin battery (6.5 x 4 x 0.5 cm) by its long sides near one short end, tilted down toward +x,
    and must lay it flat into a 3 mm deep slot in a phone (1 mm clearance each side): put the lower edge into the
    slot against its +x end wall (away from the robot), rotate the battery down about that edge, open the gripper and pull away (Kim &
    Seo's skill). The fingers cannot follow the battery all the way down (they would hit the phone's top beside the
    slot), so the battery is let go tilted and falls the rest of the way. The action is 4-D
    (``pd_ee_planar_pitch_gripper``): the end-effector's translation along the slot (world x) and vertically,
    ±1 = ±2 cm per step, its pitch about the slot's short axis (world y), ±1 = ±0.1 rad, and a gripper command
    (> 0 opens, otherwise it holds). The hand stays in the vertical plane through the battery. The policy never
    sees the true slot: its state holds a per-episode noisy estimate, σ 1 cm along the slot (the camera's depth
    axis) and 1 mm across it and in height; motor noise of 0.05 action units (1 mm, 0.3°) per step.

    Opt-in ``control_mode="pd_ee_impedance_planar_pitch_gripper"``: the same 4-D action under the compliant Cartesian
    controller (libfranka's gains; the action a delta of the accumulated impedance target, clamped to the IK mode's
    workspace box; docs/impedance.md).

    Opt-in (``task_config``): ``grasp="face_pinch"`` with ``jig_height_m`` > 0, Kim & Seo's grasp: the fingers close
    through the battery's thickness (the hand rolled 90 deg, pointing along the battery toward its lower edge, the same
    4-D action about that hand), the phone on a jig, the squeeze and pad friction of a Franka Hand
    (``squeeze_force_n``, ``pad_friction``), an open command opening to the thickness + ``face_pinch_open_gap_m``.

    **Randomizations:**
    - the slot's centre (and the phone): uniform in ±4 cm around (0, 0) in x and y
    - the battery's tilt: 20-40° from horizontal
    - the lower edge's start: 0.5-2 cm over the slot from its +x end wall, 1.2-2.5 cm above the phone's top, ±0.5 mm
      across; the robot base moves with it
    - the slot estimate's error, per episode

    **Success Conditions:**
    - the battery within 5° of horizontal, its lowest point within 1 cm of the slot floor's height, its centre
      within 5 mm of the slot's centre horizontally, and no longer grasped

    **Fixture:**
    A stop block (1 cm along the slot, 6 cm across, 8 mm tall) standing on the phone's top face; pose (x, y, θ) in
    the task frame (origin at the slot's centre on its floor, axes along the world's): the block centre's offset and
    its yaw. Only its planar pose matters, since it stands on the phone's top: a block on the top face is the
    public code's fixture ("top base", against which the battery's head is placed). ``optimal``: its -x face flush
    with the slot's +x end wall, so a lower edge slid toward +x just above the top stops over the slot's end,
    drops in against the wall and is held there while the battery falls flat; ``suboptimal``: 1 cm further out
    (+x; the edge stops 1 cm beyond the slot, over the rim); ``blocking``: 1.5 cm toward the slot's centre, over the slot 0.5-1.5
    cm from its end (the battery can no longer lie in the slot). Poses whose block would not stand on the phone's top face, or
    would overlap the battery at reset, are infeasible.
    """

    reference_name = "slot"
    config_class = ShallowInsertionConfig
    _TASK_STATE = FixtureTaskEnv._TASK_STATE + ("_slot_xy",)
    default_control_mode = CONTROL_MODE
    supported_control_modes = (CONTROL_MODE, IMPEDANCE_CONTROL_MODE)
    default_uncertainty = UncertaintyConfig(sigma_along_m=0.01, motor_noise=0.05)
    contact_offset_m = 0.002
    # the inner loop's camera, the paper's 120x160, looking along the slot's short axis at the phone
    camera_look_at = ((0.0, -0.35, 0.25), (0.0, 0.0, 0.03))
    render_camera_look_at = ((0.25, -0.30, 0.25), (0.0, 0.0, 0.03))
    # the edge slides toward +x (away from the robot) onto the stop; the camera's depth error lies along the slot
    approach_dir_xy = (1.0, 0.0)
    context_camera = ContextCameraConfig(center_xy_m=(0.0, 0.0), height_m=0.6, coverage_x_m=0.2)

    def __init__(self, *args, task_config: Optional[ShallowInsertionConfig | dict] = None, reconfiguration_freq: Optional[int] = None,
                 **kwargs):
        # One CPU env rebuilds its scene at every reset (as the wrench task does): the squeezed two-pad grasp of a flat
        # box amplifies PhysX's contact caches from the previous episode, and one seed gave another episode after any
        # earlier one (0.5 degrees of yaw after one step, measured).
        if reconfiguration_freq is None:
            reconfiguration_freq = 1 if kwargs.get("num_envs", 1) == 1 else 0
        kwargs["reconfiguration_freq"] = reconfiguration_freq
        self.cfg = _as_config(task_config, self.config_class, "task_config")
        c = self.cfg
        self.slot_half_m = (c.battery_length_m / 2 + c.slot_clearance_m, c.battery_width_m / 2 + c.slot_clearance_m)
        if self.slot_half_m[0] + c.stop_thickness_m + 0.015 > c.phone_half_x_m or self.slot_half_m[1] + 0.005 > c.phone_half_y_m:
            raise ValueError(f"the phone ({c.phone_half_x_m}, {c.phone_half_y_m}) m half size leaves no rim around the slot and the stop")
        self.fixture_spec = self.make_fixture_spec(c)
        super().__init__(*args, **kwargs)

    @classmethod
    def make_fixture_spec(cls, cfg: ShallowInsertionConfig) -> FixtureSpec:
        """The stop block on the slot's floor: (x, y, θ) anywhere over the phone's top face."""
        c = cfg
        return FixtureSpec(
            geometry=BoxGeometry((c.stop_thickness_m / 2, c.stop_width_m / 2, c.stop_height_m / 2)),
            parameterization=PlanarXYYaw(),
            task_low=(-c.phone_half_x_m, -c.phone_half_y_m, -math.pi / 2),
            task_high=(c.phone_half_x_m, c.phone_half_y_m, math.pi / 2),
            table_margin_m=(c.phone_xy_range_m, c.phone_xy_range_m),
            z_rest_m=c.slot_depth_m + c.stop_height_m / 2,
        )

    # ------------------------------------------------------------------------------------------ #
    def _load_agent(self, options: dict):
        super()._load_agent(options)
        c = self.cfg
        if c.grasp != "face_pinch" or not hasattr(self.agent.controller, "controllers"):
            return
        ctrls = self.agent.controller.controllers
        arm, grip = ctrls.get("arm"), ctrls.get("gripper")
        if hasattr(arm.config, "reference_quat"):
            # the same planar action (dx, dz, dpitch about the base's y), about the rolled hand
            arm.config = dataclasses.replace(arm.config, reference_quat=FACE_PINCH_REFERENCE_QUAT)
        # open = thickness + a gap (Kim & Seo), squeeze = the Franka Hand's continuous force (the drive's force limit)
        grip.config = dataclasses.replace(grip.config, upper=(c.battery_thickness_m + c.face_pinch_open_gap_m) / 2,
                                          force_limit=c.squeeze_force_n)
        grip.set_drive_property()
        pad = sapien.physx.PhysxMaterial(static_friction=c.pad_friction, dynamic_friction=c.pad_friction, restitution=0.0)
        for name in ("panda_leftfinger", "panda_rightfinger"):
            for obj in self.agent.robot.links_map[name]._objs:
                for shape in obj.collision_shapes:
                    shape.set_physical_material(pad)

    def _load_task_scene(self, options: dict):
        c = self.cfg
        self.table_scene = TableSceneBuilder(self)
        self.table_scene.build()
        if c.grasp == "face_pinch":
            # The face pinch's hand points along the battery, so the base sits 15-23 cm further below the TCP, below the
            # table top by up to 25 cm: the robot stands on its own mount at the table's edge, and its shoulder and upper
            # arm (links 0-4, never near the work) do not collide with the table's box; the hand and the forearm do.
            self.table_scene.table.set_collision_group_bit(group=2, bit_idx=MOUNT_COLLISION_BIT, bit=1)
            for name in MOUNT_LINKS:
                self.agent.robot.links_map[name].set_collision_group_bit(group=2, bit_idx=MOUNT_COLLISION_BIT, bit=1)
        self.phone = self._build_phone()
        builder = self.scene.create_actor_builder()
        half = [c.battery_length_m / 2, c.battery_width_m / 2, c.battery_thickness_m / 2]
        mat = sapien.physx.PhysxMaterial(static_friction=c.battery_friction, dynamic_friction=c.battery_friction, restitution=0.0)
        builder.add_box_collision(half_size=half, material=mat, density=c.battery_density_kg_m3)
        builder.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(base_color=[0.95, 0.88, 0.04, 1]))
        builder.initial_pose = sapien.Pose(p=[0, 0, 0.3])
        self.battery = builder.build("battery")
        self._slot_xy = torch.zeros(self.num_envs, 2, device=self.device)

    def _build_phone(self):
        """The phone from boxes (the slot is non-convex): a floor slab under the whole top face and four rim boxes
        around the slot's opening, as tall as the slot is deep. Its origin is the slot's centre on the table."""
        c = self.cfg
        sx, sy = self.slot_half_m
        px, py = c.phone_half_x_m, c.phone_half_y_m
        d, h = c.slot_depth_m, c.phone_height_m
        builder = self.scene.create_actor_builder()
        vis = sapien.render.RenderMaterial(base_color=[0.12, 0.38, 0.75, 1.0], roughness=0.6)
        phys = sapien.physx.PhysxMaterial(static_friction=c.phone_friction, dynamic_friction=c.phone_friction, restitution=0.0)
        floor_h = h - d
        j = c.jig_height_m  # the jig: a block of the phone's footprint under it (none at 0)
        boxes = [((0.0, 0.0, j + floor_h / 2), (px, py, floor_h / 2))]
        if j > 0:
            boxes.append(((0.0, 0.0, j / 2), (px, py, j / 2)))
        zc = j + floor_h + d / 2
        # the two end rims span the full width; the side rims fill between them
        boxes += [(((sx + px) / 2, 0.0, zc), ((px - sx) / 2, py, d / 2)), ((-(sx + px) / 2, 0.0, zc), ((px - sx) / 2, py, d / 2))]
        boxes += [((0.0, (sy + py) / 2, zc), (sx, (py - sy) / 2, d / 2)), ((0.0, -(sy + py) / 2, zc), (sx, (py - sy) / 2, d / 2))]
        for p, half in boxes:
            builder.add_box_collision(sapien.Pose(p=list(p)), list(half), material=phys)
            builder.add_box_visual(sapien.Pose(p=list(p)), list(half), material=vis)
        builder.initial_pose = sapien.Pose(p=[0, 0, 0])
        return builder.build_kinematic(name="phone")

    # ------------------------------------------------------------------------------------------ #
    def _initialize_layout(self, env_idx, layout_rng, options):
        c = self.cfg
        xy = self._layout_offsets(layout_rng, c.phone_xy_range_m)
        self.table_scene.initialize(env_idx)
        self._place_upright_at_xy(self.phone, xy)
        self._slot_xy[env_idx] = xy.to(self.device)

    def _initialize_robot(self, env_idx, options):
        c = self.cfg
        b = len(env_idx)
        u = self._episode_uniform(env_idx)
        tilt = torch.deg2rad(u(*c.tilt_deg))
        along, across, height = u(*c.start_along_m), u(*c.start_across_m), u(*c.start_height_m)
        slot = self.reference_pos_true()[env_idx].cpu()
        top = slot[:, 2] + c.slot_depth_m
        cos, sin = torch.cos(tilt), torch.sin(tilt)
        e_len = torch.stack([-cos, torch.zeros(b), sin], -1)  # from the lower (+x) edge up along the battery
        normal = torch.stack([sin, torch.zeros(b), cos], -1)
        edge = torch.stack([slot[:, 0] + self.slot_half_m[0] - along, slot[:, 1] + across, top + height], -1)
        centre = edge + c.battery_length_m / 2 * e_len + c.battery_thickness_m / 2 * normal
        tcp = centre + (c.battery_length_m / 2 - c.grasp_from_end_m) * e_len
        # The hand pitches by `pitch` about y: joint 6 turns by -pitch about link 6, whose axis is parallel to y in the
        # rest posture; the base goes where that puts the TCP. Sides: pitch = +tilt (fingertips toward -normal). Face
        # pinch: joint 7 rolls the hand by 90 deg (closing along x), pitch = tilt - 90 deg (fingertips along the battery
        # toward its lower edge, closing along its normal); joint 7's axis runs through the TCP, so the roll moves nothing.
        face = c.grasp == "face_pinch"
        pitch = tilt - math.pi / 2 if face else tilt
        base = tcp - self.tcp_offset_at_pitch(pitch)
        finger = c.battery_thickness_m / 2 if face else c.battery_width_m / 2
        qpos = torch.tensor([*PANDA_REST_QPOS, finger, finger]).repeat(b, 1)
        qpos[:, 5] -= pitch
        if face:
            qpos[:, 6] += math.pi / 2
        self.agent.robot.set_qpos(qpos)
        # the previous episode's joint velocities would otherwise carry over and make outcomes depend on history
        self.agent.robot.set_qvel(torch.zeros(b, 9))
        self.agent.robot.set_pose(Pose.create_from_pq(base, torch.tensor([1.0, 0, 0, 0]).expand(b, 4)))
        half = tilt / 2  # the battery: pitched by +tilt about y, its local +x end lowered
        quat = torch.stack([torch.cos(half), torch.zeros(b), torch.sin(half), torch.zeros(b)], -1)
        self.battery.set_pose(Pose.create_from_pq(centre, quat))
        self.battery.set_linear_velocity(torch.zeros(b, 3))
        self.battery.set_angular_velocity(torch.zeros(b, 3))

    @staticmethod
    def tcp_offset_at_pitch(pitch: torch.Tensor) -> torch.Tensor:
        """The TCP's offset from the robot's base, ``(b, 3)`` metres, in the rest posture with joint 6 turned by
        ``-pitch`` (radians, ``(b,)``): the rest TCP offset rotated by ``pitch`` about y around link 6."""
        l6 = torch.tensor(PANDA_REST_LINK6_OFFSET)
        arm = torch.tensor(PANDA_REST_TCP_OFFSET) - l6
        cos, sin = torch.cos(pitch), torch.sin(pitch)
        return l6 + torch.stack([cos * arm[0] + sin * arm[2], torch.zeros_like(pitch), -sin * arm[0] + cos * arm[2]], -1)

    def _workspace_centre_at_base(self) -> tuple[float, float, float]:
        """The rest TCP, or under the face pinch its start posture at the middle of the tilt range (its TCP starts 14 cm
        further out and 15-22 cm higher): the IK workspace box and the impedance target's box are laid around it."""
        if self.cfg.grasp != "face_pinch":
            return super()._workspace_centre_at_base()
        mid = torch.tensor([math.radians(sum(self.cfg.tilt_deg) / 2) - math.pi / 2])
        return tuple(self.tcp_offset_at_pitch(mid)[0].tolist())

    # ------------------------------------------------------------------------------------------ #
    def reference_pos_true(self):
        z = torch.full((self.num_envs, 1), self.cfg.jig_height_m + self.cfg.phone_height_m - self.cfg.slot_depth_m, device=self.device)
        return torch.cat([self._slot_xy, z], dim=-1)

    def nominal_reference_pos(self):
        return torch.tensor([0.0, 0.0, self.cfg.jig_height_m + self.cfg.phone_height_m - self.cfg.slot_depth_m], device=self.device)

    def _reference_fixture_poses_task(self):
        c = self.cfg
        x_opt = self.slot_half_m[0] + c.stop_thickness_m / 2
        out = {}
        for name, dx in (("optimal", 0.0), ("suboptimal", 0.01), ("blocking", -0.015)):
            p = torch.zeros(self.num_envs, 3, device=self.device)
            p[:, 0] = x_opt + dx
            out[name] = p
        return out

    def _fixture_feasible_world(self, pos, quat):
        c = self.cfg
        yaw = quat_to_yaw(quat)
        n = pos.shape[0]
        slot = self.reference_pos_true()[:n]
        on_top = footprint_inside_rect(
            self.fixture_spec, pos[:, :2], yaw, slot[:, :2], torch.tensor([[c.phone_half_x_m, c.phone_half_y_m]], device=self.device).expand(n, 2)
        )
        # clear of the battery where it starts: its world-axis bounding box (it is pitched, the check takes yaw boxes)
        corners = self._battery_corners()[:n]
        lo, hi = corners.amin(1), corners.amax(1)
        half_fx = torch.tensor(self.fixture_spec.geometry.half_size_m, device=self.device)
        clear = ~boxes_overlap_sat(pos, yaw, half_fx, (lo + hi) / 2, torch.zeros(n, device=self.device), (hi - lo) / 2)
        return on_top & clear

    # ------------------------------------------------------------------------------------------ #
    def _battery_local(self, points: torch.Tensor) -> torch.Tensor:
        """Battery-frame points ``(p, 3)`` -> world ``(n, p, 3)``."""
        p = self.battery.pose
        local = points[None].expand(self.num_envs, -1, 3)
        q = p.q[:, None, :].expand(-1, local.shape[1], 4)
        return p.p[:, None, :] + quaternion_apply(q.reshape(-1, 4), local.reshape(-1, 3)).view(self.num_envs, -1, 3)

    def _battery_corners(self) -> torch.Tensor:
        c = self.cfg
        s = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=torch.float32, device=self.device)
        return self._battery_local(s * torch.tensor([c.battery_length_m, c.battery_width_m, c.battery_thickness_m], device=self.device) / 2)

    @property
    def battery_edge_pos(self) -> torch.Tensor:
        """World position of the middle of the battery's lower short edge (its local +x end's bottom edge, toward +x),
        ``(n, 3)``."""
        c = self.cfg
        return self._battery_local(torch.tensor([[c.battery_length_m / 2, 0.0, -c.battery_thickness_m / 2]], device=self.device))[:, 0]

    def battery_tilt(self) -> torch.Tensor:
        """Angle between the battery's face and the horizontal, radians ``(n,)`` (either face up)."""
        return face_tilt(self.battery.pose.q, either_face=True)

    def held_object_points(self):
        """The battery's eight corners and the middles of its two short bottom edges."""
        c = self.cfg
        ends = torch.tensor([[-c.battery_length_m / 2, 0.0, -c.battery_thickness_m / 2], [c.battery_length_m / 2, 0.0, -c.battery_thickness_m / 2]],
                            device=self.device)
        return torch.cat([self._battery_corners(), self._battery_local(ends)], 1)

    def _evaluate_task(self):
        c = self.cfg
        slot = self._ref_origin
        tilt = self.battery_tilt()
        bottom = self._battery_corners()[..., 2].amin(1)
        offset = torch.linalg.norm(self.battery.pose.p[:, :2] - slot[:, :2], dim=-1)
        released = ~self.agent.is_grasping(self.battery)
        success = (tilt <= math.radians(c.success_tilt_deg)) & ((bottom - slot[:, 2]).abs() <= c.success_height_m) \
            & (offset <= c.success_lateral_m) & released
        # where the lower edge lies in a battery centred in the slot
        goal = slot + torch.tensor([c.battery_length_m / 2, 0.0, 0.0], device=self.device)
        dist = torch.linalg.norm(self.battery_edge_pos - goal, dim=-1)
        return dict(
            success=success,
            battery_tilt_deg=torch.rad2deg(tilt),
            battery_slot_offset=offset,
            battery_bottom_height=bottom - slot[:, 2],
            battery_released=released,
            battery_edge_distance=dist,
            reference_distance=dist,
        )

    def _sparse_shaping(self, info: dict) -> torch.Tensor:
        """The paper's 0.1·exp(-dist) + ζ: dist is the lower edge's distance to where it lies in a seated battery, in
        centimetres (the public code's exp(-100 d), d in metres); ζ = 0.1·(1 - tilt / 90°), 0 upright to 0.1 flat."""
        return 0.1 * torch.exp(-100.0 * info["battery_edge_distance"]) + 0.1 * (1.0 - info["battery_tilt_deg"] / 90.0).clamp(min=0.0)

    def _task_obs_extra(self, info):
        est = self._ref_estimate
        ident = torch.tensor([1.0, 0.0, 0.0, 0.0], device=self.device).expand(self.num_envs, 4)
        return dict(battery_pose=self.battery.pose.raw_pose, battery_edge_pos=self.battery_edge_pos,
                    slot_pose_estimate=torch.cat([est, ident], -1))

    def _task_privileged_extra(self, info):
        ident = torch.tensor([1.0, 0.0, 0.0, 0.0], device=self.device).expand(self.num_envs, 4)
        return dict(slot_pose_true=torch.cat([self._ref_origin, ident], -1))

    def _context_hidden_actors(self):
        return [self.battery]

    # ------------------------------------------------------------------------------------------ #
    # The action is (dx, dz, dpitch, gripper): the base's translation hooks assume (dx, dy, dz)
    # ------------------------------------------------------------------------------------------ #
    def _clamp_to_workspace(self, action: torch.Tensor) -> torch.Tensor:
        """Shorten the x and z translation so that the TCP target stays inside ``tcp_workspace()``. Under the impedance
        mode the controller clamps its accumulated target to the same box itself (``impedance_target_box``)."""
        if self.control_mode in IMPEDANCE_MODES:
            return action
        low, high = self.tcp_workspace()
        tcp = self.agent.tcp.pose.p
        out = action.clone()
        for k, axis in ((0, 0), (1, 2)):
            target = torch.clamp(tcp[:, axis] + action[:, k] * EE_DELTA_POS_LIMIT_M, low[:, axis], high[:, axis])
            out[:, k] = (target - tcp[:, axis]) / EE_DELTA_POS_LIMIT_M
        return out

    def _command_translation_m(self, action: torch.Tensor) -> torch.Tensor:
        """The hand's commanded translation: along the slot (x) and vertical (z); none across it."""
        a = action * EE_DELTA_POS_LIMIT_M
        return torch.stack([a[:, 0], torch.zeros_like(a[:, 0]), a[:, 1]], dim=-1)

    def _apply_command_displacement(self, action: torch.Tensor, displacement_m: torch.Tensor) -> torch.Tensor:
        """The potential field's world displacement, in the hand's plane (its y part cannot be commanded)."""
        out = action.clone()
        out[:, 0] = out[:, 0] + displacement_m[:, 0] / EE_DELTA_POS_LIMIT_M
        out[:, 1] = out[:, 1] + displacement_m[:, 2] / EE_DELTA_POS_LIMIT_M
        return out

    # ------------------------------------------------------------------------------------------ #
    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        """Bring the lower edge to where it lies in a seated battery, lay the battery flat there, let go; 5 on
        success. (The policy never sees the truth; the reward may, as the paper's does.)"""
        reach = 1 - torch.tanh(50 * info["battery_edge_distance"])
        flat = (1.0 - info["battery_tilt_deg"] / 45.0).clamp(0.0, 1.0) * reach
        let_go = (info["battery_tilt_deg"] <= 15.0) & (info["battery_edge_distance"] <= 0.005) & info["battery_released"]
        reward = reach + 2 * flat + let_go.float()
        return torch.where(info["success"], torch.full_like(reward, 5.0), reward)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs=obs, action=action, info=info) / 5.0

