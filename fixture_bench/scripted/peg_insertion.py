"""FixturePegInsertion-v2's scripted policies (action: the TCP's target delta, ±1 = ±2 cm) and its funnel plan."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import torch

from fixture_bench.scene.impedance import FRANKA_TRANSLATIONAL_STIFFNESS
from fixture_bench.scripted.common import (ACTION_SCALE_M, FunnelPlan, commanded_target, ee_action_limit_mm,
                                           noise_and_timing, push_down, register_task, toward)

_APPROACH = (1.0, 0.0)
"""The peg task's approach direction in the world's horizontal plane (FixturePegInsertionEnv.approach_dir_xy)."""


@dataclass
class PegWallProbe:
    """The fixture probe for peg insertion: move the peg tip 3 sigma (6 cm) short of the estimate on the
    approach side, just above the box top; slide toward and past the estimate; stop as soon as the peg stops
    advancing (the wall); then push straight down while circling the hand by 1 mm: the wall has pinned the
    along-approach error, the hole's chamfer centres the peg across (the across error, 20 times smaller, is
    within its reach) and the small circle frees a peg that catches in the 0.3 mm bore. The slide hovers, so
    the peg is never dragged over the box top and arrives upright in the grasp. Uses only the noisy estimate
    and proprioception."""

    num_envs: int
    device: str | torch.device = "cpu"
    start_back_m: float = 0.06
    """How far before the estimate (along the approach) the slide starts: 3 sigma of the task's default
    along-approach error (2 cm)."""
    hover_m: float = 0.005
    """Height of the peg tip above the estimated box top while sliding."""
    slide_step_m: float = 0.005
    """Commanded advance per control step while sliding (the arm covers ~40% of it per step). Faster slides hit
    the wall harder and tilt the peg in the grasp (40 seeds: 6 mm 0.75, 5 mm 0.90, 4 mm 0.83)."""
    max_past_m: float = 0.06
    """The slide gives up this far past the estimate."""
    stall_m: float = 0.0006
    """An advance smaller than this over one step counts as a stall."""
    stall_steps: int = 2
    """Consecutive stalled steps that end the slide."""
    push_step_m: float = 0.01
    """Commanded descent per step while pushing down."""
    insert_wiggle_m: float = 0.001
    """While pushing down, circle the hand with this radius (frees a jammed peg); 0: x-y left compliant."""
    insert_wiggle_period_steps: int = 4
    """Control steps per circle of that wiggle."""

    def __post_init__(self):
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            self.phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.stalls = torch.zeros(n, dtype=torch.long, device=dev)
            self.prev_tip = torch.zeros(n, 3, device=dev)
            self.phase_steps = torch.zeros(n, dtype=torch.long, device=dev)
        self.phase[mask] = 0
        self.stalls[mask] = 0
        self.phase_steps[mask] = 0
        self.prev_tip[mask] = 1e3

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        dev = tip.device
        ax, ay = _APPROACH
        along = torch.tensor([ax, ay], device=dev)
        across = torch.tensor([-ay, ax], device=dev)
        start = est + torch.tensor([-self.start_back_m * ax, -self.start_back_m * ay, self.hover_m], device=dev)
        # phase 0: go to the start point
        p0 = self.phase == 0
        at_start = p0 & (torch.linalg.norm(tip - start, dim=-1) < 0.003)
        a = toward(tip, start, 0.02)
        # phase 1: slide along the approach at the hover height, on the estimate's across line; watch for a stall
        p1 = self.phase == 1
        advance = ((tip[:, :2] - self.prev_tip[:, :2]) * along).sum(-1)
        self.stalls = torch.where(p1 & (advance < self.stall_m), self.stalls + 1, torch.zeros_like(self.stalls))
        rel = tip[:, :2] - est[:, :2]
        across_err = (rel * across).sum(-1, keepdim=True)
        slide_xy = along * self.slide_step_m - across * across_err.clamp(-0.01, 0.01)
        slide = torch.cat([slide_xy / ACTION_SCALE_M, toward(tip[:, 2:], start[:, 2:], 0.01)], -1)
        a = torch.where(p1[:, None], slide, a)
        ends = p1 & ((self.stalls >= self.stall_steps) | ((rel * along).sum(-1) > self.max_past_m))
        # phase 2: push straight down, x-y compliant
        p2 = self.phase == 2
        push = push_down(self.phase_steps, self.push_step_m, self.insert_wiggle_m, self.insert_wiggle_period_steps)
        a = torch.where(p2[:, None], push, a)
        advanced = at_start | ends
        self.phase = self.phase + advanced.long()
        self.phase_steps = torch.where(advanced, torch.zeros_like(self.phase_steps), self.phase_steps + 1)
        self.prev_tip = tip.clone()
        return a


SEARCH_PATTERNS = ("line", "wiggle", "spiral")


@dataclass
class PegPressSearch:
    """The no-fixture searches: touch down on the box top before the estimate and measure the surface's height
    by proprioception, then drag the peg under pressure along a search pattern around the estimate; as soon as
    the tip drops below the measured surface, hold x-y and push down.

    Patterns (in the estimate's frame; ``u`` along the approach, where the estimate is poor, ``v`` across):

    - ``line``: back and forth along the approach over ±``sweep_m`` (press-and-slide),
    - ``wiggle``: the line plus a sinusoid across of amplitude ``wiggle_m`` every ``wiggle_period_m`` of travel,
    - ``spiral``: an Archimedean spiral of pitch ``spiral_pitch_m``, stretched ``spiral_aspect`` times along
      the approach (the noise's shape), out to ``sweep_m``, then back in.
    """

    num_envs: int
    device: str | torch.device = "cpu"
    pattern: str = "line"
    """One of ``SEARCH_PATTERNS``."""
    sweep_m: float = 0.04
    """Reach of the pattern along the approach, around the estimate: 2 sigma of the default noise (at sigma
    1.5 cm it found the hole more often than 2.5 sigma over 40 seeds, 0.33 vs 0.25: shorter drags tilt the
    peg less)."""
    speed_m: float = 0.003
    """Path length advanced per control step along the pattern."""
    press_m: float = 0.004
    """How far below the measured surface the height target sits while dragging (the pressing force)."""
    drop_m: float = 0.0015
    """A tip this far below the measured surface means the peg found the hole."""
    wiggle_m: float = 0.002
    """Amplitude of the across-approach wiggle."""
    wiggle_period_m: float = 0.008
    """Travel along the approach per wiggle period."""
    spiral_pitch_m: float = 0.0015
    """Radial growth of the spiral per turn, across the approach."""
    spiral_aspect: float = 20.0
    """Stretch of the spiral along the approach (sigma_along / sigma_across by default)."""
    push_step_m: float = 0.01
    """Commanded descent per step once the hole is found."""
    insert_wiggle_m: float = 0.0
    """Once the hole is found, circle the hand with this radius while pushing down (frees a jammed peg); 0: x-y
    left compliant."""
    insert_wiggle_period_steps: int = 4
    """Control steps per circle of that wiggle."""

    def __post_init__(self):
        if self.pattern not in SEARCH_PATTERNS:
            raise ValueError(f"unknown search pattern {self.pattern!r}; allowed: {', '.join(SEARCH_PATTERNS)}")
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            self.phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.s = torch.zeros(n, device=dev)
            self.surface_z = torch.zeros(n, device=dev)
            self.prev_z = torch.zeros(n, device=dev)
            self.grasp_xy = torch.zeros(n, 2, device=dev)
            self.phase_steps = torch.zeros(n, dtype=torch.long, device=dev)
        self.phase[mask] = 0
        self.phase_steps[mask] = 0
        self.s[mask] = 0.0
        self.prev_z[mask] = 1e3

    def _pattern_uv(self, s: torch.Tensor) -> torch.Tensor:
        """Offsets (u, v) from the estimate at path parameter ``s`` (metres travelled)."""
        w = self.sweep_m
        if self.pattern in ("line", "wiggle"):
            # triangle wave from -w to +w and back
            period = 4 * w
            ph = torch.remainder(s, period)
            u = torch.where(ph < 2 * w, -w + ph, 3 * w - ph)
            v = torch.zeros_like(u)
            if self.pattern == "wiggle":
                v = self.wiggle_m * torch.sin(2 * math.pi * s / self.wiggle_period_m)
            return torch.stack([u, v], -1)
        # spiral: radius across r(theta) = pitch * theta / 2pi, path length ~ a * pitch * theta^2 / 4pi
        a, pitch = self.spiral_aspect, self.spiral_pitch_m
        r_max = w / a
        theta_max = 2 * math.pi * r_max / pitch
        s_max = 0.5 * pitch * theta_max**2 / (2 * math.pi) * (1 + a) / 2
        ph = torch.remainder(s, 2 * s_max)
        ph = torch.where(ph < s_max, ph, 2 * s_max - ph)
        theta = torch.sqrt(ph * 2 * 2 * math.pi / (pitch * (1 + a) / 2 + 1e-12))
        r = pitch * theta / (2 * math.pi)
        return torch.stack([a * r * torch.cos(theta), r * torch.sin(theta)], -1)

    def __call__(self, extra):
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        dev = tip.device
        n = tip.shape[0]
        a = torch.zeros(n, 3, device=dev)
        ax, ay = _APPROACH
        along = torch.tensor([ax, ay], device=dev)
        across = torch.tensor([-ay, ax], device=dev)
        uv0 = self._pattern_uv(torch.zeros(n, device=dev))
        start_xy = est[:, :2] + uv0[:, :1] * along + uv0[:, 1:] * across
        # phase 0: go above the pattern's start, 1 cm over the estimated top
        p0 = self.phase == 0
        above = torch.cat([start_xy, est[:, 2:] + 0.01], -1)
        a = torch.where(p0[:, None], toward(tip, above, 0.02), a)
        arrived = p0 & (torch.linalg.norm(tip - above, dim=-1) < 0.003)
        # phase 1: descend slowly until the tip stops descending: that height is the surface
        p1 = self.phase == 1
        down = torch.cat([toward(tip[:, :2], start_xy, 0.005), torch.full((n, 1), -0.003 / ACTION_SCALE_M, device=dev)], -1)
        a = torch.where(p1[:, None], down, a)
        landed = p1 & (self.phase_steps >= 3) & (self.prev_z - tip[:, 2] < 0.0003)
        self.surface_z = torch.where(landed, tip[:, 2], self.surface_z)
        # The drag steers the TCP, offset by the grasp as measured at touchdown: chasing the tip of a peg that
        # pivots in the grasp would pivot it further.
        tcp = extra["tcp_pose"][:, :3]
        self.grasp_xy = torch.where(landed[:, None], tcp[:, :2] - tip[:, :2], self.grasp_xy)
        # phase 2: drag along the pattern under pressure
        p2 = self.phase == 2
        self.s = torch.where(p2, self.s + self.speed_m, self.s)
        uv = self._pattern_uv(self.s)
        goal_xy = est[:, :2] + uv[:, :1] * along + uv[:, 1:] * across
        z_goal = (self.surface_z - self.press_m)[:, None]
        drag = torch.cat([toward(tcp[:, :2], goal_xy + self.grasp_xy, 2 * self.speed_m + 0.002), toward(tip[:, 2:], z_goal, 0.01)], -1)
        a = torch.where(p2[:, None], drag, a)
        dropped = p2 & (tip[:, 2] < self.surface_z - self.drop_m)
        # phase 3: found it: push straight down, x-y left compliant
        p3 = self.phase == 3
        push = push_down(self.phase_steps, self.push_step_m, self.insert_wiggle_m, self.insert_wiggle_period_steps)
        a = torch.where(p3[:, None], push, a)
        advanced = arrived | landed | dropped
        self.phase = self.phase + advanced.long()
        self.phase_steps = torch.where(advanced, torch.zeros_like(self.phase_steps), self.phase_steps + 1)
        self.prev_z = tip[:, 2].clone()
        return a


@dataclass
class PegDescendOnEstimate:
    """The naive no-fixture baseline: go above the estimate and push straight down."""

    num_envs: int
    device: str | torch.device = "cpu"

    def reset(self, mask=None):
        pass

    def __call__(self, extra):
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        above = est + torch.tensor([0.0, 0.0, 0.01], device=tip.device)
        xy_ok = torch.linalg.norm(tip[:, :2] - above[:, :2], dim=-1) < 0.002
        a = toward(tip, above, 0.02)
        down = a.clone()
        down[:, 2] = -0.01 / ACTION_SCALE_M  # 1 cm per step
        return torch.where(xy_ok[:, None], down, a)


# ---------------------------------------------------------------------------------------------------------------
# The same strategies written for an impedance mode's accumulated target (pd_ee_impedance_pos_held): every go-to
# move is measured from the commanded target (``commanded_target``: the setpoint the policy's own actions have
# accumulated), so it stops moving the target once the target is at the goal and lets the compliant hand settle
# there; every push (slide into the wall, touch down, push down into the bore) keeps accumulating, so the spring's
# force on the obstacle grows, up to the controller's bound on the target's lead. A stall (the wall, the surface)
# is a hand that stops advancing while the target leads it by more than free motion does (a hand still
# accelerating behind a moving target lags too, but advances).

IMPEDANCE_FREE_LAG_S = 2.0 / math.sqrt(FRANKA_TRANSLATIONAL_STIFFNESS)
"""D / K of the impedance modes' translation (libfranka's K = 150 N/m, D = 2 sqrt(K)), seconds: a hand following a
target that moves at v in free space lags it by v D / K once the damping force balances the spring."""
CONTROL_DT_S = 0.05
"""The tasks' control period (20 Hz), seconds."""
SETTLED_M = 0.001
"""A hand that moved less than this over one control step (2 cm/s) has come to rest at a go-to point."""


def _commanded_tip(extra) -> torch.Tensor:
    # the peg tip where the commanded target would put it: the target plus the TCP-to-tip offset of the grasp now
    return commanded_target(extra) + (extra["peg_tip_pos"] - extra["tcp_pose"][:, :3])


def _lead(extra) -> torch.Tensor:
    return commanded_target(extra) - extra["tcp_pose"][:, :3]


@dataclass
class PegWallProbeAccumulated(PegWallProbe):
    """``PegWallProbe`` for the accumulated target: the same phases (go 6 cm before the estimate, slide along the
    approach until the wall stops the peg, push down circling 1 mm). The go-to moves (to the start point; the slide's
    hover height and across line) are measured from the commanded target; the slide and the push accumulate. The
    slide's commanded advance is the IK probe's measured one (it covered ~40 % of its 5 mm command per step), so the
    peg meets the wall at the same speed; the slide ends when the peg advances less than ``stall_m`` per step while the
    target leads the hand along the approach by more than the free-motion lag, for ``stall_steps`` steps."""

    slide_step_m: float = 0.002
    """Advance of the target per control step while sliding: the IK probe's hand speed (40 % of its 5 mm)."""
    free_lag_s: float = IMPEDANCE_FREE_LAG_S
    """D / K of the controller (s): the lag of a hand following the slide in free space is this times its speed."""
    settled_m: float = SETTLED_M
    """Arrived at the start point: within 3 mm of it and moved less than this over the last step (the compliant
    hand passes the point on its overshoot; the stiff IK hand stops there)."""

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        cmd_tip = _commanded_tip(extra)
        dev = tip.device
        ax, ay = _APPROACH
        along = torch.tensor([ax, ay], device=dev)
        across = torch.tensor([-ay, ax], device=dev)
        start = est + torch.tensor([-self.start_back_m * ax, -self.start_back_m * ay, self.hover_m], device=dev)
        # phase 0: put the target at the start point; wait for the hand to come to rest there
        p0 = self.phase == 0
        still = torch.linalg.norm(tip - self.prev_tip, dim=-1) < self.settled_m
        at_start = p0 & (torch.linalg.norm(tip - start, dim=-1) < 0.003) & still
        a = toward(cmd_tip, start, 0.02)
        # phase 1: the target slides along the approach (accumulated), held on the hover height and the estimate's
        # across line (go-to from the target); a stall is the hand not advancing while the target pulls it on
        p1 = self.phase == 1
        advance = ((tip[:, :2] - self.prev_tip[:, :2]) * along).sum(-1)
        lead_along = (_lead(extra)[:, :2] * along).sum(-1)
        free_lag = self.free_lag_s * self.slide_step_m / CONTROL_DT_S
        blocked = (advance < self.stall_m) & (lead_along > free_lag)
        self.stalls = torch.where(p1 & blocked, self.stalls + 1, torch.zeros_like(self.stalls))
        rel = tip[:, :2] - est[:, :2]
        across_err = ((cmd_tip[:, :2] - est[:, :2]) * across).sum(-1, keepdim=True)
        slide_xy = along * self.slide_step_m - across * across_err.clamp(-0.01, 0.01)
        slide = torch.cat([slide_xy / ACTION_SCALE_M, toward(cmd_tip[:, 2:], start[:, 2:], 0.01)], -1)
        a = torch.where(p1[:, None], slide, a)
        ends = p1 & ((self.stalls >= self.stall_steps) | ((rel * along).sum(-1) > self.max_past_m))
        # phase 2: push straight down (accumulated), circling 1 mm; the target stays where the slide left it along
        # the approach, so the wall keeps the peg pinned
        p2 = self.phase == 2
        push = push_down(self.phase_steps, self.push_step_m, self.insert_wiggle_m, self.insert_wiggle_period_steps)
        a = torch.where(p2[:, None], push, a)
        advanced = at_start | ends
        self.phase = self.phase + advanced.long()
        self.phase_steps = torch.where(advanced, torch.zeros_like(self.phase_steps), self.phase_steps + 1)
        self.prev_tip = tip.clone()
        return a


IK_PRESS_FORCE_N = 11.7
"""Median force (N) with which the IK mode's ``press_line`` pressed the peg onto the box top while dragging (box on
peg, z; 384 drag steps of seeds 1000-1005, mean 18.5 N; docs/impedance.md has the script)."""


@dataclass
class PegPressSearchAccumulated(PegPressSearch):
    """``PegPressSearch`` for the accumulated target: the same phases and patterns. The go-to moves (above the
    start; the drag's x-y along the pattern; the press height) are measured from the commanded target; the
    touchdown and the final push accumulate. The touchdown ends when the tip stops descending while the target leads
    the hand downward by more than the free-motion lag. The press is a force: the height target sits
    ``press_force_n / K`` below the measured surface (``press_m`` of the IK search is a position under a stiff hand,
    a force only through the IK drives' stiffness)."""

    descend_step_m: float = 0.003
    """Descent of the target per control step while touching down (the IK search's 3 mm)."""
    press_force_n: float = 0.004 * FRANKA_TRANSLATIONAL_STIFFNESS
    """Pressing force while dragging, N: K x the IK search's 4 mm below the surface (0.6 N), a light press the
    compliant hand can drag (``press_line_firm_accum`` presses with the IK mode's measured 11.7 N)."""
    stiffness_n_m: float = FRANKA_TRANSLATIONAL_STIFFNESS
    """The controller's translational K (N/m), to turn the press force into the target's depth below the surface."""
    free_lag_s: float = IMPEDANCE_FREE_LAG_S
    """D / K of the controller (s)."""
    settled_m: float = SETTLED_M
    """Arrived above the start: within 3 mm of it and moved less than this over the last step."""

    def reset(self, mask: torch.Tensor | None = None):
        super().reset(mask)
        if mask is None:
            self.prev_tip = torch.full((self.num_envs, 3), 1e3, device=self.device)
        else:
            self.prev_tip[mask] = 1e3

    def __call__(self, extra):
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        cmd = commanded_target(extra)
        cmd_tip = _commanded_tip(extra)
        dev = tip.device
        n = tip.shape[0]
        a = torch.zeros(n, 3, device=dev)
        ax, ay = _APPROACH
        along = torch.tensor([ax, ay], device=dev)
        across = torch.tensor([-ay, ax], device=dev)
        uv0 = self._pattern_uv(torch.zeros(n, device=dev))
        start_xy = est[:, :2] + uv0[:, :1] * along + uv0[:, 1:] * across
        # phase 0: the target above the pattern's start, 1 cm over the estimated top; wait for the hand
        p0 = self.phase == 0
        above = torch.cat([start_xy, est[:, 2:] + 0.01], -1)
        a = torch.where(p0[:, None], toward(cmd_tip, above, 0.02), a)
        still = torch.linalg.norm(tip - self.prev_tip, dim=-1) < self.settled_m
        arrived = p0 & (torch.linalg.norm(tip - above, dim=-1) < 0.003) & still
        # phase 1: the target descends (accumulated) until the tip stops (neither down nor up: a hand still
        # bouncing is not on the surface) while the target leads it down by more than free motion
        p1 = self.phase == 1
        down = torch.cat([toward(cmd_tip[:, :2], start_xy, 0.005),
                          torch.full((n, 1), -self.descend_step_m / ACTION_SCALE_M, device=dev)], -1)
        a = torch.where(p1[:, None], down, a)
        lead_down = -_lead(extra)[:, 2]
        free_lag = self.free_lag_s * self.descend_step_m / CONTROL_DT_S
        landed = p1 & (self.phase_steps >= 3) & ((self.prev_z - tip[:, 2]).abs() < 0.0003) & (lead_down > free_lag)
        self.surface_z = torch.where(landed, tip[:, 2], self.surface_z)
        tcp = extra["tcp_pose"][:, :3]
        self.grasp_xy = torch.where(landed[:, None], tcp[:, :2] - tip[:, :2], self.grasp_xy)
        # phase 2: the target drags along the pattern (go-to from the target), pressing with press_force_n
        p2 = self.phase == 2
        self.s = torch.where(p2, self.s + self.speed_m, self.s)
        uv = self._pattern_uv(self.s)
        goal_xy = est[:, :2] + uv[:, :1] * along + uv[:, 1:] * across
        z_goal = (self.surface_z - self.press_force_n / self.stiffness_n_m)[:, None]
        drag = torch.cat([toward(cmd[:, :2], goal_xy + self.grasp_xy, 2 * self.speed_m + 0.002),
                          toward(cmd_tip[:, 2:], z_goal, 0.01)], -1)
        a = torch.where(p2[:, None], drag, a)
        dropped = p2 & (tip[:, 2] < self.surface_z - self.drop_m)
        # phase 3: found it: the target's x-y stays, the push down accumulates
        p3 = self.phase == 3
        push = push_down(self.phase_steps, self.push_step_m, self.insert_wiggle_m, self.insert_wiggle_period_steps)
        a = torch.where(p3[:, None], push, a)
        advanced = arrived | landed | dropped
        self.phase = self.phase + advanced.long()
        self.phase_steps = torch.where(advanced, torch.zeros_like(self.phase_steps), self.phase_steps + 1)
        self.prev_z = tip[:, 2].clone()
        self.prev_tip = tip.clone()
        return a


@dataclass
class PegDescendOnEstimateAccumulated(PegDescendOnEstimate):
    """``PegDescendOnEstimate`` for the accumulated target: the target goes above the estimate (go-to from the
    target); once the tip is within 2 mm of it in x-y, the target descends 1 cm per step (accumulated)."""

    def __call__(self, extra):
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        cmd_tip = _commanded_tip(extra)
        above = est + torch.tensor([0.0, 0.0, 0.01], device=tip.device)
        xy_ok = torch.linalg.norm(tip[:, :2] - above[:, :2], dim=-1) < 0.002
        a = toward(cmd_tip, above, 0.02)
        down = a.clone()
        down[:, 2] = -0.01 / ACTION_SCALE_M  # 1 cm per step
        return torch.where(xy_ok[:, None], down, a)


PEG_POLICIES = {
    "wall_probe": PegWallProbe,
    "press_line": partial(PegPressSearch, pattern="line"),
    "press_wiggle": partial(PegPressSearch, pattern="wiggle"),
    "press_spiral": partial(PegPressSearch, pattern="spiral"),
    "press_line_jiggle": partial(PegPressSearch, pattern="line", insert_wiggle_m=0.001),
    "descend": PegDescendOnEstimate,
    # for the impedance mode's accumulated target (run wrapped in WithCommandedTarget)
    "wall_probe_accum": PegWallProbeAccumulated,
    "press_line_accum": partial(PegPressSearchAccumulated, pattern="line"),
    "press_line_firm_accum": partial(PegPressSearchAccumulated, pattern="line", press_force_n=IK_PRESS_FORCE_N),
    "press_wiggle_accum": partial(PegPressSearchAccumulated, pattern="wiggle"),
    "press_spiral_accum": partial(PegPressSearchAccumulated, pattern="spiral"),
    "press_line_jiggle_accum": partial(PegPressSearchAccumulated, pattern="line", insert_wiggle_m=0.001),
    "descend_accum": PegDescendOnEstimateAccumulated,
}


def funnel_parameters(env) -> dict:
    base = env.unwrapped
    c = base.cfg
    return {
        "radial_clearance_mm": c.clearance_m * 1000,
        "chamfer_mm": c.chamfer_m * 1000,
        "wall_height_mm": c.wall_height_m * 1000,
        "fingers_along_approach": c.fingers_along_approach,
        "gripper_stiffness": base.agent.gripper_stiffness,
        "ee_action_limit_mm": ee_action_limit_mm(env),
        "peg_friction": c.peg_friction,
        "top_friction": c.top_friction,
        "bore_friction": c.bore_friction,
        "solver_position_iterations": c.solver_position_iterations,
    } | noise_and_timing(env)


FUNNEL_PLAN = FunnelPlan(
    probe="wall_probe",
    searches=("press_line", "press_line_jiggle", "press_wiggle", "press_spiral", "descend"),
    extra_runs=(("descend", "optimal"),),
    targets={"probe_optimal_min": 0.80, "probe_none_max": 0.15, "probe_blocking_max": 0.0,
             "best_search_none_max": 0.30, "probe_minus_best_search_min": 0.40},
    parameters=funnel_parameters,
    results_subdir="funnel",
    table="funnel.md",
    accumulated={"wall_probe": "wall_probe_accum", "press_line": "press_line_accum",
                 "press_line_jiggle": "press_line_jiggle_accum", "press_wiggle": "press_wiggle_accum",
                 "press_spiral": "press_spiral_accum", "descend": "descend_accum"},
    accumulated_extra_searches=("press_line_firm_accum",),
)
"""The peg's funnel evidence: the wall probe against press-and-slide, wiggle, spiral and a plain descent onto the
estimate, plus the descent with the optimal wall (the wall must not obstruct it)."""
register_task("FixturePegInsertion-v2", PEG_POLICIES, FUNNEL_PLAN)
