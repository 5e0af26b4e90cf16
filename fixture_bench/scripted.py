"""Scripted policies that use only what a policy may see (the noisy estimate, proprioception, the held
object's pose): the fixture probe of each task, and the strongest no-fixture searches we could write.

They are batched state machines in torch (no loop over envs) that map the named observation extras
(``obs["extra"]`` of ``obs_mode="state_dict"``, or the same dict from ``observation_extras(env)``) to actions.
The harness and the outer loop reuse the probes as their cheap inner loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fixture_bench.tasks.base import FixtureTaskEnv

ACTION_SCALE_M = 0.1
"""pd_ee_delta_pos: ±1 = ±10 cm target delta."""


def observation_extras(env: FixtureTaskEnv) -> dict[str, torch.Tensor]:
    """The policy-visible named extras of the current state (never the true positions)."""
    info = env.get_info()
    extras = env._get_obs_extra(info)
    return {k: v for k, v in extras.items() if not k.endswith("_true")}


def _toward(current: torch.Tensor, target: torch.Tensor, max_step_m: float) -> torch.Tensor:
    """Action that asks for ``target`` from ``current``, each component limited to ``max_step_m``."""
    delta = (target - current).clamp(-max_step_m, max_step_m)
    return (delta / ACTION_SCALE_M).clamp(-1, 1)


@dataclass
class PegWallProbe:
    """The fixture probe for peg insertion: move the peg tip 3 cm short of the estimate on the approach side,
    just above the box top; slide toward and past the estimate slowly; stop as soon as the peg stops
    advancing (the wall); then push down. Uses only the noisy estimate."""

    num_envs: int
    device: str | torch.device = "cpu"
    start_back_m: float = 0.03
    """How far before the estimate (along the approach) the slide starts."""
    hover_m: float = 0.005
    """Height of the peg tip above the estimated box top while sliding."""
    slide_step_m: float = 0.004
    """Commanded advance per control step while sliding."""
    max_past_m: float = 0.03
    """The slide gives up this far past the estimate."""
    stall_m: float = 0.0006
    """An advance smaller than this over one step counts as a stall."""
    stall_steps: int = 2
    """Consecutive stalled steps that end the slide."""
    push_step_m: float = 0.005
    """Commanded descent per step while pushing down."""
    keep_pressing_m: float = 0.0
    """While pushing down, keep this much commanded advance against the wall."""

    def __post_init__(self):
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            self.phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.stalls = torch.zeros(n, dtype=torch.long, device=dev)
            self.prev_x = torch.zeros(n, device=dev)
            self.stop_xy = torch.zeros(n, 2, device=dev)
        else:
            self.phase[mask] = 0
            self.stalls[mask] = 0

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        a = torch.zeros(tip.shape[0], 3, device=tip.device)
        start = est + torch.tensor([-self.start_back_m, 0.0, self.hover_m], device=tip.device)
        # phase 0: go to the start point (above first, so the descent never sweeps the box)
        at_start = torch.linalg.norm(tip - start, dim=-1) < 0.003
        p0 = self.phase == 0
        go = _toward(tip, start, 0.02)
        a = torch.where(p0[:, None], go, a)
        self.phase = torch.where(p0 & at_start, torch.ones_like(self.phase), self.phase)
        # phase 1: slide along +x at the hover height, watching for a stall
        p1 = (self.phase == 1) & ~(p0 & at_start)
        advance = tip[:, 0] - self.prev_x
        self.stalls = torch.where(p1 & (advance < self.stall_m), self.stalls + 1, torch.zeros_like(self.stalls))
        hold_z = _toward(tip[:, 2:], start[:, 2:], 0.01)[:, 0]
        slide = torch.stack([torch.full_like(hold_z, self.slide_step_m / ACTION_SCALE_M),
                             _toward(tip[:, 1:2], est[:, 1:2], 0.01)[:, 0], hold_z], -1)
        a = torch.where(p1[:, None], slide, a)
        stalled = p1 & (self.stalls >= self.stall_steps)
        too_far = p1 & (tip[:, 0] > est[:, 0] + self.max_past_m)
        self.stop_xy = torch.where((stalled | too_far)[:, None], tip[:, :2], self.stop_xy)
        self.phase = torch.where(stalled | too_far, torch.full_like(self.phase, 2), self.phase)
        # phase 2: push down where the slide stopped, a little toward the wall
        p2 = self.phase == 2
        hold_xy = _toward(tip[:, :2], self.stop_xy + torch.tensor([self.keep_pressing_m, 0.0], device=tip.device), 0.002)
        push = torch.cat([hold_xy, torch.full_like(hold_z, -self.push_step_m / ACTION_SCALE_M)[:, None]], -1)
        a = torch.where(p2[:, None] & ~stalled[:, None], push, a)
        self.prev_x = tip[:, 0].clone()
        return a


@dataclass
class PegPressSlideSearch:
    """The strongest no-fixture search we found for peg insertion: touch down on the box top before the
    estimate, then slide back and forth along the approach axis (where the estimate is poor) while pressing
    down, sweeping ±``sweep_m`` around the estimate; as soon as the tip drops below the top, push down."""

    num_envs: int
    device: str | torch.device = "cpu"
    sweep_m: float = 0.025
    """Half-range of the sweep around the estimate along the approach."""
    slide_step_m: float = 0.002
    """Commanded advance per control step while sliding."""
    press_m: float = 0.004
    """How far below the estimated top the slide's height target sits (the pressing force)."""
    drop_m: float = 0.0015
    """A tip this far below the estimated top means the peg found the hole."""
    push_step_m: float = 0.01

    def __post_init__(self):
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            self.phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.direction = torch.ones(n, device=dev)
        else:
            self.phase[mask] = 0
            self.direction[mask] = 1.0

    def __call__(self, extra):
        tip = extra["peg_tip_pos"]
        est = extra["hole_pos_estimate"]
        dev = tip.device
        a = torch.zeros(tip.shape[0], 3, device=dev)
        above = est + torch.tensor([-self.sweep_m, 0.0, 0.005], device=dev)
        p0 = self.phase == 0
        arrived = torch.linalg.norm(tip - above, dim=-1) < 0.003
        a = torch.where(p0[:, None], _toward(tip, above, 0.02), a)
        self.phase = torch.where(p0 & arrived, torch.ones_like(self.phase), self.phase)
        # phase 1: slide with pressure, reversing at the ends of the sweep
        p1 = self.phase == 1
        rel = tip[:, 0] - est[:, 0]
        self.direction = torch.where(p1 & (rel > self.sweep_m), -torch.ones_like(self.direction), self.direction)
        self.direction = torch.where(p1 & (rel < -self.sweep_m), torch.ones_like(self.direction), self.direction)
        z_target = est[:, 2] - self.press_m
        slide = torch.stack([self.direction * self.slide_step_m / ACTION_SCALE_M,
                             _toward(tip[:, 1:2], est[:, 1:2], 0.01)[:, 0],
                             _toward(tip[:, 2:], z_target[:, None], 0.01)[:, 0]], -1)
        a = torch.where(p1[:, None], slide, a)
        dropped = p1 & (tip[:, 2] < est[:, 2] - self.drop_m)
        self.phase = torch.where(dropped, torch.full_like(self.phase, 2), self.phase)
        p2 = self.phase == 2
        push = torch.zeros_like(a)
        push[:, 2] = -self.push_step_m / ACTION_SCALE_M
        return torch.where(p2[:, None], push, a)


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
        down[:, 2] = -0.1
        return torch.where(xy_ok[:, None], down, a)


PEG_POLICIES = {
    "wall_probe": PegWallProbe,
    "press_slide": PegPressSlideSearch,
    "descend": PegDescendOnEstimate,
}


def run_scripted_episodes(env, policy, seeds, fixture: str | None = None, fixture_pose=None, max_steps: int | None = None):
    """Run one episode per seed on a single (``num_envs=1``) unwrapped-able env; returns a dict of numpy arrays:
    ``success_once``, ``success_at_end``, ``steps`` (first success step or episode length)."""
    base = env.unwrapped
    horizon = max_steps or env.spec.max_episode_steps or 100
    succ_once, succ_end, steps = [], [], []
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
    return {"success_once": np.array(succ_once), "success_at_end": np.array(succ_end), "steps": np.array(steps)}
