"""FixtureWrench-v1: turn a bolt 30 degrees with a grasped open-end wrench, with a support block as the fixture.

Whether the support funnels, and the designs tried, is docs/tasks/wrench.md with its result files. A single CPU env
rebuilds its scene at every reset (``reconfiguration_freq=1``, as ManiSkill's PegInsertionSide-v1 does) because
without a rebuild a seed's rollout depends on the episodes the env ran before (docs/tasks/wrench.md,
"Determinism"); GPU envs (``num_envs > 1``) keep ManiSkill's default of no rebuild.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Literal, Optional

import numpy as np
import sapien
import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_apply
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose

from fixture_bench.scene.agents import PANDA_REST_QPOS, PANDA_REST_TCP_OFFSET
from fixture_bench.scene.fixtures import BoxGeometry, FixtureSpec, TranslationXYZ, boxes_overlap_sat, quat_to_yaw
from fixture_bench.scene.meshes import (CoacdParams, HexPrismGeometry, OpenJawGeometry, convex_decomposition, convex_mesh_file)
from fixture_bench.tasks.base import (ContextCameraConfig, FixtureTaskEnv, UncertaintyConfig, _as_config, check_grip_force_limit,
                                      check_impedance_target_floor, face_tilt)
from fixture_bench.tasks.checks import check_fields, check_nonnegative, check_positive

WRENCH_STARTS = ("engaged", "off_head")
"""The starts ``WrenchConfig.start`` allows."""
SUCCESS_ANGLE_DEG = 30.0
"""The paper's success: the bolt turned this far in the tightening direction."""
BOLT_SWING_STIFFNESS_NM_PER_RAD = 1e5
BOLT_SWING_DAMPING_NMS = 10.0
"""The drive that holds the bolt's head upright on its stud (the joint's zero cone limit does not)."""
BOLT_MAX_ANGULAR_VELOCITY = 1e4
"""PhysX's angular-velocity clamp of the head (its default of 100 capped the joint-held head at 0.48 rad/s)."""
BOLT_RUNNING_DAMPING_NMS = 1e4
"""The twist drive's damping under ``WrenchConfig.bolt_running_torque_nm``, N·m·s/rad: any turn faster than T / this
(1e-4 rad/s at 1 N·m) saturates the drive at its force limit T, so below T the head creeps at most T / this."""
BOLT_M8_PREVAILING_TORQUE_NM = 0.85
"""ISO 2320:2015's least first-removal prevailing torque of an M8 prevailing-torque nut, N·m (the smallest running
torque a conforming M8 lock nut shows; source and caveat in docs/tasks/wrench.md, "A nut that runs down its thread")."""


