"""FixtureWrench-v1's scripted policies (action: the TCP's target pose delta, ±1 = ±2 cm, ±0.1 rad) and its funnel plan."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import torch
from mani_skill.utils.geometry.rotation_conversions import matrix_to_axis_angle, quaternion_to_matrix

from fixture_bench.scripted.common import (ACTION_SCALE_M, ROT_SCALE_RAD, FunnelPlan, ee_action_limit_mm, noise_and_timing,
                                           register_task)

TURN_CENTERS = ("estimate", "grasp")


def _rot_z(theta: torch.Tensor) -> torch.Tensor:
    c, s, z, o = torch.cos(theta), torch.sin(theta), torch.zeros_like(theta), torch.ones_like(theta)
    return torch.stack([torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2)


@dataclass
class WrenchTurn:
    """The wrench's turn: carry the hand along a circle about a vertical axis through ``center`` while turning it
    by the same angle (clockwise from above, tightening), ``rate_deg`` per step up to ``final_deg``, holding the
    hand ``press_m`` below where it started (a slight press onto the support). Uses only what a policy sees.

    Centres: ``estimate`` (the noisy bolt estimate: the fixture probe) or ``grasp`` (the jaw where the hand's pose
    and the nominal grasp put it, ``grasp_distance_m`` ahead of the TCP along the hand's x: within the grasp's
    ±5 mm randomization of the truth along the handle, better than the estimate's 1 cm; the strongest no-fixture
    turn we have)."""

    num_envs: int
    device: str | torch.device = "cpu"
    center: str = "estimate"
    """One of ``TURN_CENTERS``."""
    press_m: float = 0.003
    """How far below its start the hand is held while turning, metres."""
    rate_deg: float = 1.5
    """Commanded turn per control step, degrees."""
    final_deg: float = 36.0
    """Total commanded turn, degrees (past the 30-degree success, to make up for lag)."""
    max_step_m: float = 0.01
    """Largest commanded translation per step and axis, metres."""
    grasp_distance_m: float = 0.13
    """The task's nominal distance from the TCP to the jaw's centre (``WrenchConfig.grasp_distance_m``)."""

    def __post_init__(self):
        if self.center not in TURN_CENTERS:
            raise ValueError(f"center must be one of {TURN_CENTERS}, got {self.center!r}")
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            self.t = torch.zeros(n, dtype=torch.long, device=dev)
            self.p0 = torch.zeros(n, 3, device=dev)
            self.r0 = torch.eye(3, device=dev).expand(n, 3, 3).clone()
            self.c = torch.zeros(n, 3, device=dev)
        self.t[mask] = 0

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        tcp = extra["tcp_pose"]
        p, r = tcp[:, :3], quaternion_to_matrix(tcp[:, 3:])
        start = self.t == 0
        if self.center == "estimate":
            centre = extra["bolt_pos_estimate"]
        else:
            ahead = torch.tensor([self.grasp_distance_m, 0.0, 0.0], device=p.device)
            centre = p + (r @ ahead[:, None])[..., 0]
        self.p0 = torch.where(start[:, None], p, self.p0)
        self.r0 = torch.where(start[:, None, None], r, self.r0)
        self.c = torch.where(start[:, None], centre, self.c)
        self.t = self.t + 1
        theta = (self.t.float() * math.radians(self.rate_deg)).clamp(max=math.radians(self.final_deg))
        turn = _rot_z(-theta)
        arm = self.p0 - self.c
        arm[:, 2] = 0
        target = self.c + (turn @ arm[..., None])[..., 0]
        target[:, 2] = self.p0[:, 2] - self.press_m
        rot_err = matrix_to_axis_angle(turn @ self.r0 @ r.transpose(-1, -2))
        move = (target - p).clamp(-self.max_step_m, self.max_step_m) / ACTION_SCALE_M
        return torch.cat([move, (rot_err / ROT_SCALE_RAD).clamp(-1, 1)], -1)


WRENCH_POLICIES = {
    "turn_about_estimate": partial(WrenchTurn, center="estimate"),
    "turn_about_grasp": partial(WrenchTurn, center="grasp"),
    # without a support, pressing down only pushes the jaw down the head: hold the hand level instead
    "turn_about_grasp_level": partial(WrenchTurn, center="grasp", press_m=0.0),
}


def funnel_parameters(env) -> dict:
    base = env.unwrapped
    c = base.cfg
    return {
        "head_height_mm": c.head_height_m * 1000,
        "wrench_thickness_mm": c.wrench_thickness_m * 1000,
        "jaw_clearance_mm": c.jaw_clearance_m * 1000,
        "bolt_damping_nms": c.bolt_damping_nms,
        "grasp_distance_mm": c.grasp_distance_m * 1000,
        "support_half_size_mm": [h * 1000 for h in c.support_half_size_m],
        "gripper_stiffness": base.agent.gripper_stiffness,
        "ee_action_limit_mm": ee_action_limit_mm(env),
        "wrench_friction": c.wrench_friction,
        "bolt_friction": c.bolt_friction,
    } | noise_and_timing(env)


FUNNEL_PLAN = FunnelPlan(
    probe="turn_about_estimate",
    searches=("turn_about_grasp", "turn_about_grasp_level"),
    extra_runs=(("turn_about_grasp", "optimal"),),
    targets={"probe_optimal_min": 0.80, "probe_blocking_max": 0.10, "best_search_none_max": 0.30,
             "probe_minus_best_search_min": 0.40},
    parameters=funnel_parameters,
    results_subdir="funnel_wrench",
    table="funnel_wrench.md",
)
"""The wrench's funnel evidence: the turn about the noisy bolt estimate, pressing onto the support, against turns
about the jaw where the hand's pose and the nominal grasp put it, level or pressing."""
register_task("FixtureWrench-v1", WRENCH_POLICIES, FUNNEL_PLAN)
