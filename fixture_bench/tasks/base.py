"""The shared base of every fixture-bench task.

It owns everything the three tasks have in common, written once: the fixture modes and their validation,
the placement API (construction kwargs, ``reset(options=...)``, smooth motion, schedules), the potential
field, the uncertainty model (noisy estimates of the task's reference point, motor noise), the paper's sparse
reward and ``terminate_when_far``, input checks on actions, the outer loop's context camera, and the
task's part of the state dict. A task subclass builds its scene and says where its reference point is,
which fixture poses are optimal, suboptimal and blocking, and what success means.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterator, Optional

import numpy as np
from gymnasium.utils import seeding as gym_seeding
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.envs.utils.randomization.batched_rng import BatchedRNG
from mani_skill.sensors.camera import Camera, CameraConfig
from mani_skill.utils.geometry.rotation_conversions import quaternion_apply
from mani_skill.utils import common, sapien_utils
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from fixture_bench.scene import agents  # noqa: F401  (registers the robot)
from fixture_bench.scene.agents import (EE_DELTA_POS_LIMIT_M, IMPEDANCE_MODES, NOMINAL_BASE, PANDA_REST_TCP_OFFSET, as_action_tensor, control_modes, impedance_config)
from fixture_bench.scene.impedance import EEImpedanceController
from fixture_bench.scene.fixtures import (PARKED_POSITION, BoxGeometry, FixtureSchedule, FixtureSpec, as_pose_batch, build_fixture, check_frame, quat_to_yaw, rotate_z)
from fixture_bench.scene.potential_field import FieldFade, PotentialFieldConfig, field_displacement
from fixture_bench.tasks.checks import check_fields, check_nonnegative, check_positive

FIXTURE_MODES = ("none", "optimal", "suboptimal", "blocking", "custom")
INFEASIBLE_FIXTURE = ("raise", "absent")
"""What a reset does with a custom fixture pose that does not fit the episode (the ``infeasible_fixture`` kwarg)."""
FAR_DISTANCE_M = 0.04
"""The paper's sparse reward is -1 while the object is more than 4 cm from its target."""
SUCCESS_REWARD = 5.0
FAR_REWARD = -1.0
SIM_BACKENDS = ("auto", "cpu", "physx_cpu", "gpu", "cuda", "physx_cuda")
"""ManiSkill's ``sim_backend`` names; the CUDA ones (``gpu``, ``cuda``, ``physx_cuda``) take a device index too
(``physx_cuda:1``)."""
ROTATION_ACTION_MODES = ("pd_ee_delta_pose_held", "pd_ee_impedance_pose_held")
"""The control modes whose action carries a rotation (dims 3:6): the ones ``UncertaintyConfig.motor_noise_rot`` acts on."""
IMPEDANCE_TARGET_FLOORS = ("workspace", "workspace_minus_lead")
"""The rules for the floor (z) of an impedance mode's target box (the task configs' ``impedance_target_floor``,
docs/impedance.md): ``workspace``, the IK modes' floor (``tcp_workspace_low_m``'s z); ``workspace_minus_lead``, that
floor lowered by the controller's ``target_lead_limit_m`` (0.133 m = SERL's 20 N cap / libfranka's 150 N/m), so the
lead bound, not the floor, caps the push; x, y and the top stay as they are. Metres of drop: ``target_lead_limit_m``."""


def check_impedance_target_floor(value, where: str) -> None:
    """ValueError naming ``value`` unless it is one of ``IMPEDANCE_TARGET_FLOORS``."""
    if not isinstance(value, str) or value not in IMPEDANCE_TARGET_FLOORS:
        raise ValueError(f"{where} must be one of {', '.join(repr(v) for v in IMPEDANCE_TARGET_FLOORS)}, got {value!r}")


FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N = 70.0
"""The Franka Hand's continuous grasp force, newtons (140 N peak), as franka_ros users quote its datasheet (e.g.
rickstaa/ros-gazebo-gym, panda_env.py: "Continuous force: 70N, max_force: 140 N"); libfranka's
``examples/grasp_object.cpp`` grasps with 60 N. A task config's ``grip_force_limit_n`` may name it."""


def check_grip_force_limit(value, where: str) -> None:
    """None, or a positive finite number of newtons; ValueError naming the value otherwise."""
    check_positive(where, value, allow_none=True, none_means="the robot's finger drive as it is", unit="newtons",
                   why=f"the Franka Hand's continuous grasp force is {FRANKA_HAND_CONTINUOUS_GRASP_FORCE_N:g}")


RESET_OPTIONS = ("fixture", "fixture_pose", "layout_seed", "reconfigure", "env_idx", "reset_to_env_states")
"""The keys a task's ``reset(options=...)`` takes."""


@dataclass(frozen=True)
class UncertaintyConfig:
    """What the policy cannot know exactly: the noise a fixture funnels (paper: "noisy sensors and
    inaccurate motor control")."""

    sigma_along_m: float = 0.01
    """Std of the per-episode error of the reference estimate along the camera's viewing direction, which
    is the approach direction (depth is the noisy axis of a camera), metres."""
    sigma_across_m: float = 0.001
    """Std of the estimate's error across the viewing direction (horizontal), metres."""
    sigma_vertical_m: float = 0.001
    """Std of the estimate's error in height, metres."""
    motor_noise: float = 0.0
    """Std of Gaussian noise added to each translation action component, in action units (1 = the held modes'
    ``EE_DELTA_POS_LIMIT_M``, 2 cm)."""
    motor_noise_rot: float = 0.0
    """Std of Gaussian noise added to each rotation action component (the 6-D pose modes' drx, dry, drz), in action
    units (1 = their 0.1 rad); 0 (default) draws nothing, so the translation noise is that of before. Only the modes
    in ``ROTATION_ACTION_MODES`` have a rotation to perturb: any other refuses a value above 0."""

    def __post_init__(self):
        check_fields(self, "UncertaintyConfig", ("sigma_along_m", "sigma_across_m", "sigma_vertical_m", "motor_noise",
                                                 "motor_noise_rot"), check_nonnegative)

    @classmethod
    def oracle(cls) -> "UncertaintyConfig":
        """No noise at all: the upper bound."""
        return cls(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ContextCameraConfig:
    """The outer loop's top-down depth camera (paper: 60x80 depth from a wrist camera looking down)."""

    width: int = 80
    height: int = 60
    center_xy_m: tuple[float, float] = (0.0, 0.0)
    """World point the camera looks straight down at (the nominal reference position)."""
    height_m: float = 0.6
    """Camera height above the table, metres."""
    coverage_x_m: float = 0.2
    """Extent of the view along world x at table height (80 px), metres."""


def face_tilt(q: torch.Tensor, either_face: bool) -> torch.Tensor:
    """Angle between a body's local z (its faces' normal) and the world's vertical, radians ``(n,)``, from its
    quaternions ``(n, 4)``; ``either_face``: a body turned upside down counts as level (a battery), not as 180°."""
    up = torch.tensor([[0.0, 0.0, 1.0]], device=q.device).expand(q.shape[0], 3)
    nz = quaternion_apply(q, up)[:, 2]
    return torch.acos((nz.abs() if either_face else nz).clamp(-1.0, 1.0))


def _as_config(value, cls, name, default=None):
    """A config from None (``default``, else ``cls()``), an instance, or a dict of fields that override
    ``default``'s."""
    base = cls() if default is None else default
    if value is None:
        return base
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        try:
            return dataclasses.replace(base, **value)
        except TypeError as e:
            raise ValueError(f"bad {name}: {e}") from e
    raise ValueError(f"{name} must be a {cls.__name__} or a dict, got {type(value).__name__}")


def _typed_field_value(value, hint, where: str):
    """``value`` (plain JSON) as a config field of type ``hint`` (``bool``, ``int``, ``float``, ``str``, ``Literal``,
    ``Optional[...]``, ``tuple[...]``): an int where a float is meant becomes one, a list a tuple; a ValueError naming
    the value and the type otherwise. A hint of another kind takes the value as it is (its config checks it)."""
    import typing

    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            try:
                return _typed_field_value(value, inner[0], where)
            except ValueError as e:
                raise ValueError(f"{e}{' or null' if type(None) in args else ''}") from None
        return value
    if origin is typing.Literal:
        if value not in args or type(value) not in {type(a) for a in args}:
            raise ValueError(f"{where}={value!r} is not allowed; allowed: {', '.join(repr(a) for a in args)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or (Ellipsis not in args and len(value) != len(args)):
            raise ValueError(f"{where}={value!r} must be a list of {len(args)} values ({hint})")
        parts = args[:1] * len(value) if Ellipsis in args else args
        return tuple(_typed_field_value(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, parts)))
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}={value!r} must be true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}={value!r} must be an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}={value!r} must be a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}={value!r} must be a string")
        return value
    return value


