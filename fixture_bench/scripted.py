"""Scripted policies that use only what a policy may see (the noisy estimate, proprioception, the held
object's pose): the fixture probe of each task, and the strongest no-fixture searches we could write.

They are batched state machines in torch (no loop over envs) that map the named observation extras
(``obs["extra"]`` of ``obs_mode="state_dict"``, or the same dict from ``observation_extras(env)``) to actions.
The harness and the outer loop reuse the probes as their cheap inner loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any, Callable

import numpy as np
import torch
from mani_skill.utils.geometry.rotation_conversions import matrix_to_axis_angle, quaternion_to_matrix

from fixture_bench.agents import EE_DELTA_POS_LIMIT_M
from fixture_bench.tasks.base import FixtureTaskEnv

ACTION_SCALE_M = EE_DELTA_POS_LIMIT_M
"""pd_ee_delta_pos_held: ±1 = ±2 cm target delta; no policy here commands more than that per step."""
_APPROACH = (1.0, 0.0)
"""The peg task's approach direction in the world's horizontal plane (FixturePegInsertionEnv.approach_dir_xy)."""


def observation_extras(env: FixtureTaskEnv) -> dict[str, torch.Tensor]:
    """The policy-visible named extras of the current state (never the true positions)."""
    info = env.get_info()
    extras = env._get_obs_extra(info)
    return {k: v for k, v in extras.items() if not k.endswith("_true")}


def _toward(current: torch.Tensor, target: torch.Tensor, max_step_m: float) -> torch.Tensor:
    """Action that asks for ``target`` from ``current``, each component limited to ``max_step_m``."""
    delta = (target - current).clamp(-max_step_m, max_step_m)
    return (delta / ACTION_SCALE_M).clamp(-1, 1)


def _push_down(steps_in_phase: torch.Tensor, push_step_m: float, wiggle_m: float, wiggle_period_steps: int) -> torch.Tensor:
    """Action that pushes straight down, the hand circling with radius ``wiggle_m`` (a delta per step that
    traces the circle; 0: x-y left compliant, the arm yields to the chamfer). The wiggle frees a peg that has
    jammed in the bore."""
    ang = 2 * math.pi * steps_in_phase.float() / wiggle_period_steps
    step = 2 * math.sin(math.pi / wiggle_period_steps) * wiggle_m
    circle = torch.stack([-torch.sin(ang), torch.cos(ang)], -1) * step / ACTION_SCALE_M
    down = torch.full_like(circle[:, :1], -push_step_m / ACTION_SCALE_M)
    return torch.cat([circle, down], -1)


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
        a = _toward(tip, start, 0.02)
        # phase 1: slide along the approach at the hover height, on the estimate's across line; watch for a stall
        p1 = self.phase == 1
        advance = ((tip[:, :2] - self.prev_tip[:, :2]) * along).sum(-1)
        self.stalls = torch.where(p1 & (advance < self.stall_m), self.stalls + 1, torch.zeros_like(self.stalls))
        rel = tip[:, :2] - est[:, :2]
        across_err = (rel * across).sum(-1, keepdim=True)
        slide_xy = along * self.slide_step_m - across * across_err.clamp(-0.01, 0.01)
        slide = torch.cat([slide_xy / ACTION_SCALE_M, _toward(tip[:, 2:], start[:, 2:], 0.01)], -1)
        a = torch.where(p1[:, None], slide, a)
        ends = p1 & ((self.stalls >= self.stall_steps) | ((rel * along).sum(-1) > self.max_past_m))
        # phase 2: push straight down, x-y compliant
        p2 = self.phase == 2
        push = _push_down(self.phase_steps, self.push_step_m, self.insert_wiggle_m, self.insert_wiggle_period_steps)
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
        a = torch.where(p0[:, None], _toward(tip, above, 0.02), a)
        arrived = p0 & (torch.linalg.norm(tip - above, dim=-1) < 0.003)
        # phase 1: descend slowly until the tip stops descending: that height is the surface
        p1 = self.phase == 1
        down = torch.cat([_toward(tip[:, :2], start_xy, 0.005), torch.full((n, 1), -0.003 / ACTION_SCALE_M, device=dev)], -1)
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
        drag = torch.cat([_toward(tcp[:, :2], goal_xy + self.grasp_xy, 2 * self.speed_m + 0.002), _toward(tip[:, 2:], z_goal, 0.01)], -1)
        a = torch.where(p2[:, None], drag, a)
        dropped = p2 & (tip[:, 2] < self.surface_z - self.drop_m)
        # phase 3: found it: push straight down, x-y left compliant
        p3 = self.phase == 3
        push = _push_down(self.phase_steps, self.push_step_m, self.insert_wiggle_m, self.insert_wiggle_period_steps)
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
        a = _toward(tip, above, 0.02)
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
}



ROT_SCALE_RAD = 0.1
"""pd_ee_delta_pose_held: ±1 = ±0.1 rad of rotation per step (ManiSkill's range, unchanged)."""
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

def episode_limit(env) -> int:
    """The control steps of ``env``'s episodes: its time limit (ManiSkill's ``TimeLimitWrapper``, which gymnasium's
    ``spec.max_episode_steps`` does not show), or the registered length. Raises ``ValueError`` if it has neither."""
    w = env
    while w is not None:
        limit = getattr(w, "_max_episode_steps", None)
        if limit:
            return int(limit)
        w = getattr(w, "env", None)
    from mani_skill.utils.registration import REGISTERED_ENVS

    spec = REGISTERED_ENVS.get(env.unwrapped.spec.id) if env.unwrapped.spec is not None else None
    if spec is None or not spec.max_episode_steps:
        raise ValueError(f"{env!r} has no time limit and no registered episode length: pass max_steps")
    return int(spec.max_episode_steps)


class TcpRelativeActions:
    """Wraps a policy written for the IK modes (each action a delta from the current TCP: ManiSkill's pd_ee_delta_pos,
    ``use_target=False``) for an impedance mode, whose action moves the accumulated target instead: the action sent
    is the one that puts the target at TCP + delta, ``a + (tcp - target) / ACTION_SCALE_M``, clipped to ±1. Unwrapped,
    such a policy's "delta = goal - position" integrates the compliant hand's lag into the target (it winds up and
    circles the goal). The target is the commanded setpoint, the sum of the policy's own clamped deltas; it is read
    from the controller. Translation only (the first three action dims)."""

    def __init__(self, policy, env):
        self.policy, self.env = policy, env.unwrapped

    def reset(self, mask=None):
        self.policy.reset(mask)

    def __call__(self, extra):
        a = self.policy(extra)
        arm = self.env.agent.controller.controllers["arm"]
        tcp, _ = arm.tcp_pose_at_base()
        target, _ = arm.target_pose_at_base
        out = a.clone()
        out[:, :3] = (a[:, :3] + (tcp - target).to(a.device) / ACTION_SCALE_M).clamp(-1, 1)
        return out


def run_scripted_episodes(env, policy, seeds, fixture: str | None = None, fixture_pose=None, max_steps: int | None = None,
                          info_keys: tuple[str, ...] = ()):
    """Run one episode per seed on a single (``num_envs=1``) unwrapped-able env; returns a dict of numpy arrays:
    ``success_once``, ``success_at_end``, ``steps`` (first success step or episode length), and ``final_<key>``, the
    last step's value, for each of ``info_keys`` (e.g. the wrench's ``bolt_angle_deg``)."""
    base = env.unwrapped
    horizon = max_steps or episode_limit(env)
    succ_once, succ_end, steps = [], [], []
    finals = {k: [] for k in info_keys}
    for seed in seeds:
        opts = {}
        if fixture is not None:
            opts["fixture"] = fixture
        if fixture_pose is not None:
            opts["fixture_pose"] = fixture_pose
        env.reset(seed=int(seed), options=opts)
        policy.reset()
        once, first = False, horizon
        info = {}
        for t in range(horizon):
            action = policy(observation_extras(base))
            _, _, _, _, info = env.step(action)
            s = bool(np.asarray(info["success"]).reshape(-1)[0])
            if s and not once:
                once, first = True, t + 1
        succ_once.append(once)
        succ_end.append(bool(np.asarray(info["success"]).reshape(-1)[0]))
        steps.append(first)
        for k in info_keys:
            finals[k].append(float(np.asarray(info[k]).reshape(-1)[0]))
    out = {"success_once": np.array(succ_once), "success_at_end": np.array(succ_end), "steps": np.array(steps)}
    return out | {f"final_{k}": np.array(v) for k, v in finals.items()}


# --------------------------------------------------------------------------------------------- #
# FixtureShallowInsertion-v1: action (dx, dz, dpitch, gripper), ±1 = ±2 cm, ±0.1 rad, > 0 opens
# --------------------------------------------------------------------------------------------- #
SHALLOW_STRATEGIES = ("stop", "wall", "drop")


@dataclass
class ShallowInsertProbe:
    """Kim & Seo's skill on the noisy slot estimate: find the slot's +x end with the battery's lower edge, seat the
    edge there, rotate the battery down about it to ``release_deg``, open the gripper, pull the hand straight up.
    Uses only what a policy sees (the estimate, the TCP, the held battery's pose and lower edge).

    How the end is found (``strategy``):

    - ``stop``: the fixture probe: slide the edge toward +x ``hover_m`` above the estimated top until it stalls
      against the stop block, then push it down into the slot;
    - ``wall``: no fixture: lower the edge into the slot ``start_in_m`` before the estimated end, measure the floor
      by proprioception, drag the edge toward +x pressed onto the floor until the slot's end wall stalls it;
    - ``drop``: no fixture: set the edge down on the phone's top ``start_in_m`` beyond the estimated end, drag it
      toward -x pressed onto the top until it drops into the slot, then push it back against the end wall.
    """

    num_envs: int
    device: str | torch.device = "cpu"
    strategy: str = "stop"
    """One of ``SHALLOW_STRATEGIES``."""
    slot_half_length_m: float = 0.0335
    """Half the slot's length (the task's design, known to the probe as the peg probe knows its geometry)."""
    slot_depth_m: float = 0.003
    """The slot's depth (design)."""
    start_in_m: float = 0.02
    """How far from the estimated end (2 sigma of the estimate along the slot) the search starts."""
    hover_m: float = 0.003
    """Height of the edge above the estimated top while sliding onto the stop."""
    slide_step_m: float = 0.004
    """Slide or drag per control step."""
    press_m: float = 0.002
    """How far below the measured surface the edge's height target sits while dragging."""
    stall_m: float = 0.0006
    """An edge advancing less than this per step has stalled (two steps in a row)."""
    max_past_m: float = 0.03
    """Give up the search this far past the estimated end."""
    seat_steps: int = 3
    """Steps pushing the found edge down and into the end."""
    rotate_rad: float = 0.08
    """Commanded pitch toward flat per step while rotating about the edge."""
    release_deg: float = 18.0
    """Tilt at which the gripper opens, degrees. Measured over seeds 2000-2019 (stop probe at the optimal fixture /
    wall search): 12: 0.55 / 0.45 (the last rotation steps lift the lower edge out of the corner and the battery is
    thrown when let go); 16: 0.70 / 0.85; 18: 0.85 / 0.90; 20: 0.80 / 0.75; 24: 0.65 / 0.80 (the longer fall throws
    it). One value for every strategy, the best for both."""
    open_steps: int = 3
    """Steps holding still with the gripper open before pulling away."""

    def __post_init__(self):
        if self.strategy not in SHALLOW_STRATEGIES:
            raise ValueError(f"unknown strategy {self.strategy!r}; allowed: {', '.join(SHALLOW_STRATEGIES)}")
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            self.phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.phase_steps = torch.zeros(n, dtype=torch.long, device=dev)
            self.stalls = torch.zeros(n, dtype=torch.long, device=dev)
            self.prev_edge = torch.zeros(n, 3, device=dev)
            self.surface_z = torch.zeros(n, device=dev)
        self.phase[mask] = 0
        self.phase_steps[mask] = 0
        self.stalls[mask] = 0
        self.prev_edge[mask] = 1e3

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        edge = extra["battery_edge_pos"]
        tcp = extra["tcp_pose"][:, :3]
        est = extra["slot_pos_estimate"]
        n, dev = edge.shape[0], edge.device
        tilt = torch.acos(quaternion_to_matrix(extra["battery_pose"][:, 3:])[:, 2, 2].abs().clamp(max=1.0))
        end_x = est[:, 0] + self.slot_half_length_m
        top_z = est[:, 2] + self.slot_depth_m
        # phase 0: bring the edge to the search's start (translation only)
        if self.strategy == "drop":
            start = torch.stack([end_x + self.start_in_m, edge[:, 1], top_z + self.hover_m], -1)
        else:
            start = torch.stack([end_x - self.start_in_m, edge[:, 1], top_z + self.hover_m], -1)
        a = torch.zeros(n, 4, device=dev)
        a[:, -1] = -1.0
        d0 = _toward(edge[:, [0, 2]], start[:, [0, 2]], 0.01)
        p = self.phase
        a[:, :2] = torch.where((p == 0)[:, None], d0, a[:, :2])
        at_start = (p == 0) & (torch.linalg.norm(edge[:, [0, 2]] - start[:, [0, 2]], dim=-1) < 0.002)
        advance = edge[:, 0] - self.prev_edge[:, 0]
        # phase 1: "stop" slides at the hover height; "wall" and "drop" set the edge down and measure the surface
        p1 = p == 1
        if self.strategy == "stop":
            slide = torch.stack([torch.full((n,), self.slide_step_m / ACTION_SCALE_M, device=dev),
                                 ((start[:, 2] - edge[:, 2]).clamp(-0.005, 0.005)) / ACTION_SCALE_M], -1)
            a[:, :2] = torch.where(p1[:, None], slide, a[:, :2])
            self.stalls = torch.where(p1 & (advance < self.stall_m), self.stalls + 1, torch.zeros_like(self.stalls))
            done1 = p1 & ((self.stalls >= 2) | (edge[:, 0] > end_x + self.max_past_m))
            done2 = torch.zeros_like(done1)
        else:
            down = torch.zeros(n, 2, device=dev)
            down[:, 1] = -0.002 / ACTION_SCALE_M
            a[:, :2] = torch.where(p1[:, None], down, a[:, :2])
            done1 = p1 & (self.phase_steps >= 2) & (self.prev_edge[:, 2] - edge[:, 2] < 0.0003)
            self.surface_z = torch.where(done1, edge[:, 2], self.surface_z)
            # phase 2: drag pressed onto the surface, toward +x ("wall") or -x ("drop")
            p2 = p == 2
            sign = 1.0 if self.strategy == "wall" else -1.0
            drag = torch.stack([torch.full((n,), sign * self.slide_step_m / ACTION_SCALE_M, device=dev),
                                ((self.surface_z - self.press_m - edge[:, 2]).clamp(-0.005, 0.005)) / ACTION_SCALE_M], -1)
            a[:, :2] = torch.where(p2[:, None], drag, a[:, :2])
            if self.strategy == "wall":
                self.stalls = torch.where(p2 & (advance < self.stall_m), self.stalls + 1, torch.zeros_like(self.stalls))
                done2 = p2 & ((self.stalls >= 2) | (edge[:, 0] > end_x + self.max_past_m))
            else:
                done2 = p2 & ((edge[:, 2] < self.surface_z - 0.5 * self.slot_depth_m) | (edge[:, 0] < end_x - self.max_past_m))
        # seat: push the edge down and toward +x (into the stop or the end wall)
        seat_phase = 2 if self.strategy == "stop" else 3
        ps = p == seat_phase
        seat = torch.tensor([0.001 / ACTION_SCALE_M, -0.003 / ACTION_SCALE_M], device=dev).expand(n, 2)
        a[:, :2] = torch.where(ps[:, None], seat, a[:, :2])
        done_seat = ps & (self.phase_steps >= self.seat_steps - 1)
        # rotate about the edge: the TCP on a circle about it, the hand pitched by as much (toward flat: -pitch)
        pr = p == seat_phase + 1
        v = tcp - edge
        ang = torch.full((n,), -self.rotate_rad, device=dev)
        c, s = torch.cos(ang), torch.sin(ang)
        vx = c * v[:, 0] + s * v[:, 2]
        vz = -s * v[:, 0] + c * v[:, 2]
        rot = torch.stack([(vx - v[:, 0] + 0.0005) / ACTION_SCALE_M, (vz - v[:, 2] - 0.001) / ACTION_SCALE_M,
                           ang / ROT_SCALE_RAD], -1)
        a[:, :3] = torch.where(pr[:, None], rot, a[:, :3])
        done_rot = pr & (tilt <= math.radians(self.release_deg))
        # open, hold still; then pull straight up with the gripper open
        po = p == seat_phase + 2
        pu = p >= seat_phase + 3
        a[:, -1] = torch.where(po | pu, torch.ones(n, device=dev), a[:, -1])
        a[:, 1] = torch.where(pu, torch.full((n,), 0.01 / ACTION_SCALE_M, device=dev), a[:, 1])
        done_open = po & (self.phase_steps >= self.open_steps - 1)
        advanced = at_start | done1 | done2 | done_seat | done_rot | done_open
        self.phase = self.phase + advanced.long()
        self.phase_steps = torch.where(advanced, torch.zeros_like(self.phase_steps), self.phase_steps + 1)
        self.prev_edge = edge.clone()
        return a.clamp(-1, 1)


SHALLOW_POLICIES = {
    "stop_probe": partial(ShallowInsertProbe, strategy="stop"),
    "wall_search": partial(ShallowInsertProbe, strategy="wall"),
    "drop_search": partial(ShallowInsertProbe, strategy="drop"),
}


def scripted_policies() -> dict[str, Callable[..., Any]]:
    """Every scripted policy by name, from this module's ``*_POLICIES`` registries
    (one per task): name -> constructor taking ``num_envs`` and ``device`` (a class or a ``partial``). A name
    in two registries bound to different constructors raises ``ValueError``."""
    out: dict[str, Callable[..., Any]] = {}
    for attr, reg in globals().items():
        if not (attr.endswith("_POLICIES") and isinstance(reg, dict)):
            continue
        for name, make in reg.items():
            if name in out and out[name] is not make:
                raise ValueError(f"scripted policy name {name!r} is bound to two constructors ({out[name]!r}, {make!r})")
            out[name] = make
    return out
