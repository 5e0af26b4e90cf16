"""Fixture primitives shared by every task: geometry, named pose spaces, frames, the kinematic builder,
pose validation, overlap checks, and the schedules that move a fixture during training (removal).

Nothing here knows about a particular task or about learning. Every function takes batches:
poses are ``(num_envs, d)`` torch tensors, and no function loops over environments.

Frames
------
The **task frame** has its origin at the task's reference point (for peg insertion: the centre of the
hole's opening) and axes parallel to the world's, so a pose that is optimal stays optimal when the
hole moves. The **table frame** has its origin at the reference point's *nominal* (un-randomized)
position; the outer loop picks poses in it, because its context image is what tells it where the hole is.
Only the translational components differ between the two frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import gymnasium as gym
import numpy as np
import sapien
import torch

FRAMES = ("task", "table")


# --------------------------------------------------------------------------------------------- #
# Geometry
# --------------------------------------------------------------------------------------------- #
@dataclass(frozen=True)
class BoxGeometry:
    """A box fixture (a wall, a support block, a bar)."""

    half_size_m: tuple[float, float, float]
    """Half extents along the fixture's local x, y, z axes, metres."""

    def add_to_builder(self, builder, material) -> None:
        builder.add_box_collision(half_size=self.half_size_m)
        builder.add_box_visual(half_size=self.half_size_m, material=material)

    def signed_distance(self, points_local: torch.Tensor) -> torch.Tensor:
        """Signed distance (metres, negative inside) of points given in the fixture's local frame,
        shape ``(..., 3)`` -> ``(...)``."""
        half = torch.as_tensor(self.half_size_m, dtype=points_local.dtype, device=points_local.device)
        q = points_local.abs() - half
        outside = torch.linalg.norm(q.clamp(min=0.0), dim=-1)
        # amax, not max(dim=-1): on CPU torch, max over a size-3 inner dim takes a ~0.1-0.5 ms parallel path.
        inside = q.amax(dim=-1).clamp(max=0.0)
        return outside + inside

    def footprint_corners(self) -> np.ndarray:
        """The four corners of the footprint in the local xy plane, ``(4, 2)``."""
        hx, hy, _ = self.half_size_m
        return np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]], dtype=np.float64)