def typed_task_config(cls, overrides: dict, name: str = "task_config"):
    """A task's config (``cls``, a frozen dataclass: a task's ``config_class``) from ``overrides``, a dict of plain JSON
    values (a command line's ``--task-config-json``): each key one of its fields, each value of the field's type (a
    list for a tuple), then the config's own checks (its ``__post_init__``). A ValueError naming the field, the value
    and what is allowed otherwise; no env is made (an env's own checks of the fields together, e.g. the peg's
    ``clearance_m > 0``, run when the first env is made)."""
    import typing

    if not isinstance(overrides, dict):
        raise ValueError(f"{name} must be an object of {cls.__name__}'s fields, got {type(overrides).__name__} {overrides!r}")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(k for k in overrides if k not in fields)
    if unknown:
        raise ValueError(f"{name} field(s) {unknown} are not fields of {cls.__name__}; allowed: {', '.join(fields)}")
    values = {k: _typed_field_value(v, hints[k], f"{name} {k}") for k, v in overrides.items()}
    try:
        return dataclasses.replace(cls(), **values)
    except (TypeError, ValueError) as e:
        raise ValueError(f"bad {name} {overrides!r}: {e}") from e


def task_config_changed(cfg) -> dict:
    """The fields of a task config (an instance of a task's ``config_class``) whose value differs from the class's
    defaults, as plain JSON (tuples as lists): ``FixtureTaskEnv.task_config_record``'s ``task_config_changed``."""
    full = json.loads(json.dumps(dataclasses.asdict(cfg)))  # tuples -> lists; a non-JSON field raises
    default = json.loads(json.dumps(dataclasses.asdict(type(cfg)())))
    return {k: v for k, v in full.items() if default.get(k) != v}