def turning_rate(final_angles_deg, target_deg: float = SUCCESS_ANGLE_DEG) -> float:
    """The paper's wrench metric over evaluation episodes: the mean of ``clip(angle / target, 0, 1)``, where
    ``angle`` is the bolt's angle at each episode's end (degrees, tightening positive; an episode that ended on
    success counts 1). A bolt turned back (loosened) counts 0, not negative: it made no progress.

    ``final_angles_deg``: a sequence or array of per-episode end angles. Raises ``ValueError`` on an empty or
    non-finite input."""
    a = np.asarray(final_angles_deg, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise ValueError("turning_rate needs at least one episode's final angle, got none")
    if not np.isfinite(a).all():
        raise ValueError(f"turning_rate got non-finite angles: {a[~np.isfinite(a)].tolist()}")
    check_positive("target_deg", target_deg, unit="degrees")
    return float(np.clip(a / target_deg, 0.0, 1.0).mean())


def check_running_torque(cfg) -> None:
    """``WrenchConfig.bolt_running_torque_nm``: None, or a positive finite N·m; not beside a changed viscous drive,
    which it replaces (a changed ``bolt_damping_nms`` or ``bolt_torque_limit_nm`` would be silently unused)."""
    t = cfg.bolt_running_torque_nm
    if t is None:
        return
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
        raise ValueError(f"WrenchConfig.bolt_running_torque_nm must be None (the viscous drive) or a positive finite torque "
                         f"in N·m, e.g. BOLT_M8_PREVAILING_TORQUE_NM = {BOLT_M8_PREVAILING_TORQUE_NM}; got {t!r}")
    defaults = {f.name: f.default for f in fields(cfg)}
    for name in ("bolt_damping_nms", "bolt_torque_limit_nm"):
        if getattr(cfg, name) != defaults[name]:
            raise ValueError(f"WrenchConfig.bolt_running_torque_nm={t} replaces the viscous drive, so {name}="
                             f"{getattr(cfg, name)!r} would be unused: leave {name} at its default ({defaults[name]}) "
                             "or set bolt_running_torque_nm=None")


@dataclass(frozen=True)
class WrenchConfig:
    """Geometry, bolt mechanics, randomization and simulation settings of FixtureWrench-v1 (metres, radians,
    newton-metres, seconds)."""

    # --- the bolt
    head_across_flats_m: float = 0.013
    """Width of the hex head across its flats (an M8 bolt's 13 mm)."""
    head_height_m: float = 0.0053
    """Height of the hex head (an M8 bolt's 5.3 mm), hardly taller than the wrench is thick: a jaw about 5 mm off
    the head's mid-plane has left the flats. (The 0.25 of 40 unsupported turns measured with it first came from the
    jaw passing through the head, a PhysX contact bug since fixed: with contacts that hold the level unsupported turn
    succeeds in 40 of 40, module docstring.)"""
    head_mid_height_m: float = 0.045
    """Nominal height of the head's mid-plane above the table (the task frame's origin)."""
    stud_radius_m: float = 0.004
    """Radius of the stud the head sits on: narrower than the jaw's slot, so a jaw that drops off the head
    falls past it and transmits nothing."""
    bolt_damping_nms: float = 2.0
    """Turning resistance of the bolt, N·m per rad/s: a torque T (below ``bolt_torque_limit_nm``) turns it at
    T / this rad/s, and it stops when the torque stops (a drive with no stiffness; the head's own inertia is
    negligible). Measured (tests/test_wrench.py): 0.95 of T / damping (PhysX's implicit damping at 100 Hz)."""
    bolt_inertia_kgm2: float = 1e-4
    """Moment of inertia of the head, kg·m² (a steel head's own is ~3e-7; see ``_build_bolt``): it reaches the rate
    law within inertia / damping (5e-5 s)."""
    bolt_mass_kg: float = 0.05
    """Mass of the head, kg (its joint holds it in place; the mass only conditions the solver)."""
    bolt_torque_limit_nm: float = 5.0
    """The drive's force limit as the task passes it to PhysX, which reads a D6 drive's limit as an impulse per
    physics step: the resistance's cap is this × ``sim_freq`` (500 N·m at 100 Hz), not this many N·m
    (tests/test_wrench_running_torque.py measures the reading: a limit of T / sim_freq holds the head against 0.94 T and
    lets 1.06 T turn it). Either way far above what the turn needs, so the rate
    law holds over the whole task; kept as shipped (FixtureWrench-v1's physics)."""
    bolt_friction: float = 0.4
    """Static and dynamic friction coefficient of the bolt's head and stud."""
    bolt_running_torque_nm: Optional[float] = None
    """Opt-in: a nut that runs down its thread. None (default, the task as it shipped): the viscous drive of
    ``bolt_damping_nms`` / ``bolt_torque_limit_nm``. A value T, N·m (positive, finite): a constant (Coulomb) resisting
    torque instead: the head does not turn under less than T and resists with T whatever its speed (the twist drive
    with velocity target 0, damping ``BOLT_RUNNING_DAMPING_NMS`` and a limit of T for each physics step).
    ``BOLT_M8_PREVAILING_TORQUE_NM`` (0.85) is ISO 2320's least prevailing torque of an M8 nut (docs/tasks/wrench.md,
    "A nut that runs down its thread").
    Refused beside a changed ``bolt_damping_nms`` or ``bolt_torque_limit_nm``, which it replaces."""
    # --- the wrench
    jaw_clearance_m: float = 0.0001
    """Gap between each jaw face and the flat it grips."""
    jaw_arm_width_m: float = 0.006
    """Width of each jaw arm."""
    jaw_back_thickness_m: float = 0.006
    """Material behind the slot's bottom."""
    jaw_front_m: float = 0.016
    """How far the jaw's mouth reaches past the head's centre (its arms reach 8.5 mm past the head's corners: the
    support holds them there)."""
    wrench_thickness_m: float = 0.005
    """Thickness of the wrench (jaw and handle), vertical."""
    handle_length_m: float = 0.16
    """Length of the handle from the jaw's back."""
    handle_width_m: float = 0.012
    """Width of the handle (what the fingers squeeze)."""
    wrench_density_kg_m3: float = 7850.0
    """Density of the wrench (steel)."""
    wrench_friction: float = 0.6
    """Static and dynamic friction coefficient of the wrench."""
    grasp_distance_m: float = 0.13
    """Nominal distance from the bolt's axis to the grasp point (the TCP) along the handle."""
    coacd_threshold: float = 0.05
    """coacd's concavity threshold for the jaw (0.05 gives the U's three boxes)."""
    mesh_cache_dir: Optional[str] = None
    """Folder of the mesh cache (None: ``$FIXTURE_BENCH_CACHE`` or ``~/.cache/fixture_bench``)."""
    # --- the support (the fixture)
    support_half_size_m: tuple[float, float, float] = (0.02, 0.02, 0.02)
    """Half extents of the support block along x, y, z."""
    # --- randomization
    bolt_xy_range_m: float = 0.04
    """The bolt's axis is uniform in ±this around its nominal position, per horizontal axis (the paper's code)."""
    bolt_height_range_m: float = 0.01
    """The head's height is uniform in ±this around ``head_mid_height_m`` (bolts stand out of the work by
    different amounts), so the support's height must follow the bolt."""
    grasp_offset_m: float = 0.005
    """The grasp point is uniform in ±this along the handle around ``grasp_distance_m``."""
    engage_depth_m: float = 0.0004
    """The jaw sits uniform in [0, this] back from seated along the slot (toward its mouth)."""
    engage_lift_m: float = 0.001
    """The jaw's mid-plane sits uniform in [0, this] above the head's mid-plane."""
    start: Literal["engaged", "off_head"] = "engaged"
    """Where an episode starts, one of ``WRENCH_STARTS``: ``"engaged"`` (the task as it shipped: the jaw on the head,
    ``engage_depth_m`` / ``engage_lift_m``) or ``"off_head"`` (engage-then-turn: the jaw off the head, its mouth facing
    it, placed from the bolt estimate; the ``off_head_*`` fields; docs/tasks/wrench.md, "Engagement under
    uncertainty"). ``"off_head"`` also moves the ``optimal`` support to the approach side, a guide."""
    off_head_distance_min_m: float = 0.025
    """``off_head``: the jaw's centre starts uniform in [this, ``off_head_distance_max_m``] metres short of the
    estimate along x (the handle's axis), at the estimate's y."""
    off_head_distance_max_m: float = 0.035
    """``off_head``: the upper end of that distance, metres."""
    off_head_lift_m: float = 0.01
    """``off_head``: the jaw's mid-plane starts this many metres above the highest head mid-plane the layout makes
    (``head_mid_height_m + bolt_height_range_m``), the same height every episode."""
    # --- reward and episode
    eta_per_rad: float = 100.0
    """The sparse reward's 'otherwise' term: this times the bolt's tightening turn in the step, in radians (the
    paper's public code: radians x 100)."""
    # --- simulation
    sim_freq: int = 100
    """Physics steps per second."""
    control_freq: int = 20
    """Control steps per second."""
    solver_position_iterations: int = 50
    """PhysX position iterations (50 keeps the fingers from sinking into the handle)."""
    tcp_workspace_low_m: tuple[float, float, float] = (-0.10, -0.10, -0.08)
    """Lower corner of the box the commanded TCP target is clamped to, relative to the TCP's rest position over
    the robot's base (it spans the handle's 30-degree arc with room to spare)."""
    tcp_workspace_high_m: tuple[float, float, float] = (0.10, 0.14, 0.12)
    """Upper corner of that box."""
    impedance_target_floor: str = "workspace"
    """Floor (z) of the impedance modes' target box, one of ``IMPEDANCE_TARGET_FLOORS`` (``fixture_bench.tasks.base``;
    default ``"workspace"``, the task as it shipped). The IK modes refuse anything but ``"workspace"``."""
    grip_force_limit_n: Optional[float] = None
    """Force limit of each finger's drive, newtons; None (default, the task as it shipped): the robot's 200 N.
    ``FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N`` (70) is the Franka Hand's continuous grasp force, as the peg's field of
    the same name (``PegInsertionConfig.grip_force_limit_n``). Applies under every control mode."""

    def __post_init__(self):
        check_impedance_target_floor(self.impedance_target_floor, "WrenchConfig.impedance_target_floor")
        check_grip_force_limit(self.grip_force_limit_n, "WrenchConfig.grip_force_limit_n")
        check_running_torque(self)
        check_fields(self, "WrenchConfig", (
            "head_across_flats_m", "head_height_m", "head_mid_height_m", "stud_radius_m", "bolt_damping_nms", "bolt_inertia_kgm2",
            "bolt_mass_kg", "bolt_torque_limit_nm", "jaw_clearance_m", "jaw_arm_width_m", "jaw_back_thickness_m", "jaw_front_m",
            "wrench_thickness_m", "handle_length_m", "handle_width_m", "wrench_density_kg_m3", "grasp_distance_m", "eta_per_rad",
            "off_head_distance_min_m", "off_head_distance_max_m", "off_head_lift_m"))
        if self.start not in WRENCH_STARTS:
            raise ValueError(f"WrenchConfig.start must be one of {WRENCH_STARTS}, got {self.start!r}")
        if self.off_head_distance_max_m < self.off_head_distance_min_m:
            raise ValueError(f"WrenchConfig.off_head_distance_max_m={self.off_head_distance_max_m} must be >= "
                             f"off_head_distance_min_m={self.off_head_distance_min_m}")
        if not self.off_head_lift_m > (self.head_height_m + self.wrench_thickness_m) / 2:
            # a lower start would put the jaw into the tallest head
            raise ValueError(f"WrenchConfig.off_head_lift_m={self.off_head_lift_m} must exceed half the head's height plus half "
                             f"the wrench's thickness ({(self.head_height_m + self.wrench_thickness_m) / 2} m)")
        check_fields(self, "WrenchConfig", ("bolt_xy_range_m", "bolt_height_range_m", "grasp_offset_m", "engage_depth_m",
                                            "engage_lift_m", "bolt_friction", "wrench_friction"), check_nonnegative)
        if self.stud_radius_m >= self.head_across_flats_m / 2:
            raise ValueError(f"WrenchConfig.stud_radius_m={self.stud_radius_m} must be below half the head's across-flats width "
                             f"({self.head_across_flats_m / 2})")
        if not self.grasp_distance_m + self.grasp_offset_m < self.handle_length_m:
            raise ValueError(f"WrenchConfig.grasp_distance_m + grasp_offset_m must lie on the handle (< {self.handle_length_m} m)")


@register_env("FixtureWrench-v1", max_episode_steps=50)
class FixtureWrenchEnv(FixtureTaskEnv):
    """
    **Task Description:**
    A Panda holds an open-end wrench by its handle, the jaw already engaged on the hex head of a bolt, and
    must tighten the bolt by 30 degrees (the paper's wrench manipulation). The action is a 6-D end-effector
    delta pose (dx, dy, dz, droll, dpitch, dyaw) in the robot-base frame (±1 = ±2 cm / ±0.1 rad,
    ManiSkill's pd_ee_delta_pose), the gripper held closed. Turning the bolt takes a sustained torque (it
    turns at T / ``bolt_damping_nms`` rad/s and stops when the torque stops). The head (5.3 mm, an M8's) is hardly
    taller than the wrench is thick (5 mm): a jaw that rises or sinks by about 5 mm while turning leaves the flats. The policy
    never sees the true bolt position: its state holds a per-episode noisy estimate (σ 1 cm along the camera's
    viewing direction +x, 1 mm across and vertically), its hand's pose and the bolt's angle; the wrench's true pose
    (which, engaged, would give the bolt away) is only in ``state_dict`` observations and info.

    Episode length 50 control steps (2.5 s): the public code's 20 steps of ±0.05 rad need ~11 steps of pure
    rotation for 30 degrees; ManiSkill's delta-pose controller covers only part of each commanded delta per
    step and the bolt's resistance slows the hand, so a deliberate turn takes 25-35 steps.

    **Randomizations:**
    - the bolt's axis: uniform in ±4 cm around (0, 0) in x and y; the head's height ±1 cm
    - the grasp: ±5 mm along the handle; the robot base moves with it, the arm in its rest posture
    - the engagement: the jaw 0-0.4 mm back from seated along its slot and 0-1 mm above the head's mid-plane
    - the bolt estimate's error (see above), per episode

    **Success Conditions:**
    - the bolt turned at least 30 degrees in the tightening direction (clockwise seen from above)

    Per-step info besides ``success``: ``bolt_angle_deg`` (turned so far, tightening positive),
    ``wrench_head_bolt_distance`` (the jaw's centre from the head's, m), ``jaw_height_offset`` (the jaw's mid-plane
    above the head's, m) and ``wrench_tilt_deg`` (the wrench's faces from level).

    The paper's **turning rate**: :func:`turning_rate`, the mean over episodes of ``clip(angle at the end / 30°,
    0, 1)``.

    **Fixture:**
    A support block (4 x 4 x 4 cm) under the wrench; pose (x, y, z): its top face's centre in the task frame
    (origin at the bolt's axis at the head's mid-height). ``optimal``: under the jaw end of the wrench, beside
    the head, its top at the jaw's (seated) underside, its top face covering the path of the part it holds up
    through the 30-degree turn; ``suboptimal``: 1 cm lower; ``blocking``: beside the handle on the side it
    swings toward, its top above the handle: the handle hits it after a few degrees and the bolt cannot reach
    30. A support that would overlap the wrench, the bolt or the fingers at reset is infeasible.
    """

    reference_name = "bolt"
    config_class = WrenchConfig
    _TASK_STATE = FixtureTaskEnv._TASK_STATE + ("_bolt_pos", "_prev_angle")
    approach_dir_xy = (1.0, 0.0)
    context_camera = ContextCameraConfig(center_xy_m=(-0.04, 0.0), height_m=0.6, coverage_x_m=0.2)
    default_control_mode = "pd_ee_delta_pose_held"
    # Opt-in: Cartesian impedance control of the same 6-D action (docs/impedance.md); the default stays the IK mode
    supported_control_modes = ("pd_ee_delta_pose_held", "pd_ee_impedance_pose_held")
    contact_offset_m = 0.002
    camera_look_at = ((0.10, -0.30, 0.30), (-0.04, 0.0, 0.04))
    render_camera_look_at = ((0.25, -0.30, 0.30), (-0.04, 0.0, 0.04))
    # With PhysX's persistent contact manifold the turning jaw passed through the hex head (the wrench turned 37
    # degrees, the head 0, the jaw centred on it: 10 of 40 probe episodes with the support); without it all 10
    # of those seeds turn the bolt (measured 2026-12-15).
    persistent_contact_manifold = False
    default_uncertainty = UncertaintyConfig(motor_noise=0.1)
    """The camera's estimate noise of the peg task, plus motor noise: σ 2 mm per translation component per step (0.1 of
    the ±2 cm action range)."""

    def __init__(self, *args, task_config: Optional[WrenchConfig | dict] = None, reconfiguration_freq: Optional[int] = None, **kwargs):
        # One CPU env rebuilds its scene at every reset (as ManiSkill's PegInsertionSide-v1 does): without the
        # rebuild the first episode after a build differs from later ones with the same seed (module docstring).
        if reconfiguration_freq is None:
            reconfiguration_freq = 1 if kwargs.get("num_envs", 1) == 1 else 0
        kwargs["reconfiguration_freq"] = reconfiguration_freq
        self.cfg = _as_config(task_config, self.config_class, "task_config")
        c = self.cfg
        self.head_geometry = HexPrismGeometry(c.head_across_flats_m, c.head_height_m)
        self.jaw_geometry = OpenJawGeometry(
            slot_width_m=c.head_across_flats_m + 2 * c.jaw_clearance_m,
            slot_back_m=self.head_geometry.circumradius_m + c.jaw_clearance_m,
            slot_front_m=c.jaw_front_m,
            arm_width_m=c.jaw_arm_width_m,
            back_thickness_m=c.jaw_back_thickness_m,
            thickness_m=c.wrench_thickness_m,
        )
        self.fixture_spec = self.make_fixture_spec(c)
        super().__init__(*args, **kwargs)

    @classmethod
    def make_fixture_spec(cls, cfg: WrenchConfig) -> FixtureSpec:
        """The support block: (x, y, z) of its top-face centre in the task frame (origin on the bolt's axis at the
        head's mid-height)."""
        hs = cfg.support_half_size_m
        return FixtureSpec(
            geometry=BoxGeometry(tuple(hs)),
            parameterization=TranslationXYZ(center_below_m=hs[2]),
            task_low=(-0.12, -0.08, -0.04),
            task_high=(0.06, 0.08, 0.03),
            table_margin_m=(cfg.bolt_xy_range_m, cfg.bolt_xy_range_m, cfg.bolt_height_range_m),
        )

    # ------------------------------------------------------------------------------------------ #
    def _load_task_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self)
        self.table_scene.build()
        self._build_bolt()
        self.wrench = self._build_wrench()
        n = self.num_envs
        self._bolt_pos = torch.zeros(n, 3, device=self.device)
        self._prev_angle = torch.zeros(n, device=self.device)
        self._start_grasp = torch.zeros(n, device=self.device)
        self._start_distance = torch.zeros(n, device=self.device)

    def _build_bolt(self):
        """The stud (kinematic: placed per episode) and the head (dynamic), held by a D6 joint that leaves only the
        turn about the bolt's axis free, with a damping drive on it. Not an articulation: a PhysX articulation keeps
        hidden state across resets (a seed's rollout changed with the episodes run before it; measured), while a
        rigid body's state is all in its pose and velocity, which ``get_state_dict`` holds."""
        c = self.cfg
        head_file = str(convex_mesh_file(self.head_geometry, c.mesh_cache_dir))
        mat = sapien.physx.PhysxMaterial(static_friction=c.bolt_friction, dynamic_friction=c.bolt_friction, restitution=0.0)
        steel = sapien.render.RenderMaterial(base_color=[0.55, 0.57, 0.6, 1.0], metallic=0.8, roughness=0.4)
        # The stud reaches from the head down into the table (the head's height is randomized); its frame is the
        # head's centre. A cylinder's axis is its local x: turned to z.
        stud_len = c.head_mid_height_m + c.bolt_height_range_m + 0.02
        stud_pose = sapien.Pose(p=[0, 0, -c.head_height_m / 2 - stud_len / 2], q=[0.7071068, 0, 0.7071068, 0])
        b = self.scene.create_actor_builder()
        b.add_cylinder_collision(stud_pose, radius=c.stud_radius_m, half_length=stud_len / 2, material=mat)
        b.add_cylinder_visual(stud_pose, radius=c.stud_radius_m, half_length=stud_len / 2, material=steel)
        b.initial_pose = sapien.Pose(p=[0, 0, c.head_mid_height_m])
        self.stud = b.build_kinematic("bolt_stud")
        b = self.scene.create_actor_builder()
        b.add_convex_collision_from_file(head_file, material=mat)
        b.add_visual_from_file(head_file, material=steel)
        # The head's own inertia (~3e-7 kg m^2) is so small against the jaw's contact forces that PhysX jitters it
        # (measured: the bolt lagged the wrench by 13 degrees); a flywheel-like inertia settles it.
        inertia = c.bolt_inertia_kgm2
        b.set_mass_and_inertia(c.bolt_mass_kg, sapien.Pose(), [inertia, inertia, inertia])
        b.initial_pose = sapien.Pose(p=[0, 0, c.head_mid_height_m])
        self.head = b.build("bolt_head")
        for body in self.head._bodies:
            # At PhysX's default (100) the head, held by its joint, turned no faster than 0.48 rad/s whatever the torque
            # (measured at 1, 3 and 4 N·m); the rate law T / damping holds with this one
            body.set_max_angular_velocity(BOLT_MAX_ANGULAR_VELOCITY)
        for actor, want in ((self.stud, 1), (self.head, 1)):
            for body in actor._bodies:
                got = len(body.get_collision_shapes())
                if got != want:
                    raise RuntimeError(f"{actor.name} built with {got} collision shapes, expected {want} (a mesh that failed to cook?)")
        # A D6 joint's twist is about the joint frame's x axis: x -> world -z, so that a positive twist is a clockwise
        # turn seen from above (tightening a right-hand thread). SAPIEN's drive leaves the translations free (not
        # PhysX's locked default): without the zero limits below the head fell off the stud onto the table (measured).
        axis_down = sapien.Pose(q=[0.7071068, 0, 0.7071068, 0])
        self.bolt_drive = self.scene.create_drive(self.stud, axis_down, self.head, axis_down)
        for d in self.bolt_drive._objs:
            d.set_limit_x(0.0, 0.0)
            d.set_limit_y(0.0, 0.0)
            d.set_limit_z(0.0, 0.0)
            # A zero cone limit does not lock the swing (measured: the head tilted up to 125 degrees under the jaw);
            # a stiff swing drive does (< 0.01 degree).
            d.set_limit_cone(0.0, 0.0)
            d.set_drive_property_swing(BOLT_SWING_STIFFNESS_NM_PER_RAD, BOLT_SWING_DAMPING_NMS)
            d.set_limit_twist(-math.pi, math.pi)
            if c.bolt_running_torque_nm is None:
                # no stiffness: torque = -damping * twist velocity, up to the force limit (the turning law)
                d.set_drive_property_twist(0.0, c.bolt_damping_nms, c.bolt_torque_limit_nm, "force")
            else:
                # a nut running down its thread: a damping so large that any turn saturates the limit, so the drive
                # resists with the running torque whatever the speed and holds the head below it (Coulomb friction).
                # PhysX reads a D6 drive's limit as an impulse per physics step (a limit L held the free head against
                # torques up to L x sim_freq; docs/tasks/wrench.md, "A nut that runs down its thread"), hence T / sim_freq.
                d.set_drive_property_twist(0.0, BOLT_RUNNING_DAMPING_NMS, c.bolt_running_torque_nm / self.sim_freq, "force")
        return self.head

    def _build_wrench(self):
        c = self.cfg
        parts = convex_decomposition(self.jaw_geometry, CoacdParams(threshold=c.coacd_threshold), c.mesh_cache_dir)
        mat = sapien.physx.PhysxMaterial(static_friction=c.wrench_friction, dynamic_friction=c.wrench_friction, restitution=0.0)
        look = sapien.render.RenderMaterial(base_color=[0.2, 0.35, 0.75, 1.0], metallic=0.6, roughness=0.4)
        builder = self.scene.create_actor_builder()
        for f in parts.part_files:
            builder.add_convex_collision_from_file(str(f), material=mat, density=c.wrench_density_kg_m3)
        builder.add_visual_from_file(str(parts.visual_file), material=look)
        handle_pose = sapien.Pose(p=[self.jaw_geometry.back_x_m - c.handle_length_m / 2, 0, 0])
        half = [c.handle_length_m / 2, c.handle_width_m / 2, c.wrench_thickness_m / 2]
        builder.add_box_collision(handle_pose, half, material=mat, density=c.wrench_density_kg_m3)
        builder.add_box_visual(handle_pose, half, material=look)
        builder.initial_pose = sapien.Pose(p=[0, 0, 0.3])
        wrench = builder.build("wrench")
        want = len(parts.part_files) + 1
        for body in wrench._bodies:
            got = len(body.get_collision_shapes())
            if got != want:
                # the builder swallows a shape that failed to cook and builds without it
                raise RuntimeError(f"the wrench built with {got} collision shapes, expected {want} ({len(parts.part_files)} jaw parts "
                                   f"from {parts.part_files[0].parent} + the handle)")
        self.wrench_shape_count = want
        return wrench

    # ------------------------------------------------------------------------------------------ #
    def _initialize_layout(self, env_idx, layout_rng, options):
        c = self.cfg
        b = len(env_idx)
        xy = self._layout_offsets(layout_rng, c.bolt_xy_range_m)
        dz = self._layout_offsets(layout_rng, c.bolt_height_range_m, dims=1)
        self.table_scene.initialize(env_idx)
        pos = torch.cat([xy, c.head_mid_height_m + dz], -1).to(self.device)
        ident = Pose.create_from_pq(pos, torch.tensor([1.0, 0, 0, 0], device=self.device).expand(b, 4))
        self.stud.set_pose(ident)
        self.head.set_pose(ident)
        self.head.set_linear_velocity(torch.zeros(b, 3, device=self.device))
        self.head.set_angular_velocity(torch.zeros(b, 3, device=self.device))
        self._bolt_pos[env_idx] = pos
        self._prev_angle[env_idx] = 0.0

    def _initialize_robot(self, env_idx, options):
        c = self.cfg
        b = len(env_idx)
        dev = self.device
        episode_u = self._episode_uniform(env_idx)
        u = lambda lo, hi: episode_u(lo, hi).to(dev)  # noqa: E731
        grasp = c.grasp_distance_m + u(-c.grasp_offset_m, c.grasp_offset_m)
        bolt = self._bolt_pos[env_idx]
        if c.start == "off_head":
            # only the draws here: the wrench is placed once, from the estimate, which _sample_estimates draws next
            self._start_grasp[env_idx] = grasp
            self._start_distance[env_idx] = u(c.off_head_distance_min_m, c.off_head_distance_max_m)
            return
        depth, lift = u(0.0, c.engage_depth_m), u(0.0, c.engage_lift_m)
        # The wrench's frame is the jaw's: origin at the held nut's centre, handle along local -x. Its handle points
        # at the robot (-x); "depth" moves it toward the mouth (the nut nearer the mouth: the jaw back along -x).
        jaw = bolt + torch.stack([-depth, torch.zeros(b, device=dev), lift], -1)
        self._place_held_wrench(jaw, grasp)

    @property
    def _off_head_start_z(self) -> float:
        c = self.cfg
        return c.head_mid_height_m + c.bolt_height_range_m + c.off_head_lift_m

    def _place_held_wrench(self, jaw: torch.Tensor, grasp: torch.Tensor):
        """The arm in its rest posture holding the wrench level, handle along -x, its jaw's centre at ``jaw`` (b, 3) and
        the TCP ``grasp`` (b,) behind it along the handle; the robot's base moves with it."""
        c = self.cfg
        b = jaw.shape[0]
        dev = self.device
        tcp = jaw + torch.stack([-grasp, torch.zeros(b, device=dev), torch.zeros(b, device=dev)], -1)
        base = tcp - torch.tensor(PANDA_REST_TCP_OFFSET, device=dev)
        fingers = c.handle_width_m / 2
        qpos = torch.tensor([*PANDA_REST_QPOS, fingers, fingers], device=dev).expand(b, 9)
        self.agent.robot.set_qpos(qpos)
        self.agent.robot.set_qvel(torch.zeros(b, 9, device=dev))
        self.agent.robot.set_joint_drive_targets(qpos, joints=self.agent.robot.active_joints)
        ident = torch.tensor([1.0, 0, 0, 0], device=dev).expand(b, 4)
        self.agent.robot.set_pose(Pose.create_from_pq(base, ident))
        self.wrench.set_pose(Pose.create_from_pq(jaw, ident))
        self.wrench.set_linear_velocity(torch.zeros(b, 3, device=dev))
        self.wrench.set_angular_velocity(torch.zeros(b, 3, device=dev))

    def _sample_estimates(self, env_idx):
        super()._sample_estimates(env_idx)
        if self.cfg.start == "off_head":
            # the start comes from the estimate (as a robot that brought the wrench there from its camera's view), so it
            # carries no more about the true head than the estimate does; its height is the same every episode
            est = self._ref_estimate[env_idx]
            d = self._start_distance[env_idx]
            jaw = torch.stack([est[:, 0] - d, est[:, 1], torch.full_like(d, self._off_head_start_z)], -1)
            self._place_held_wrench(jaw, self._start_grasp[env_idx])


    # ------------------------------------------------------------------------------------------ #
    def reference_pos_true(self):
        return self._bolt_pos.clone()

    def nominal_reference_pos(self):
        return torch.tensor([0.0, 0.0, self.cfg.head_mid_height_m], device=self.device)

    def _reference_fixture_poses_task(self):
        c = self.cfg
        n = self.num_envs
        hx, hy, _ = c.support_half_size_m
        r_head = self.head_geometry.circumradius_m
        # Optimal: under the jaw's open end (its arms reach past the head, local +x), the near face 1.5 mm outside
        # the head's corner circle, shifted toward -y so that its top still holds the arms' tips after the 30-degree
        # clockwise turn; top at the seated jaw's underside. There the support and the hand hold the wrench at its two
        # ends: a hand pressing down pivots the wrench about the tips, which lowers the jaw only a little (a support
        # between the hand and the head would be a seesaw's fulcrum and lift the jaw).
        x_opt = r_head + 0.0015 + hx
        y_opt = -(hy - self.jaw_geometry.outer_half_width_m)
        z_opt = -c.wrench_thickness_m / 2
        # Blocking: beside the handle's middle on the +y side (where it swings), 5 mm clear of it, its top 1 cm above
        # the head's mid-plane (above the handle's top face).
        x_blk = self.jaw_geometry.back_x_m - 0.045
        y_blk = c.handle_width_m / 2 + 0.005 + hy
        z_blk = 0.01
        if c.start == "off_head":
            # A guide on the approach side (-x): its near face 1.5 mm outside the head's corner circle, centred on the
            # head, top at the seated jaw's underside. The jaw lowered onto it is at the head's height and slides along
            # it onto the head; its back still rests on it when seated (the back reaches 13.6 mm behind the head's axis).
            x_opt, y_opt = -(r_head + 0.0015 + hx), 0.0
        out = {}
        for name, p in (("optimal", (x_opt, y_opt, z_opt)), ("suboptimal", (x_opt, y_opt, z_opt - 0.01)), ("blocking", (x_blk, y_blk, z_blk))):
            out[name] = torch.tensor(p, device=self.device).expand(n, 3).clone()
        return out

    def _wrench_boxes(self) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Boxes (centre, yaw, half size) that cover the wrench's jaw and handle, from its current pose."""
        c = self.cfg
        p = self.wrench.pose
        yaw = quat_to_yaw(p.q)
        n = p.p.shape[0]
        g = self.jaw_geometry
        boxes = []
        for cx, half in (((g.back_x_m + g.slot_front_m) / 2, ((g.slot_front_m - g.back_x_m) / 2, g.outer_half_width_m, c.wrench_thickness_m / 2)),
                         (g.back_x_m - c.handle_length_m / 2, (c.handle_length_m / 2, c.handle_width_m / 2, c.wrench_thickness_m / 2))):
            local = torch.tensor([cx, 0.0, 0.0], device=self.device).expand(n, 3)
            centre = p.p + quaternion_apply(p.q, local)
            boxes.append((centre, yaw, torch.tensor(half, device=self.device)))
        return boxes

    def _fixture_feasible_world(self, pos, quat):
        c = self.cfg
        yaw = quat_to_yaw(quat)
        n = pos.shape[0]
        half = torch.tensor(self.fixture_spec.geometry.half_size_m, device=self.device)
        blockers = self._wrench_boxes()
        # the bolt: its head's corner circle and the stud below it, down to the table
        bolt = self._bolt_pos[:n]
        r = self.head_geometry.circumradius_m
        top = bolt[:, 2] + c.head_height_m / 2
        bolt_centre = torch.stack([bolt[:, 0], bolt[:, 1], top / 2], -1)
        bolt_half = torch.stack([torch.full_like(top, r), torch.full_like(top, r), top / 2], -1)
        blockers.append((bolt_centre, torch.zeros(n, device=self.device), bolt_half))
        # the fingers around the TCP (their pads reach ~1 cm below it, the hand far above)
        tcp = self.agent.tcp.pose.p[:n]
        fingers_centre = tcp + torch.tensor([0.0, 0.0, 0.04], device=self.device)
        blockers.append((fingers_centre, quat_to_yaw(self.agent.tcp.pose.q[:n]), torch.tensor([0.015, 0.05, 0.05], device=self.device)))
        clear = torch.ones(n, dtype=torch.bool, device=self.device)
        for centre, byaw, bhalf in blockers:
            clear &= ~boxes_overlap_sat(pos, yaw, half, centre, byaw, bhalf.expand(n, 3) if bhalf.dim() == 1 else bhalf)
        return clear

    # ------------------------------------------------------------------------------------------ #
    @property
    def bolt_angle(self) -> torch.Tensor:
        """The bolt's turn since the episode began (the head starts unturned), radians, tightening (clockwise from
        above) positive, ``(n,)``; in (-pi, pi], the joint's range."""
        return -quat_to_yaw(self.head.pose.q)

    @property
    def wrench_tilt_deg(self) -> torch.Tensor:
        """The wrench's tilt from level, degrees, ``(n,)``: the angle between its faces' normal (its local z) and the
        vertical (the paper's support keeps it "horizontal")."""
        return torch.rad2deg(face_tilt(self.wrench.pose.q, either_face=False))

    @property
    def wrench_head_pos(self) -> torch.Tensor:
        """The jaw's centre (where the nut's centre sits when seated), world, ``(n, 3)``."""
        return self.wrench.pose.p

    def held_object_points(self):
        """The jaw's four outer corners and the handle's axis at five points, top and bottom faces."""
        c = self.cfg
        g = self.jaw_geometry
        p = self.wrench.pose
        hw, t = g.outer_half_width_m, c.wrench_thickness_m / 2
        xy = [(g.slot_front_m, hw), (g.slot_front_m, -hw), (g.back_x_m, hw), (g.back_x_m, -hw)]
        xy += [(g.back_x_m - c.handle_length_m * f, 0.0) for f in (0.0, 0.25, 0.5, 0.75, 1.0)]
        local = torch.tensor([(x, y, z) for x, y in xy for z in (-t, t)], device=self.device)
        n, k = self.num_envs, local.shape[0]
        q = p.q[:, None, :].expand(n, k, 4).reshape(-1, 4)
        return p.p[:, None, :] + quaternion_apply(q, local[None].expand(n, k, 3).reshape(-1, 3)).view(n, k, 3)

    def _evaluate_task(self):
        angle = self.bolt_angle
        head = self.wrench_head_pos
        dist = torch.linalg.norm(head - self._ref_origin, dim=-1)
        success = angle >= math.radians(SUCCESS_ANGLE_DEG)
        return dict(
            success=success,
            bolt_angle_deg=torch.rad2deg(angle),
            wrench_head_bolt_distance=dist,
            jaw_height_offset=head[:, 2] - self._ref_origin[:, 2],
            wrench_tilt_deg=self.wrench_tilt_deg,
            reference_distance=dist,
        )

    def _sparse_shaping(self, info: dict) -> torch.Tensor:
        """η: the bolt's tightening turn during the last control step, radians x ``eta_per_rad``."""
        return (self.bolt_angle - self._prev_angle) * self.cfg.eta_per_rad

    def _before_control_step(self):
        super()._before_control_step()
        # read here, not after the step: on the GPU backend the state is fetched only after _after_control_step
        self._prev_angle = self.bolt_angle

    def _task_obs_extra(self, info):
        return dict(bolt_angle=self.bolt_angle[:, None])

    def _task_privileged_extra(self, info):
        # The engaged jaw sits on the bolt: its true pose would give the bolt's position away. A policy knows its
        # hand (tcp_pose) and the nominal grasp; where the jaw truly is stays privileged, like the bolt's truth.
        return dict(wrench_pose=self.wrench.pose.raw_pose, wrench_head_pos=self.wrench_head_pos)

    def _context_hidden_actors(self):
        return [self.wrench]

    # ------------------------------------------------------------------------------------------ #
    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        """Progress of the turn (up to 3 at 30 degrees) plus 1 for keeping the jaw on the head's axis and height; 5 on
        success. (The policy never sees the truth; the reward may, as the paper's does.)"""
        progress = (info["bolt_angle_deg"] / SUCCESS_ANGLE_DEG).clamp(0, 1)
        engaged = 1 - torch.tanh(100 * info["wrench_head_bolt_distance"])
        reward = 3 * progress + engaged
        return torch.where(info["success"], torch.full_like(reward, 5.0), reward)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs=obs, action=action, info=info) / 5.0