# --------------------------------------------------------------------------------------------- #
# Pose parameterisations: how a pose vector becomes a SAPIEN pose
# --------------------------------------------------------------------------------------------- #
class PoseParameterization(Protocol):
    names: tuple[str, ...]
    units: tuple[str, ...]
    translation_dims: tuple[int, ...]
    """Indices of the components that are translations along world x, y, z (in that order)."""

    def to_position_yaw(self, poses: torch.Tensor, z_default: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ...


@dataclass(frozen=True)
class PlanarXYYaw:
    """(x, y, θ): a position in the horizontal plane and a yaw about the vertical axis; the height is the
    task's (e.g. standing on a surface)."""

    names: tuple[str, ...] = ("x", "y", "theta")
    units: tuple[str, ...] = ("m", "m", "rad")
    translation_dims: tuple[int, ...] = (0, 1)

    def to_position_yaw(self, poses, z_default):
        pos = torch.stack([poses[:, 0], poses[:, 1], z_default.expand(poses.shape[0])], dim=-1)
        return pos, poses[:, 2]


@dataclass(frozen=True)
class TranslationXYZ:
    """(x, y, z): a position, the fixture's orientation fixed (yaw 0). The position names the fixture's centre,
    or with ``center_below_m`` the point that far above it (a support's top face: its half height)."""

    names: tuple[str, ...] = ("x", "y", "z")
    units: tuple[str, ...] = ("m", "m", "m")
    translation_dims: tuple[int, ...] = (0, 1, 2)
    center_below_m: float = 0.0
    """How far the fixture's centre lies below the point the pose names, metres."""

    def to_position_yaw(self, poses, z_default):
        pos = poses[:, :3]
        if self.center_below_m != 0.0:
            pos = pos - torch.tensor([0.0, 0.0, self.center_below_m], dtype=poses.dtype, device=poses.device)
        return pos, torch.zeros_like(poses[:, 0])


def yaw_to_quat(yaw: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions of rotations about world z, ``(n,)`` -> ``(n, 4)``."""
    half = 0.5 * yaw
    zeros = torch.zeros_like(yaw)
    return torch.stack([torch.cos(half), zeros, zeros, torch.sin(half)], dim=-1)


def rotate_z(v: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``(n, ..., 3)`` about z by ``yaw`` ``(n,)``."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    shape = (-1,) + (1,) * (v.dim() - 2)
    c, s = c.view(shape), s.view(shape)
    x = c * v[..., 0] - s * v[..., 1]
    y = s * v[..., 0] + c * v[..., 1]
    return torch.stack([x, y, v[..., 2]], dim=-1)


# --------------------------------------------------------------------------------------------- #
# Pose spaces and the spec
# --------------------------------------------------------------------------------------------- #
@dataclass(frozen=True)
class PoseSpace:
    """A named box of fixture poses."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @property
    def dim(self) -> int:
        return len(self.names)

    def box(self) -> gym.spaces.Box:
        return gym.spaces.Box(np.asarray(self.low, np.float32), np.asarray(self.high, np.float32), dtype=np.float32)

    def describe(self) -> str:
        return ", ".join(f"{n} in [{lo:g}, {hi:g}] {u}" for n, u, lo, hi in zip(self.names, self.units, self.low, self.high))


@dataclass(frozen=True)
class FixtureSpec:
    """Everything about a fixture that does not depend on the episode."""

    geometry: BoxGeometry
    parameterization: PlanarXYYaw | TranslationXYZ
    task_low: tuple[float, ...]
    """Lower bounds of the pose space in the task frame (units of ``parameterization``)."""
    task_high: tuple[float, ...]
    """Upper bounds of the pose space in the task frame."""
    table_margin_m: tuple[float, ...]
    """How far the task frame's origin can sit from the table frame's, per translation dim (metres);
    the table-frame pose space is the task-frame one widened by it."""
    z_rest_m: float = 0.0
    """Height of the fixture's centre in the task frame for parameterisations without z (metres)."""

    def pose_space(self, frame: str = "task") -> PoseSpace:
        check_frame(frame)
        low, high = list(self.task_low), list(self.task_high)
        if frame == "table":
            for i, m in zip(self.parameterization.translation_dims, self.table_margin_m):
                low[i] -= m
                high[i] += m
        p = self.parameterization
        return PoseSpace(p.names, p.units, tuple(low), tuple(high))

    def to_world(self, poses_task: torch.Tensor, origin_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Task-frame poses ``(n, d)`` and task origins ``(n, 3)`` -> world positions ``(n, 3)`` and wxyz
        quaternions ``(n, 4)`` of the fixture's centre."""
        z = torch.as_tensor(self.z_rest_m, dtype=poses_task.dtype, device=poses_task.device)
        pos, yaw = self.parameterization.to_position_yaw(poses_task, z)
        return pos + origin_world, yaw_to_quat(yaw)

    def convert_frame(self, poses: torch.Tensor, origin_offset: torch.Tensor, src: str, dst: str) -> torch.Tensor:
        """Convert poses between frames. ``origin_offset`` ``(n, 3)`` is the task origin minus the table origin."""
        check_frame(src)
        check_frame(dst)
        if src == dst:
            return poses
        sign = 1.0 if (src, dst) == ("task", "table") else -1.0
        out = poses.clone()
        for k, i in enumerate(self.parameterization.translation_dims):
            out[:, i] = out[:, i] + sign * origin_offset[:, k]
        return out

    def signed_distance_world(self, points: torch.Tensor, fixture_pos: torch.Tensor, fixture_quat: torch.Tensor) -> torch.Tensor:
        """Signed distance of world points ``(n, p, 3)`` to each env's fixture (centre ``(n, 3)``, yaw-only
        quaternion ``(n, 4)``) -> ``(n, p)``."""
        yaw = quat_to_yaw(fixture_quat)
        local = rotate_z(points - fixture_pos[:, None, :], -yaw)
        return self.geometry.signed_distance(local)


def quat_to_yaw(q: torch.Tensor) -> torch.Tensor:
    """Yaw of wxyz quaternions that rotate about z only."""
    return 2.0 * torch.atan2(q[:, 3], q[:, 0])


def check_frame(frame: str) -> None:
    if frame not in FRAMES:
        raise ValueError(f"unknown fixture frame {frame!r}; allowed: {', '.join(FRAMES)}")


# --------------------------------------------------------------------------------------------- #
# Validation
# --------------------------------------------------------------------------------------------- #
def as_pose_batch(poses, n: int, space: PoseSpace, device, what: str = "fixture_pose") -> torch.Tensor:
    """Turn one pose ``(d,)`` or a batch ``(n, d)`` into a float32 ``(n, d)`` tensor, or raise ``ValueError``
    naming the bad value and what is allowed (shape, finiteness, bounds)."""
    try:
        t = torch.as_tensor(np.asarray(poses.cpu() if isinstance(poses, torch.Tensor) else poses, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be numeric, got {poses!r}") from e
    given_shape = tuple(t.shape)  # reported as given, not as expanded below
    if t.dim() == 1:
        t = t[None].expand(n, -1)
    if t.dim() != 2 or t.shape[1] != space.dim or t.shape[0] != n:
        raise ValueError(
            f"{what} must have shape ({space.dim},) or ({n}, {space.dim}) for ({', '.join(space.names)}), "
            f"got shape {given_shape}"
        )
    finite = torch.isfinite(t)
    if not bool(finite.all()):
        bad = t[~finite.all(dim=1)][0].tolist()
        raise ValueError(f"{what} contains NaN or inf: {bad}")
    # the bounds as given or as the float32 Box the env advertises rounds them (float32 pi/2 is 4e-8 above
    # pi/2): a pose read from the env's own space is inside it
    low64, high64 = torch.as_tensor(space.low, dtype=t.dtype), torch.as_tensor(space.high, dtype=t.dtype)
    low = torch.minimum(low64, low64.float().to(t.dtype))
    high = torch.maximum(high64, high64.float().to(t.dtype))
    out = (t < low - 1e-9) | (t > high + 1e-9)
    if bool(out.any()):
        row, col = [int(i) for i in torch.nonzero(out)[0]]
        raise ValueError(
            f"{what} {space.names[col]}={float(t[row, col]):.6g} {space.units[col]} is outside the pose space "
            f"[{space.low[col]:g}, {space.high[col]:g}] (env {row}); pose space: {space.describe()}"
        )
    return t.to(device=device, dtype=torch.float32)


def footprint_inside_rect(
    spec: FixtureSpec, pos_xy: torch.Tensor, yaw: torch.Tensor, rect_center_xy: torch.Tensor, rect_half_xy: torch.Tensor, tol_m: float = 1e-6
) -> torch.Tensor:
    """Whether each fixture's footprint lies within an axis-aligned rectangle (e.g. the box's top face),
    batched: ``(n,)`` bools."""
    corners = torch.as_tensor(spec.geometry.footprint_corners(), dtype=pos_xy.dtype, device=pos_xy.device)
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    wx = pos_xy[:, None, 0] + c * corners[None, :, 0] - s * corners[None, :, 1]
    wy = pos_xy[:, None, 1] + s * corners[None, :, 0] + c * corners[None, :, 1]
    dx = (wx - rect_center_xy[:, None, 0]).abs() <= rect_half_xy[:, None, 0] + tol_m
    dy = (wy - rect_center_xy[:, None, 1]).abs() <= rect_half_xy[:, None, 1] + tol_m
    return (dx & dy).all(dim=1)


def boxes_overlap_sat(
    pos_a: torch.Tensor, yaw_a: torch.Tensor, half_a: torch.Tensor, pos_b: torch.Tensor, yaw_b: torch.Tensor, half_b: torch.Tensor, tol_m: float = 1e-4
) -> torch.Tensor:
    """Whether yaw-rotated boxes overlap by more than ``tol_m`` (touching is allowed), batched over ``n``.

    Separating-axis test with the 2 + 2 horizontal face normals and the vertical axis (exact for boxes that
    rotate about z only). ``half_*`` are ``(n, 3)`` or ``(3,)``.
    """
    half_a = half_a.expand(pos_a.shape[0], 3)
    half_b = half_b.expand(pos_b.shape[0], 3)
    d = pos_b - pos_a
    sep = (d[:, 2].abs() - (half_a[:, 2] + half_b[:, 2])) >= -tol_m
    for yaw in (yaw_a, yaw_b):
        for axis in (torch.stack([torch.cos(yaw), torch.sin(yaw)], -1), torch.stack([-torch.sin(yaw), torch.cos(yaw)], -1)):
            ra = _box_radius_on_axis(axis, yaw_a, half_a)
            rb = _box_radius_on_axis(axis, yaw_b, half_b)
            dist = (d[:, :2] * axis).sum(-1).abs()
            sep = sep | (dist - (ra + rb) >= -tol_m)
    return ~sep


def _box_radius_on_axis(axis: torch.Tensor, yaw: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    ux = torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)
    uy = torch.stack([-torch.sin(yaw), torch.cos(yaw)], -1)
    return half[:, 0] * (axis * ux).sum(-1).abs() + half[:, 1] * (axis * uy).sum(-1).abs()


# --------------------------------------------------------------------------------------------- #
# Builder
# --------------------------------------------------------------------------------------------- #
FIXTURE_COLOR = (0.85, 0.15, 0.15, 1.0)  # the paper draws fixtures red
PARKED_POSITION = (0.0, 0.0, -5.0)
"""Where an absent fixture waits: under the table, where nothing dynamic can reach it (a kinematic body
never collides with the static table or ground)."""


def build_fixture(scene, spec: FixtureSpec, name: str, color: Sequence[float] = FIXTURE_COLOR):
    """Build the fixture once, as a kinematic actor parked out of reach; tasks place it per episode."""
    builder = scene.create_actor_builder()
    material = sapien.render.RenderMaterial(base_color=list(color), roughness=0.6)
    spec.geometry.add_to_builder(builder, material)
    builder.initial_pose = sapien.Pose(p=list(PARKED_POSITION))
    return builder.build_kinematic(name=name)


# --------------------------------------------------------------------------------------------- #
# Schedules that move a fixture (the removal curriculum)
# --------------------------------------------------------------------------------------------- #
class FixtureSchedule(Protocol):
    def displacement_m(self, env_steps: torch.Tensor) -> torch.Tensor:
        """Distance (metres) the fixture has moved away from its original pose after ``env_steps`` control
        steps, ``(n,)`` -> ``(n,)``."""
        ...


@dataclass(frozen=True)
class StepwiseRetreat:
    """Move the fixture horizontally away from the task origin by ``step_m`` every ``interval_steps`` control
    steps, until ``max_distance_m`` (the paper: 1 cm every 2k steps). Each step is travelled smoothly at
    ``speed_m_per_s`` while the episode runs, so the fixture pushes what it meets instead of teleporting."""

    step_m: float = 0.01
    """Distance added at each interval, metres."""
    interval_steps: int = 2000
    """Control steps between two moves."""
    max_distance_m: float = 0.10
    """Total distance after which the fixture stops (out of the task's reach), metres."""
    speed_m_per_s: float = 0.02
    """Speed of the smooth motion toward each new distance, metres per second."""
    remove_at_end: bool = False
    """Take the fixture away at the first reset after it reached ``max_distance_m`` (parked, ``fixture_present``
    False in the observation and info; a potential field stays): the removal curriculum's "then training goes on
    without it", whose policies are evaluated with the fixture absent. False: it stays at ``max_distance_m``."""

    def __post_init__(self):
        if not isinstance(self.remove_at_end, bool):
            raise ValueError(f"StepwiseRetreat.remove_at_end must be a bool, got {self.remove_at_end!r}")
        for k in ("step_m", "max_distance_m", "speed_m_per_s"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"StepwiseRetreat.{k} must be a positive finite number, got {v!r}")
        if int(self.interval_steps) < 1:
            raise ValueError(f"StepwiseRetreat.interval_steps must be >= 1, got {self.interval_steps!r}")

    def displacement_m(self, env_steps: torch.Tensor) -> torch.Tensor:
        k = torch.div(env_steps, self.interval_steps, rounding_mode="floor").to(torch.float32)
        return torch.clamp(k * self.step_m, max=self.max_distance_m)

    def removed(self, env_steps: torch.Tensor) -> torch.Tensor:
        """Per env: the fixture is taken away now (``remove_at_end`` and the last retreat reached)."""
        return (self.displacement_m(env_steps) >= self.max_distance_m - 1e-9) & torch.tensor(self.remove_at_end, device=env_steps.device)