class FixtureTaskEnv(BaseEnv):
    """Base class of the fixture tasks (see the module docstring). Not registered itself."""

    SUPPORTED_REWARD_MODES = ("sparse", "dense", "normalized_dense", "none")
    SUPPORTED_ROBOTS = ["panda_fixture_bench"]

    fixture_spec: FixtureSpec
    """This env's fixture (from :meth:`make_fixture_spec` of its config)."""
    reference_name: ClassVar[str]
    """Name of the task's reference point in observations and info (``hole``, ``bolt``, ``slot``)."""
    approach_dir_xy: ClassVar[tuple[float, float]] = (1.0, 0.0)
    """Unit vector of the approach (= camera viewing) direction in the world's horizontal plane."""
    context_camera: ClassVar[ContextCameraConfig] = ContextCameraConfig()
    config_class: ClassVar[type]
    """The task's typed config (the ``task_config`` kwarg as an instance or a dict of its fields)."""
    default_control_mode: ClassVar[str] = "pd_ee_delta_pos_held"
    supported_control_modes: ClassVar[tuple[str, ...]] = ("pd_ee_delta_pos_held",)
    """The control modes the task is defined for (its actions, workspace clamp, field and noise); any other needs
    ``allow_unsupported_control_mode=True``."""
    default_uncertainty: ClassVar[UncertaintyConfig] = UncertaintyConfig()
    """The task's noise at its defaults (the ``uncertainty=`` kwarg as a dict overrides fields of it)."""
    contact_offset_m: ClassVar[float]
    """PhysX's contact offset of the scene, metres (contacts are generated within this distance)."""
    camera_look_at: ClassVar[tuple[tuple[float, float, float], tuple[float, float, float]]]
    """(eye, target), world metres, of the inner loop's camera ``base_camera`` (the paper's 120x160)."""
    render_camera_look_at: ClassVar[tuple[tuple[float, float, float], tuple[float, float, float]]]
    """(eye, target) of the 512x512 human-render camera."""
    persistent_contact_manifold: ClassVar[bool] = True
    """PhysX's persistent contact manifold (PCM, ManiSkill's default) for the scene's contacts."""

    def __init__(
        self,
        *args,
        fixture: str = "optimal",
        fixture_pose=None,
        fixture_frame: str = "task",
        physical_fixture: bool = True,
        potential_field: bool = False,
        field_config: Optional[PotentialFieldConfig | dict] = None,
        fixture_schedule: Optional[FixtureSchedule] = None,
        field_fade: Optional[FieldFade] = None,
        field_geometry: Optional[BoxGeometry] = None,
        layout_seed: Optional[int | list[int]] = None,
        uncertainty: Optional[UncertaintyConfig | dict] = None,
        terminate_when_far: bool = False,
        infeasible_fixture: str = "raise",
        allow_unsupported_control_mode: bool = False,
        robot_uids="panda_fixture_bench",
        **kwargs,
    ):
        """``allow_unsupported_control_mode``: run a control mode of the robot that the task is not defined for
        (``supported_control_modes`` lists those it is); ``control_mode_supported`` is then False and the harness's
        result files record it. The task's own action handling (the TCP workspace clamp, motor noise, the potential
        field) assumes its modes' action layout, so with another mode the clamp is off and motor noise or the field
        is refused."""
        _check_backend_kwargs(kwargs)
        self._physics_step_hooks: list[Callable[["FixtureTaskEnv"], None]] = []
        if fixture not in FIXTURE_MODES:
            raise ValueError(f"unknown fixture mode {fixture!r}; allowed: {', '.join(FIXTURE_MODES)}")
        check_frame(fixture_frame)
        if fixture == "custom" and fixture_pose is None:
            raise ValueError("fixture='custom' needs fixture_pose=(...) in the fixture frame")
        if fixture != "custom" and fixture_pose is not None:
            raise ValueError(f"fixture_pose is only used with fixture='custom', got fixture={fixture!r}")
        if fixture == "none" and potential_field:
            raise ValueError("potential_field=True needs a fixture pose; fixture='none' has none")
        if fixture_schedule is not None and not all(callable(getattr(fixture_schedule, m, None)) for m in ("displacement_m", "removed")):
            raise ValueError(f"fixture_schedule must be a schedule such as fixture_bench.scene.fixtures.StepwiseRetreat (with "
                             f"displacement_m(), removed() and speed_m_per_s), got {fixture_schedule!r}")
        self.fixture_mode = fixture
        self.fixture_frame = fixture_frame
        self._custom_pose_arg = fixture_pose
        self.physical_fixture = bool(physical_fixture)
        self.potential_field = bool(potential_field)
        self.field_config = _as_config(field_config, PotentialFieldConfig, "field_config")
        self.fixture_schedule = fixture_schedule
        if field_fade is not None and not isinstance(field_fade, FieldFade):
            raise ValueError(f"field_fade must be a fixture_bench.scene.potential_field.FieldFade, got {field_fade!r}")
        if field_fade is not None and (fixture_schedule is None or not potential_field):
            raise ValueError("field_fade fades the potential field along the fixture schedule: it needs potential_field=True "
                             "and a fixture_schedule")
        self.field_fade = field_fade
        if field_geometry is not None and not isinstance(field_geometry, BoxGeometry):
            raise ValueError(f"field_geometry must be a fixture_bench.scene.fixtures.BoxGeometry, got {field_geometry!r}")
        if field_geometry is not None and not potential_field:
            raise ValueError("field_geometry is the potential field's shape: it needs potential_field=True")
        self._field_geometry = field_geometry
        self.uncertainty = _as_config(uncertainty, UncertaintyConfig, "uncertainty", self.default_uncertainty)
        self.terminate_when_far = bool(terminate_when_far)
        # A custom pose that does not fit an episode's start (the peg's start height varies): "raise" (the default),
        # or "absent": that episode runs without the fixture and info["fixture_present"] says so (an outer-loop
        # round's learner, whose autoresets cannot skip an episode).
        if infeasible_fixture not in INFEASIBLE_FIXTURE:
            raise ValueError(f"unknown infeasible_fixture {infeasible_fixture!r}; allowed: {', '.join(INFEASIBLE_FIXTURE)}")
        self.infeasible_fixture = infeasible_fixture
        self._layout_seed = layout_seed
        self._motor_gen: Optional[torch.Generator] = None
        self._motor_rot_gen: Optional[torch.Generator] = None
        self._field_gain_scale: Optional[torch.Tensor] = None
        self.max_fixture_speed_m_per_s = 2 * min(self.fixture_spec.geometry.half_size_m) * _sim_freq(kwargs, self.cfg.sim_freq)
        if fixture_schedule is not None:
            self._check_fixture_speed(getattr(fixture_schedule, "speed_m_per_s", None), "fixture_schedule.speed_m_per_s")
        if kwargs.get("control_mode") is None:
            kwargs["control_mode"] = self.default_control_mode
        self._check_control_mode(kwargs["control_mode"], allow_unsupported_control_mode)
        if self.uncertainty.motor_noise_rot > 0 and kwargs["control_mode"] not in ROTATION_ACTION_MODES:
            raise ValueError(f"motor_noise_rot={self.uncertainty.motor_noise_rot} perturbs the rotation action (drx, dry, drz) of "
                             f"the 6-D pose modes {ROTATION_ACTION_MODES}; control_mode {kwargs['control_mode']!r} has none: "
                             "pass uncertainty={'motor_noise_rot': 0.0}")
        self._check_control_rate(kwargs)
        self._check_impedance_target_floor(kwargs["control_mode"])
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    def _check_control_mode(self, mode, allow_unsupported: bool) -> None:
        if not isinstance(allow_unsupported, bool):
            raise TypeError(f"allow_unsupported_control_mode must be a bool, got {allow_unsupported!r}")
        self.allow_unsupported_control_mode = allow_unsupported
        self.control_mode_supported = mode in self.supported_control_modes
        if self.control_mode_supported:
            return
        name = type(self).__name__
        if not allow_unsupported:
            raise ValueError(f"control_mode {mode!r} is not one {name} is defined for; allowed: "
                             f"{', '.join(self.supported_control_modes)} (another of the robot's modes needs "
                             "allow_unsupported_control_mode=True, which the result files record)")
        if mode not in control_modes():
            raise ValueError(f"unknown control_mode {mode!r}; the robot's modes: {', '.join(control_modes())}")
        if self.potential_field:
            raise ValueError(f"potential_field=True acts on the translation command of {name}'s own control modes "
                             f"({', '.join(self.supported_control_modes)}), not on control_mode {mode!r}")
        if self.uncertainty.motor_noise > 0:
            raise ValueError(f"motor_noise={self.uncertainty.motor_noise} perturbs the translation command of {name}'s "
                             f"own control modes ({', '.join(self.supported_control_modes)}); with control_mode {mode!r} "
                             "pass uncertainty={'motor_noise': 0.0}")

    def _check_control_rate(self, kwargs: dict) -> None:
        """An impedance mode's physics rate (docs/impedance.md), checked before anything is built: implicit damping
        on physx_cpu needs ``min_sim_freq_hz`` (100 Hz), explicit damping on physx_cuda ``min_sim_freq_hz_explicit``
        (1 kHz)."""
        mode = kwargs["control_mode"]
        if mode not in IMPEDANCE_MODES:
            return
        backend = kwargs.get("sim_backend", "auto").partition(":")[0]
        gpu = backend in ("gpu", "cuda", "physx_cuda") or (backend == "auto" and kwargs.get("num_envs", 1) > 1)
        needed = impedance_config(mode).required_sim_freq_hz(gpu)
        hz = _sim_freq(kwargs, self.cfg.sim_freq)
        if hz < needed:
            source = ("sim_config's sim_freq" if isinstance(kwargs.get("sim_config"), (dict, SimConfig)) and hz != self.cfg.sim_freq
                      else "the task config's sim_freq")
            damping = ("explicit damping on physx_cuda (no mass matrix there): it diverges on the light wrist below it"
                       if gpu else "implicit damping on physx_cpu")
            raise ValueError(f"control_mode {mode!r} needs a physics rate of at least {needed} Hz with {damping} "
                             f"(docs/impedance.md), got sim_freq {hz} Hz ({source}); pass sim_config=dict(sim_freq={needed}) "
                             f"or faster, a multiple of the control rate ({self.cfg.control_freq} Hz)")

    @property
    def impedance_target_floor(self) -> str:
        """The task config's ``impedance_target_floor`` (``IMPEDANCE_TARGET_FLOORS``); ``workspace`` for a task whose
        config has no such field (it offers no impedance mode)."""
        return getattr(self.cfg, "impedance_target_floor", "workspace")

    def _check_impedance_target_floor(self, mode: str) -> None:
        """A task config's ``impedance_target_floor`` other than ``workspace`` shapes the impedance target's box only:
        under any other mode it would do nothing, so it is refused (the IK modes' clamp stays the workspace box)."""
        rule = self.impedance_target_floor
        if rule != "workspace" and mode not in IMPEDANCE_MODES:
            raise ValueError(f"task_config impedance_target_floor={rule!r} applies to the impedance modes' target box "
                             f"({', '.join(IMPEDANCE_MODES)}), not to control_mode {mode!r}; leave it 'workspace' there")

    def impedance_target_box(self, arm: EEImpedanceController) -> tuple[list[float], list[float]]:
        """The impedance target's box in the base frame (metres): the TCP workspace box (``tcp_workspace_low_m`` /
        ``_high_m`` about ``_workspace_centre_at_base``), its floor lowered by ``arm.config.target_lead_limit_m`` under the task config's
        ``impedance_target_floor = "workspace_minus_lead"`` (docs/impedance.md); x, y and the top as the IK modes'."""
        centre = self._workspace_centre_at_base()
        low = [r + d for r, d in zip(centre, self.cfg.tcp_workspace_low_m)]
        high = [r + d for r, d in zip(centre, self.cfg.tcp_workspace_high_m)]
        if self.impedance_target_floor == "workspace_minus_lead":
            lead = arm.config.target_lead_limit_m
            if lead is None:
                raise ValueError("impedance_target_floor='workspace_minus_lead' lowers the floor by the controller's "
                                 "target_lead_limit_m, which is None (unbounded) here; use 'workspace'")
            low[2] -= lead
        return low, high

    @property
    def control_mode_record(self) -> dict:
        """What a result file records of the control mode: its name, and False for ``control_mode_supported`` where
        it is not one of ``supported_control_modes`` (``allow_unsupported_control_mode=True``); under an impedance
        mode also ``controller``, the arm controller's config (gains, limits, the target box, the physics rate; the
        rate it ran at is the result's ``sim_freq_hz``)."""
        record = {"control_mode": self.control_mode, "control_mode_supported": self.control_mode_supported}
        if self.control_mode in IMPEDANCE_MODES:
            arm = self.agent.controller.controllers["arm"]
            record["controller"] = arm.config.record() | {"sim_freq_hz": int(self.sim_freq),
                                                          "damping": "explicit" if arm._explicit else "implicit"}
            if self.impedance_target_floor != "workspace":  # absent: the workspace floor, as every record before the field
                record["impedance_target_floor"] = self.impedance_target_floor
        return record

    @property
    def task_config_record(self) -> dict:
        """What a result file records of the task config: ``task_config``, every field of the typed config the env was
        built with (defaults included) as plain JSON, and ``task_config_changed``, those whose value differs from the
        config class's defaults (``{}``: the task as it ships), so a file says which variant it measured."""
        full = json.loads(json.dumps(dataclasses.asdict(self.cfg)))  # tuples -> lists; a non-JSON field raises
        return {"task_config": full, "task_config_changed": task_config_changed(self.cfg)}

    def _check_fixture_speed(self, speed, what: str) -> None:
        check_positive(what, speed)
        if speed > self.max_fixture_speed_m_per_s:
            raise ValueError(f"{what}={speed!r} m/s moves the fixture more than its thinnest dimension "
                             f"({2 * min(self.fixture_spec.geometry.half_size_m) * 1000:g} mm) in one physics step, so it "
                             f"could pass through what it meets; allowed: up to {self.max_fixture_speed_m_per_s:g} m/s")

    @property
    def _default_sensor_configs(self):
        eye, target = self.camera_look_at
        return [CameraConfig("base_camera", sapien_utils.look_at(list(eye), list(target)), 160, 120, np.deg2rad(55), 0.01, 10)]

    @property
    def _default_human_render_camera_configs(self):
        eye, target = self.render_camera_look_at
        return CameraConfig("render_camera", sapien_utils.look_at(list(eye), list(target)), 512, 512, 1.0, 0.01, 10)

    def _load_agent(self, options: dict):
        # the robot's base is placed per episode (_initialize_robot); it loads at the nominal one
        super()._load_agent(options, sapien.Pose(p=list(NOMINAL_BASE)))
        controllers = getattr(self.agent.controller, "controllers", {})  # a combined controller's parts, by name
        grip = getattr(self.cfg, "grip_force_limit_n", None)
        gripper = controllers.get("gripper")
        if grip is not None and gripper is not None:
            # the task's finger force in place of the robot's (its config is this agent's own copy; set again per rebuild)
            gripper.config.force_limit = float(grip)
            gripper.set_drive_property()
        arm = controllers.get("arm")
        if isinstance(arm, EEImpedanceController):
            # the IK modes clamp their target to tcp_workspace() (_clamp_to_workspace); the impedance target is
            # accumulated inside the controller, so the same box goes there, in the base frame (the base is never rotated)
            # (its floor lowered by the lead bound where the task config asks: impedance_target_box)
            arm.set_target_box(*self.impedance_target_box(arm))

    # ------------------------------------------------------------------------------------------ #
    # Hooks a task implements
    # ------------------------------------------------------------------------------------------ #
    def _load_task_scene(self, options: dict) -> None:
        raise NotImplementedError

    def _initialize_layout(self, env_idx: torch.Tensor, layout_rng: BatchedRNG, options: dict) -> None:
        """Place the task objects (the randomized layout) with draws from ``layout_rng`` only."""
        raise NotImplementedError

    def _initialize_robot(self, env_idx: torch.Tensor, options: dict) -> None:
        """Place the robot and the held object (per-episode randomness from ``self._batched_episode_rng``)."""
        raise NotImplementedError

    def reference_pos_true(self) -> torch.Tensor:
        """World position of the task's reference point (the task-frame origin), ``(n, 3)``."""
        raise NotImplementedError

    def nominal_reference_pos(self) -> torch.Tensor:
        """World position of the reference point before randomization (the table-frame origin), ``(3,)``."""
        raise NotImplementedError

    def _reference_fixture_poses_task(self) -> dict[str, torch.Tensor]:
        """Task-frame poses ``(n, d)`` for the modes ``optimal``, ``suboptimal`` and ``blocking``."""
        raise NotImplementedError

    def _fixture_feasible_world(self, pos: torch.Tensor, quat: torch.Tensor) -> torch.Tensor:
        """Whether a fixture at these world poses (centre, quaternion), ``(num_envs, 3)`` and ``(num_envs, 4)``
        (row i for env i), is clear of the task's bodies at reset."""
        raise NotImplementedError

    def held_object_points(self) -> torch.Tensor:
        """Sample points on the held object (world, ``(n, p, 3)``) that the potential field acts on."""
        raise NotImplementedError

    def held_object_radii_m(self) -> Optional[torch.Tensor]:
        """Radii ``(p,)`` of spheres about :meth:`held_object_points` that the field keeps out of its box (a thick
        object's axis), or None: the points are on the object's surface."""
        return None

    def _evaluate_task(self) -> dict:
        """Batched ``success`` plus continuous diagnostics, and ``reference_distance`` (metres) for the
        sparse reward's far region."""
        raise NotImplementedError

    def _sparse_shaping(self, info: dict) -> torch.Tensor:
        """The paper's 'otherwise' term of the sparse reward (0 for peg insertion)."""
        return torch.zeros(self.num_envs, device=self.device)

    @property
    def _default_sim_config(self):
        """From the task config's ``sim_freq``, ``control_freq`` and ``solver_position_iterations`` (every task
        config has them) and the task's ``contact_offset_m`` and ``persistent_contact_manifold``."""
        c = self.cfg
        return SimConfig(
            sim_freq=c.sim_freq,
            control_freq=c.control_freq,
            scene_config=SceneConfig(solver_position_iterations=c.solver_position_iterations, contact_offset=self.contact_offset_m,
                                     enable_pcm=self.persistent_contact_manifold),
        )

    def _workspace_centre_at_base(self) -> tuple[float, float, float]:
        """The TCP the workspace box is laid around, in the base frame (metres): the rest TCP. A task that starts the
        hand elsewhere overrides it; ``tcp_workspace`` and ``impedance_target_box`` both follow."""
        return PANDA_REST_TCP_OFFSET

    def tcp_workspace(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World-frame corners ``(low, high)``, each ``(num_envs, 3)``, of the box the commanded TCP target is
        clamped to (every task has one: unbounded end-effector targets drive the arm to the edge of its reach):
        the task config's ``tcp_workspace_low_m`` / ``tcp_workspace_high_m``, relative to
        ``_workspace_centre_at_base`` (the TCP's rest position) over the robot's base."""
        rest = self.agent.robot.pose.p + torch.tensor(self._workspace_centre_at_base(), device=self.device)
        low = torch.tensor(self.cfg.tcp_workspace_low_m, device=self.device)
        high = torch.tensor(self.cfg.tcp_workspace_high_m, device=self.device)
        return rest + low, rest + high

    def _clamp_to_workspace(self, action: torch.Tensor) -> torch.Tensor:
        """Shorten the end-effector translation so that the target (TCP + delta, as pd_ee_delta_pos computes
        it) stays inside ``tcp_workspace()``. End-effector control modes only (their first three action dims are
        the translation, ±1 = ±``EE_DELTA_POS_LIMIT_M``); joint-space modes are bounded by the joint limits."""
        if not self.control_mode.startswith("pd_ee_delta_pos"):
            return action
        low, high = self.tcp_workspace()
        tcp = self.agent.tcp.pose.p
        target = torch.clamp(tcp + action[:, :3] * EE_DELTA_POS_LIMIT_M, low, high)
        out = action.clone()
        out[:, :3] = (target - tcp) / EE_DELTA_POS_LIMIT_M
        return out

    def _command_translation_m(self, action: torch.Tensor) -> torch.Tensor:
        """The end-effector translation an action commands this control step, world frame, metres ``(n, 3)``."""
        return action[:, :3] * EE_DELTA_POS_LIMIT_M

    def _apply_command_displacement(self, action: torch.Tensor, displacement_m: torch.Tensor) -> torch.Tensor:
        """Add a world-frame displacement (metres) to the end-effector translation part of the action."""
        out = action.clone()
        out[:, :3] = out[:, :3] + displacement_m / EE_DELTA_POS_LIMIT_M
        return out

    # ------------------------------------------------------------------------------------------ #
    # Scene loading
    # ------------------------------------------------------------------------------------------ #
    def _load_scene(self, options: dict):
        self._load_task_scene(options)
        self.fixture = build_fixture(self.scene, self.fixture_spec, name="fixture")
        n, dev = self.num_envs, self.device
        d = self.fixture_spec.parameterization.names.__len__()
        # Fixture state, task frame. "current" is where the physical fixture is now; "base" where it was
        # placed at reset (the schedule moves it away from there); "field" where the potential field is.
        self._fx_present = torch.zeros(n, dtype=torch.bool, device=dev)
        self._fx_base = torch.zeros(n, d, device=dev)
        self._fx_current = torch.zeros(n, d, device=dev)
        self._fx_target = torch.zeros(n, d, device=dev)
        self._fx_speed = torch.zeros(n, device=dev)
        self._fx_retreat_dir = torch.zeros(n, 3, device=dev)
        self._field_on = torch.zeros(n, dtype=torch.bool, device=dev)
        self._field_pose = torch.zeros(n, d, device=dev)
        self._field_magnitude = torch.zeros(n, device=dev)
        # The mode each env's episode was placed with (a reset option can override the construction mode).
        self._fx_mode = torch.full((n,), FIXTURE_MODES.index(self.fixture_mode), dtype=torch.int64, device=dev)
        self._fx_mode_label = self.fixture_mode
        self._ref_estimate = torch.zeros(n, 3, device=dev)
        self._ref_origin = torch.zeros(n, 3, device=dev)
        # the schedule's count spans episodes, so it survives a scene rebuild at reset (reconfiguration_freq)
        if getattr(self, "_schedule_steps", None) is None or self._schedule_steps.shape != (n,):
            self._schedule_steps = torch.zeros(n, dtype=torch.int64, device=dev)
        self._fixture_moving = False
        self._setup_context_camera()

    def _setup_context_camera(self):
        cc = self.context_camera
        cx, cy = cc.center_xy_m
        # Looking straight down; a narrow field of view from high up is nearly orthographic.
        pose = sapien.Pose(p=[cx, cy, cc.height_m], q=[0.7071068, 0, 0.7071068, 0])
        fov_x = 2 * math.atan(0.5 * cc.coverage_x_m / cc.height_m)
        fov_y = 2 * math.atan(math.tan(fov_x / 2) * cc.height / cc.width)
        cfg = CameraConfig("fixture_context", pose, cc.width, cc.height, fov_y, 0.05, 2.0, shader_pack="minimal")
        self._context_cam = Camera(cfg, self.scene)

    # ------------------------------------------------------------------------------------------ #
    # Episode initialization
    # ------------------------------------------------------------------------------------------ #
    def _layout_rng(self, env_idx: torch.Tensor, options: dict) -> BatchedRNG:
        seed = options.get("layout_seed", self._layout_seed)
        if seed is None:
            return self._batched_episode_rng[common.to_numpy(env_idx)]
        n = self.num_envs
        allowed = f"one int in [0, 2**32 - {n}] (env i gets seed + i) or {n} ints in [0, 2**32 - 1]"
        # Checked element by element: np.asarray(..., int64) would silently truncate 1.5 or accept True.
        flat = np.atleast_1d(np.asarray(common.to_numpy(seed) if isinstance(seed, torch.Tensor) else seed, dtype=object))
        if flat.ndim != 1 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in flat):
            raise ValueError(f"layout_seed must be {allowed}, got {seed!r}")
        seeds = flat.astype(np.int64)
        if seeds.size == 1:
            seeds = seeds[0] + np.arange(self.num_envs)
        if seeds.size != self.num_envs or seeds.min() < 0 or seeds.max() >= 2**32:
            raise ValueError(f"layout_seed must be {allowed}, got {seed!r}")
        return BatchedRNG.from_seeds(seeds[common.to_numpy(env_idx)].tolist())

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self._initialize_layout(env_idx, self._layout_rng(env_idx, options), options)
            self._initialize_robot(env_idx, options)
            self._ref_origin[env_idx] = self.reference_pos_true()[env_idx]
            self._sample_estimates(env_idx)
            self._place_fixture_at_reset(env_idx, options)
            if self._motor_gen is None:
                self._motor_gen = torch.Generator(device=self.device)
            self._motor_gen.manual_seed(int(self._episode_seed[0]) if self._episode_seed is not None else 0)
            if self.uncertainty.motor_noise_rot > 0:
                if self._motor_rot_gen is None:
                    self._motor_rot_gen = torch.Generator(device=self.device)
                # the episode's seed moved past any reset seed (those are < 2**31), a stream apart from the translation's
                self._motor_rot_gen.manual_seed((int(self._episode_seed[0]) if self._episode_seed is not None else 0) + 2**32)

    def _episode_uniform(self, env_idx: torch.Tensor):
        """``u(low, high)``: one draw per env of ``env_idx`` from its episode RNG, ``(len(env_idx),)`` float32 on
        the CPU (the tasks' per-episode randomization of the start; the layout has its own RNG)."""
        rng = self._batched_episode_rng[common.to_numpy(env_idx)]
        return lambda lo, hi: torch.as_tensor(rng.uniform(lo, hi, size=(1,)), dtype=torch.float32)[:, 0]

    @staticmethod
    def _layout_offsets(layout_rng: BatchedRNG, range_m: float, dims: int = 2) -> torch.Tensor:
        """The layout's offsets of the task object, uniform in ±``range_m`` per axis, ``(n, dims)`` float32 (CPU)."""
        return torch.as_tensor(layout_rng.uniform(-range_m, range_m, size=(dims,)), dtype=torch.float32)

    @staticmethod
    def _place_upright_at_xy(actor, xy: torch.Tensor) -> None:
        """Place ``actor`` (one pose per env being reset) unrotated, at height 0, at the horizontal offsets ``xy``
        ``(b, 2)``: the tasks' kinematic base (box, phone) at its layout position."""
        b = xy.shape[0]
        pos = torch.zeros(b, 3)
        pos[:, :2] = xy
        actor.set_pose(Pose.create_from_pq(pos, torch.tensor([1.0, 0, 0, 0]).expand(b, 4)))

    def _sample_estimates(self, env_idx: torch.Tensor):
        u = self.uncertainty
        rng = self._batched_episode_rng[common.to_numpy(env_idx)]
        z = torch.as_tensor(rng.normal(0.0, 1.0, size=(3,)), dtype=torch.float32, device=self.device)
        ax, ay = self.approach_dir_xy
        along = torch.tensor([ax, ay, 0.0], device=self.device)
        across = torch.tensor([-ay, ax, 0.0], device=self.device)
        up = torch.tensor([0.0, 0.0, 1.0], device=self.device)
        err = z[:, :1] * u.sigma_along_m * along + z[:, 1:2] * u.sigma_across_m * across + z[:, 2:3] * u.sigma_vertical_m * up
        self._ref_estimate[env_idx] = self._ref_origin[env_idx] + err

    def _resolve_mode_poses(self, mode: str, custom, env_idx: torch.Tensor) -> torch.Tensor:
        b = len(env_idx)
        space_task = self.fixture_spec.pose_space("task")
        if mode == "custom":
            space = self.fixture_spec.pose_space(self.fixture_frame)
            poses = as_pose_batch(custom, b, space, self.device)
            return self.fixture_spec.convert_frame(poses, self._frame_offset()[env_idx], self.fixture_frame, "task")
        if mode == "none":
            return torch.zeros(b, space_task.dim, device=self.device)
        return self._reference_fixture_poses_task()[mode][env_idx]

    def _frame_offset(self) -> torch.Tensor:
        """Task origin minus table origin, per env (world metres)."""
        return self._ref_origin - self.nominal_reference_pos()[None].to(self.device)

    def _place_fixture_at_reset(self, env_idx: torch.Tensor, options: dict):
        mode = options.get("fixture", None)
        custom = options.get("fixture_pose", None)
        if mode is None:
            mode = "custom" if custom is not None else self.fixture_mode
            if mode == "custom" and custom is None:
                custom = self._custom_pose_arg
        if mode not in FIXTURE_MODES:
            raise ValueError(f"unknown fixture mode {mode!r}; allowed: {', '.join(FIXTURE_MODES)}")
        if mode == "custom" and custom is None:
            raise ValueError("reset option fixture='custom' needs fixture_pose")
        if mode != "custom" and custom is not None:
            raise ValueError(f"reset option fixture_pose is only used with fixture='custom', got fixture={mode!r}")
        poses = self._resolve_mode_poses(mode, custom, env_idx)
        present = torch.full((len(env_idx),), mode != "none", dtype=torch.bool, device=self.device)
        if mode == "custom":
            feasible = self._feasible_task(poses, env_idx)
            if not bool(feasible.all()):
                if self.infeasible_fixture == "raise":
                    bad = int(torch.nonzero(~feasible)[0])
                    raise ValueError(
                        f"fixture_pose {poses[bad].tolist()} (task frame, env {int(env_idx[bad])}) is infeasible: the "
                        "fixture would overlap the task's bodies at reset (check with "
                        "env.unwrapped.fixture_pose_feasible(poses), or make the env with infeasible_fixture='absent')"
                    )
                present = feasible
        self._fx_present[env_idx] = present & self.physical_fixture
        self._fx_base[env_idx] = poses
        self._fx_mode[env_idx] = FIXTURE_MODES.index(mode)
        self._update_mode_label()
        self._fx_current[env_idx] = poses
        self._fx_target[env_idx] = poses
        self._field_on[env_idx] = present & self.potential_field
        self._field_pose[env_idx] = poses
        self._field_magnitude[env_idx] = 0.0
        self._schedule_steps[env_idx] = self._schedule_steps[env_idx]  # the schedule spans episodes
        # Retreat direction: horizontally away from the task origin through the fixture's centre.
        pos, _ = self.fixture_spec.to_world(poses, torch.zeros(len(env_idx), 3, device=self.device))
        d = pos.clone()
        d[:, 2] = 0
        norm = torch.linalg.norm(d, dim=-1, keepdim=True)
        fallback = torch.tensor([*self.approach_dir_xy, 0.0], device=self.device).expand_as(d)
        self._fx_retreat_dir[env_idx] = torch.where(norm > 1e-6, d / norm.clamp(min=1e-9), fallback)
        if self.fixture_schedule is not None:
            disp = self.fixture_schedule.displacement_m(self._schedule_steps[env_idx])
            self._fx_current[env_idx] = self._displaced(poses, self._fx_retreat_dir[env_idx], disp)
            self._fx_target[env_idx] = self._fx_current[env_idx]
            # the curriculum's end: the physical fixture is gone (the field, if any, stays at the original pose)
            self._fx_present[env_idx] = self._fx_present[env_idx] & ~self.fixture_schedule.removed(self._schedule_steps[env_idx])
        self._write_fixture_pose(env_idx, teleport=True)

    def _update_mode_label(self):
        """``info["fixture_mode"]``: the mode's name when every env's episode uses it, else a tuple of names
        per env (partial resets with different options). Computed at reset, not per step (a GPU sync)."""
        idx = self._fx_mode.tolist()
        self._fx_mode_label = FIXTURE_MODES[idx[0]] if len(set(idx)) == 1 else tuple(FIXTURE_MODES[i] for i in idx)

    def _displaced(self, base: torch.Tensor, direction: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
        out = base.clone()
        for k, i in enumerate(self.fixture_spec.parameterization.translation_dims):
            out[:, i] = out[:, i] + direction[:, k] * dist
        return out

    def _fixture_world_pose(self, poses_task: torch.Tensor, env_idx) -> tuple[torch.Tensor, torch.Tensor]:
        return self.fixture_spec.to_world(poses_task, self._ref_origin[env_idx])

    def _write_fixture_pose(self, env_idx: torch.Tensor, teleport: bool):
        pos, quat = self._fixture_world_pose(self._fx_current[env_idx], env_idx)
        parked = torch.tensor(PARKED_POSITION, device=self.device)
        pos = torch.where(self._fx_present[env_idx, None], pos, parked)
        raw = torch.cat([pos, quat], dim=-1)
        if teleport or self.gpu_sim_enabled:
            # On the GPU backend a kinematic actor only moves through its pose.
            if self.gpu_sim_enabled and not teleport:
                # Between substeps the GPU body buffer still holds the poses fetched before this control step;
                # applying it unrefreshed would teleport every other body (the held peg) back to them.
                self.scene.px.gpu_fetch_rigid_dynamic_data()
            if len(env_idx) == self.num_envs:
                self.fixture.set_pose(Pose.create(raw))
            else:
                self.fixture.set_pose(Pose.create(raw))  # ManiSkill applies it to the reset mask's envs
            if self.gpu_sim_enabled and not teleport:
                self.scene.px.gpu_apply_rigid_dynamic_data()
        else:
            body = self.fixture._bodies[0]
            p = common.to_numpy(raw[0])
            body.set_kinematic_target(sapien.Pose(p=p[:3], q=p[3:]))

    # ------------------------------------------------------------------------------------------ #
    # The placement API
    # ------------------------------------------------------------------------------------------ #
    @classmethod
    def make_fixture_spec(cls, cfg) -> FixtureSpec:
        """The task's fixture (geometry, pose parameterization, bounds) for its config ``cfg``; a class method, so that
        the pose space is known without building an env (:meth:`fixture_pose_space_of`, the task cards)."""
        raise NotImplementedError(f"{cls.__name__} must define make_fixture_spec(cfg)")

    @classmethod
    def fixture_pose_space_of(cls, frame: str = "task", task_config=None):
        """The fixture pose space (a ``PoseSpace``: names, units, bounds) in ``frame`` for ``task_config`` (None: the
        defaults), without building an env."""
        return cls.make_fixture_spec(_as_config(task_config, cls.config_class, "task_config")).pose_space(frame)

    @property
    def fixture_pose_space(self):
        """The gymnasium ``Box`` of fixture poses in this env's fixture frame."""
        return self.fixture_spec.pose_space(self.fixture_frame).box()

    @property
    def fixture_pose_names(self) -> tuple[str, ...]:
        return self.fixture_spec.parameterization.names

    def _in_frame(self, poses_task: torch.Tensor) -> torch.Tensor:
        return self.fixture_spec.convert_frame(poses_task, self._frame_offset(), "task", self.fixture_frame)

    @property
    def optimal_fixture_pose(self) -> torch.Tensor:
        """``(num_envs, d)`` in this env's fixture frame."""
        return self._in_frame(self._reference_fixture_poses_task()["optimal"])

    @property
    def suboptimal_fixture_pose(self) -> torch.Tensor:
        return self._in_frame(self._reference_fixture_poses_task()["suboptimal"])

    @property
    def blocking_fixture_pose(self) -> torch.Tensor:
        return self._in_frame(self._reference_fixture_poses_task()["blocking"])

    @property
    def fixture_pose(self) -> torch.Tensor:
        """Where the physical fixture is now, ``(num_envs, d)`` in this env's fixture frame (meaningless
        where ``fixture_present`` is False)."""
        return self._in_frame(self._fx_current)

    @property
    def fixture_present(self) -> torch.Tensor:
        return self._fx_present.clone()

    def _feasible_task(self, poses_task: torch.Tensor, env_idx: torch.Tensor) -> torch.Tensor:
        # A task's check compares with its own per-env tensors (hole, held object) row by row, so it gets a full
        # (num_envs, d) batch: the rows being placed hold the new poses, the others their current ones. Passing
        # only the placed rows would compare env_idx's poses with envs 0..len(env_idx)-1 on a partial reset.
        full = self._fx_current.clone()
        full[env_idx] = poses_task
        pos, quat = self.fixture_spec.to_world(full, self._ref_origin)
        return self._fixture_feasible_world(pos, quat)[env_idx]

    def fixture_pose_feasible(self, poses) -> torch.Tensor:
        """One bool per env: whether the fixture at ``poses`` (this env's frame; one pose or ``(num_envs, d)``)
        would be clear of the task's bodies in the current layout. Poses outside the pose space raise
        ``ValueError``; infeasible ones just return False, so the outer loop can score them without a run."""
        space = self.fixture_spec.pose_space(self.fixture_frame)
        p = as_pose_batch(poses, self.num_envs, space, self.device)
        p_task = self.fixture_spec.convert_frame(p, self._frame_offset(), self.fixture_frame, "task")
        return self._feasible_task(p_task, torch.arange(self.num_envs, device=self.device))

    def move_fixture(self, poses, speed_m_per_s: float):
        """Move the physical fixture smoothly to ``poses`` (this env's frame) at ``speed_m_per_s``, during the
        episode; the motion happens substep by substep, so the fixture pushes what it meets. The speed is at most
        ``max_fixture_speed_m_per_s``: the fixture's thinnest dimension per physics step (thinnest extent times
        ``sim_freq``); a faster fixture would jump past what lies in its path."""
        self._check_fixture_speed(speed_m_per_s, "speed_m_per_s")
        space = self.fixture_spec.pose_space(self.fixture_frame)
        p = as_pose_batch(poses, self.num_envs, space, self.device)
        self._fx_target[:] = self.fixture_spec.convert_frame(p, self._frame_offset(), self.fixture_frame, "task")
        self._fx_speed[:] = float(speed_m_per_s)
        self._fixture_moving = True

    @property
    def field_spec(self) -> FixtureSpec:
        """The potential field's shape at the fixture's pose: the fixture's spec, or its geometry replaced by the
        ``field_geometry`` kwarg (e.g. one inferred from the context image, :meth:`infer_fixture_geometry`)."""
        if self._field_geometry is None:
            return self.fixture_spec
        return dataclasses.replace(self.fixture_spec, geometry=self._field_geometry)

    def set_field_gain_scale(self, scale) -> None:
        """Scale the potential field's gain per env (1 = full, 0 = off): the removal curriculum's fade."""
        s = torch.as_tensor(scale, dtype=torch.float32, device=self.device).expand(self.num_envs).clone()
        if not bool(torch.isfinite(s).all()) or bool((s < 0).any()):
            raise ValueError(f"field gain scale must be finite and >= 0, got {scale!r}")
        self._field_gain_scale = s

    @property
    def field_pose(self) -> torch.Tensor:
        return self._in_frame(self._field_pose)

    @property
    def field_active(self) -> torch.Tensor:
        return self._field_on.clone()

    @property
    def field_world_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World position ``(n, 3)`` and wxyz quaternion ``(n, 4)`` of the potential field's shape (where it stands
        while ``field_active``)."""
        return self._fixture_world_pose(self._field_pose, slice(None))

    @property
    def field_magnitude_m(self) -> torch.Tensor:
        """The field's displacement of the last control step, metres."""
        return self._field_magnitude.clone()

    # ------------------------------------------------------------------------------------------ #
    # Stepping
    # ------------------------------------------------------------------------------------------ #
    def reset(self, seed=None, options=None):
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict or None, got {type(options).__name__} {options!r}")
        unknown = set(options or {}) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: {', '.join(RESET_OPTIONS)}")
        if options and "env_idx" in options:
            self._check_env_idx(options["env_idx"])
        if seed is not None or self._np_random is None:
            # gymnasium's contract (check_env): a seeded reset seeds env.np_random. ManiSkill never sets it;
            # the task's own randomness comes from the batched episode RNG, which the seed also fixes.
            first = seed if seed is None or np.isscalar(seed) else int(np.atleast_1d(seed)[0])
            self._np_random, _ = gym_seeding.np_random(first)
        return super().reset(seed=seed, options=options)

    def step(self, action):
        # None is ManiSkill's step without a new action; a dict is a multi-agent action (ManiSkill checks it)
        if action is not None and not isinstance(action, dict):
            a = as_action_tensor(action, self.device)
            expected = tuple(self.single_action_space.shape)
            if tuple(a.shape) == expected:
                a = a[None].expand(self.num_envs, *expected)  # one action for every env
            elif tuple(a.shape) != (self.num_envs, *expected):
                raise ValueError(f"action must have shape {expected} or (num_envs, {', '.join(map(str, expected))}), got "
                                 f"{tuple(a.shape)} (num_envs={self.num_envs})")
            if not bool(torch.isfinite(a).all()):
                raise ValueError(f"action contains NaN or inf: {common.to_numpy(a).tolist()}")
            low = torch.as_tensor(self.single_action_space.low, device=self.device)
            high = torch.as_tensor(self.single_action_space.high, device=self.device)
            a = torch.clamp(a, low, high)
            if self.control_mode_supported:
                a = self._perturb_action(a, low, high)
            action = a
        return super().step(action)

    def _check_env_idx(self, env_idx) -> None:
        """``reset(options={"env_idx": ...})``: a non-empty 1-D sequence of env indices in [0, num_envs)."""
        idx = np.asarray(common.to_numpy(env_idx) if isinstance(env_idx, torch.Tensor) else env_idx)
        if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu" or idx.min() < 0 or idx.max() >= self.num_envs:
            raise ValueError(f"reset option env_idx must be a non-empty 1-D sequence of env indices in [0, "
                             f"{self.num_envs - 1}] (num_envs={self.num_envs}), got {env_idx!r}")

    def _perturb_action(self, a: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        if self.uncertainty.motor_noise > 0:
            noise = torch.zeros_like(a)
            noise[:, :3] = torch.randn(a.shape[0], 3, generator=self._motor_gen, device=self.device) * self.uncertainty.motor_noise
            a = a + noise
        if self.uncertainty.motor_noise_rot > 0:
            # its own generator, so that the translation noise of a seed is the same with it or without
            noise = torch.zeros_like(a)
            noise[:, 3:6] = torch.randn(a.shape[0], 3, generator=self._motor_rot_gen, device=self.device) * self.uncertainty.motor_noise_rot
            a = a + noise
        if bool(self._field_on.any()):
            pos, quat = self._fixture_world_pose(self._field_pose, slice(None))
            disp, mag = field_displacement(
                self.field_spec, self.field_config, self.held_object_points(), pos, quat, self._field_on, self._field_gain_scale,
                command_m=self._command_translation_m(a), radii_m=self.held_object_radii_m(),
            )
            self._field_magnitude = mag
            a = self._apply_command_displacement(a, disp)
        return self._clamp_to_workspace(torch.clamp(a, low, high))

    def _before_control_step(self):
        if self.fixture_schedule is not None:
            self._schedule_steps += 1
            disp = self.fixture_schedule.displacement_m(self._schedule_steps)
            target = self._displaced(self._fx_base, self._fx_retreat_dir, disp)
            if not torch.equal(target, self._fx_target):
                self._fx_target = target
                self._fx_speed[:] = getattr(self.fixture_schedule, "speed_m_per_s")
                self._fixture_moving = True
            if self.field_fade is not None:
                self._field_gain_scale = self.field_fade.gain(self._schedule_steps)

    def _before_simulation_step(self):
        if not self._fixture_moving:
            return
        dt = 1.0 / self.sim_freq
        delta = self._fx_target - self._fx_current
        tdims = list(self.fixture_spec.parameterization.translation_dims)
        dist = torch.linalg.norm(delta[:, tdims], dim=-1)
        step = (self._fx_speed * dt / dist.clamp(min=1e-9)).clamp(max=1.0)
        self._fx_current = self._fx_current + delta * step[:, None]
        self._write_fixture_pose(torch.arange(self.num_envs, device=self.device), teleport=False)
        if bool((dist <= self._fx_speed * dt).all()):
            self._fx_current = self._fx_target.clone()
            self._fixture_moving = False

    def _after_simulation_step(self):
        super()._after_simulation_step()
        for hook in tuple(self._physics_step_hooks):  # a copy: a hook may remove itself
            hook(self)

    @property
    def physics_step_hooks(self) -> tuple[Callable[["FixtureTaskEnv"], None], ...]:
        """The callbacks run after every physics step (``add_physics_step_hook``), in the order they were added."""
        return tuple(self._physics_step_hooks)

    def add_physics_step_hook(self, hook: Callable[["FixtureTaskEnv"], None]) -> None:
        """Call ``hook(env)`` after every physics step (``sim_freq / control_freq`` times per ``step``), after the
        task's own work, until ``remove_physics_step_hook``. It reads the env's batched tensors (all envs at once);
        ``physics_step_hook`` is the same as a context manager."""
        if not callable(hook):
            raise TypeError(f"a physics-step hook must be callable as hook(env), got {hook!r}")
        if any(h is hook for h in self._physics_step_hooks):
            raise ValueError(f"physics-step hook {hook!r} is already added; add it once (remove_physics_step_hook "
                             "removes one entry)")
        self._physics_step_hooks.append(hook)

    def remove_physics_step_hook(self, hook: Callable[["FixtureTaskEnv"], None]) -> None:
        """Stop calling ``hook``; ValueError if it was not added."""
        for i, h in enumerate(self._physics_step_hooks):
            if h is hook:
                del self._physics_step_hooks[i]
                return
        raise ValueError(f"physics-step hook {hook!r} is not added; added: {self._physics_step_hooks!r}")

    @contextlib.contextmanager
    def physics_step_hook(self, hook: Callable[["FixtureTaskEnv"], None]) -> Iterator[None]:
        """``with env.physics_step_hook(hook): ...``: ``hook(env)`` after every physics step inside the block, removed
        on leaving it, also when the block raises."""
        self.add_physics_step_hook(hook)
        try:
            yield
        finally:
            self.remove_physics_step_hook(hook)

    @property
    def schedule_steps(self) -> torch.Tensor:
        """Control steps counted by the fixture schedule (they span episodes)."""
        return self._schedule_steps.clone()

    def set_schedule_steps(self, steps) -> None:
        """Restore the schedule's step counter (a resumed training run)."""
        self._schedule_steps[:] = torch.as_tensor(steps, dtype=torch.int64, device=self.device)

    # ------------------------------------------------------------------------------------------ #
    # Evaluation, reward, observations
    # ------------------------------------------------------------------------------------------ #
    def evaluate(self):
        info = self._evaluate_task()
        far = info["reference_distance"] > FAR_DISTANCE_M
        info["far"] = far
        info["fail"] = far & torch.tensor(self.terminate_when_far, device=self.device)
        info["fixture_present"] = self._fx_present.clone()
        info["field_active"] = self._field_on.clone()
        info["field_magnitude"] = self._field_magnitude.clone()
        info[f"{self.reference_name}_pos_true"] = self._ref_origin.clone()
        info["fixture_mode"] = self._fx_mode_label
        return info

    def compute_sparse_reward(self, obs: Any, action: torch.Tensor, info: dict):
        r = torch.where(info["far"], torch.full_like(info["reference_distance"], FAR_REWARD), self._sparse_shaping(info))
        return torch.where(info["success"], torch.full_like(r, SUCCESS_REWARD), r)

    def _observed_scaffold(self) -> tuple[torch.Tensor, torch.Tensor]:
        """What the state's ``fixture_pose`` / ``fixture_present`` report: the constraint the task gives the policy.
        Where the potential field acts (gain > 0) it is the field's pose, the virtual fixture standing in for the
        physical one (the removal curriculum's ``+pf``: the state stays as it was while the wall retreats, as
        the field stays); else the physical fixture's pose where it is present; else absent (pose zeros).
        Why: a state policy trained with one placement saw these entries constant, so any change is far outside
        what it was trained on (its observation normalizer scales a 1 cm move to its clip value); reporting the
        scaffold keeps the comparison the paper makes, of the physics with and without the field."""
        field = self._field_on
        if self._field_gain_scale is not None:
            field = field & (self._field_gain_scale > 0)
        physical = torch.where(self._fx_present[:, None], self._fx_current, torch.zeros_like(self._fx_current))
        return torch.where(field[:, None], self._field_pose, physical), field | self._fx_present

    def _get_obs_extra(self, info: dict):
        scaffold_pose, scaffold_present = self._observed_scaffold()
        obs = dict(
            tcp_pose=self.agent.tcp.pose.raw_pose,
            **{f"{self.reference_name}_pos_estimate": self._ref_estimate.clone()},
            fixture_pose=scaffold_pose,
            fixture_present=scaffold_present.float()[:, None],
        )
        obs.update(self._task_obs_extra(info))
        if self.obs_mode == "state_dict":
            # Privileged truth, named as such; never part of the flat "state" vector.
            obs[f"{self.reference_name}_pos_true"] = self._ref_origin.clone()
            obs.update(self._task_privileged_extra(info))
        return obs

    def _task_obs_extra(self, info: dict) -> dict:
        return {}

    def _task_privileged_extra(self, info: dict) -> dict:
        return {}

    # ------------------------------------------------------------------------------------------ #
    # State round trip
    # ------------------------------------------------------------------------------------------ #
    _TASK_STATE = ("_fx_present", "_fx_base", "_fx_current", "_fx_target", "_fx_speed", "_fx_retreat_dir", "_field_on",
                   "_field_pose", "_ref_estimate", "_ref_origin", "_schedule_steps", "_fx_mode")

    def get_state_dict(self):
        state = super().get_state_dict()
        state["fixture_bench"] = {k.lstrip("_"): getattr(self, k).clone() for k in self._TASK_STATE}
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor = None):
        task = state.get("fixture_bench")
        sim_state = {k: v for k, v in state.items() if k != "fixture_bench"}
        super().set_state_dict(sim_state, env_idx)
        if task is not None:
            idx = slice(None) if env_idx is None else env_idx
            for k in self._TASK_STATE:
                getattr(self, k)[idx] = common.to_tensor(task[k.lstrip("_")], device=self.device).to(getattr(self, k).dtype)
            self._fixture_moving = not torch.equal(self._fx_current, self._fx_target)
            self._update_mode_label()

    # ------------------------------------------------------------------------------------------ #
    # The outer loop's context
    # ------------------------------------------------------------------------------------------ #
    def _context_hidden_bodies(self) -> list:
        """Render bodies hidden from the context image: the robot, the fixture, and the task's held object."""
        bodies = []
        for link in self.agent.robot.links:
            bodies.extend(obj.entity for obj in link._objs)
        bodies.extend(self.fixture._objs)
        for actor in self._context_hidden_actors():
            bodies.extend(actor._objs)
        return bodies

    def _context_hidden_actors(self) -> list:
        return []

    @property
    def held_actor(self):
        """The object the robot holds (the peg, the wrench, the battery): the one actor the context image hides
        besides the robot and the fixture."""
        actors = self._context_hidden_actors()
        if len(actors) != 1:
            raise RuntimeError(f"{type(self).__name__} names {len(actors)} held objects in _context_hidden_actors(); "
                               "held_actor needs exactly one")
        return actors[0]

    def fixture_context(self, show_fixture: bool = False) -> torch.Tensor:
        """The outer loop's context: a top-down depth image of the scene without the fixture (``show_fixture``:
        with it), the robot or the held object, float32 metres, ``(num_envs, 60, 80)``, rendered now (the first
        render in a process takes seconds; later ones tens of milliseconds on lavapipe)."""
        if self.gpu_sim_enabled:
            raise RuntimeError(
                "fixture_context() renders with the CPU scene's visibility switches; on the GPU backend build a "
                "physx_cpu env with the same layout_seed to render contexts"
            )
        entities = self._context_hidden_bodies()
        if show_fixture:
            shown = {id(e) for e in self.fixture._objs}
            entities = [e for e in entities if id(e) not in shown]
        comps = [e.find_component_by_type(sapien.render.RenderBodyComponent) for e in entities]
        comps = [c for c in comps if c is not None]
        old = [c.visibility for c in comps]
        try:
            for c in comps:
                c.visibility = 0.0
            self.scene.update_render(update_sensors=False, update_human_render_cameras=False)
            self._context_cam.capture()
            obs = self._context_cam.get_obs(rgb=False, depth=True, segmentation=False, position=False)
        finally:
            for c, v in zip(comps, old):
                c.visibility = v
        depth = obs["depth"][..., 0].to(torch.float32) / 1000.0  # int16 millimetres -> metres
        return depth

    def infer_fixture_geometry(self, min_height_m: float = 0.002) -> torch.Tensor:
        """The box fixture's half extents (local x, y, z; metres, ``(num_envs, 3)``) as the context camera sees
        them: the pixels the placed fixture brings nearer the camera than the empty scene (by more than
        ``min_height_m``), back-projected to the world; of those the top face (within ``min_height_m`` of the
        highest), in the fixture's frame at its pose, gives x and y (plus half a pixel's footprint each side), and
        its height over the surface beneath gives z. The paper infers the field's geometry so (Section IV-C). A
        pixel covers ``coverage_x_m / 80`` (2.5 mm for the peg task): that is the accuracy to expect."""
        if not bool(self._fx_present.all()):
            raise ValueError("infer_fixture_geometry needs the physical fixture placed in every env")
        with_fx, without = self.fixture_context(show_fixture=True), self.fixture_context()
        params = self._context_cam.get_params()
        K, ext = params["intrinsic_cv"].to(with_fx), params["extrinsic_cv"].to(with_fx)
        n, h, w = with_fx.shape
        v, u = torch.meshgrid(torch.arange(h, dtype=with_fx.dtype), torch.arange(w, dtype=with_fx.dtype), indexing="ij")
        pix = torch.stack([u + 0.5, v + 0.5, torch.ones_like(u)], -1).reshape(1, -1, 3)  # pixel centres

        def world(depth):  # (n, h*w, 3)
            rays = pix @ torch.linalg.inv(K).transpose(1, 2)
            cam = rays * depth.reshape(n, -1, 1)
            R, t = ext[:, :, :3], ext[:, :, 3]
            return (cam - t[:, None, :]) @ R  # R^T (p - t)

        pw, pe = world(with_fx), world(without)
        pos, quat = self._fixture_world_pose(self._fx_current, slice(None))
        yaw = quat_to_yaw(quat)
        out = torch.zeros(n, 3, dtype=with_fx.dtype)
        for i in range(n):  # a per-env mask of different sizes; a perception step run once, not per control step
            on = (pw[i, :, 2] - pe[i, :, 2]) > min_height_m
            if int(on.sum()) < 3:
                raise RuntimeError(f"env {i}: the context camera does not see the fixture ({int(on.sum())} pixels)")
            top = on & (pw[i, :, 2] > pw[i, on, 2].max() - min_height_m)
            local = rotate_z((pw[i, top] - pos[i].to(pw)).unsqueeze(0), -yaw[i : i + 1].to(pw))[0]
            pixel = float(without[i].max()) / float(K[i, 0, 0])  # the footprint of one pixel on the table
            out[i, 0] = (local[:, 0].max() - local[:, 0].min() + pixel) / 2
            out[i, 1] = (local[:, 1].max() - local[:, 1].min() + pixel) / 2
            out[i, 2] = (pw[i, top, 2].mean() - pe[i, top, 2].mean()) / 2
        return out.to(self.device)


def default_control_mode_record(env_id: str) -> dict:
    """``control_mode_record`` of an env of the task ``env_id`` made without a ``control_mode``, known without making
    one (the outer loop's inner loops make theirs in worker processes and never pass a mode)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    cls = REGISTERED_ENVS[env_id].cls
    return {"control_mode": cls.default_control_mode,
            "control_mode_supported": cls.default_control_mode in cls.supported_control_modes}


def _check_backend_kwargs(kwargs: dict) -> None:
    """``num_envs`` and ``sim_backend`` as ManiSkill takes them, checked before it builds anything (its own errors
    are an IndexError and a KeyError from deep inside)."""
    n = kwargs.get("num_envs", 1)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {n!r}")
    backend = kwargs.get("sim_backend", "auto")
    name, sep, device = backend.partition(":") if isinstance(backend, str) else (None, "", "")
    if name not in SIM_BACKENDS or (sep and not (name in ("gpu", "cuda", "physx_cuda") and device.isdigit())):
        raise ValueError(f"unknown sim_backend {backend!r}; allowed: {', '.join(SIM_BACKENDS)} (the CUDA ones with an "
                         "optional device index, e.g. 'physx_cuda:0')")
    if name in ("cpu", "physx_cpu") and n > 1:
        raise ValueError(f"sim_backend={backend!r} simulates one env per process, got num_envs={n}; use a CUDA backend or "
                         "fixture_bench.vector.vec_env.make_vec_env(backend='cpu'), one worker process per env")


def _sim_freq(kwargs: dict, default: int) -> int:
    """The physics rate ManiSkill will run at: the ``sim_config`` kwarg's ``sim_freq`` over the task config's."""
    sc = kwargs.get("sim_config")
    if isinstance(sc, SimConfig):
        return sc.sim_freq
    return sc.get("sim_freq", default) if isinstance(sc, dict) else default
