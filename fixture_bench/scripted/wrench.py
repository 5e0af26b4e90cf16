"""FixtureWrench-v1's scripted policies (action: the TCP's target pose delta, ±1 = ±2 cm, ±0.1 rad) and its funnel plan."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import torch
from mani_skill.utils.geometry.rotation_conversions import matrix_to_axis_angle, quaternion_to_matrix

from fixture_bench.scene.impedance import FRANKA_TRANSLATIONAL_STIFFNESS
from fixture_bench.scripted.common import (ACTION_SCALE_M, ROT_SCALE_RAD, FunnelPlan, commanded_target, commanded_target_quat,
                                           ee_action_limit_mm, noise_and_timing, register_task)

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
    # Commanded to 45 degrees instead of 36, for a nut that runs down its thread (WrenchConfig.bolt_running_torque_nm):
    # under the compliant hand the 36-degree turns stall at 26-30 degrees against its constant torque, the target's
    # lead too small to hold it (docs/tasks/wrench.md, "A nut that runs down its thread"; calibrated on seeds 0-15)
    "turn_about_estimate_to45": partial(WrenchTurn, center="estimate", final_deg=45.0),
    "turn_about_grasp_to45": partial(WrenchTurn, center="grasp", final_deg=45.0),
    "turn_about_grasp_level_to45": partial(WrenchTurn, center="grasp", press_m=0.0, final_deg=45.0),
    # the fast turn (>= 5 degrees a step): level, 6 degrees a step
    "turn_about_grasp_fast_to45": partial(WrenchTurn, center="grasp", press_m=0.0, rate_deg=6.0, final_deg=45.0),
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
        # only where set, so that the default task's parameters are those of before
        **({"bolt_running_torque_nm": c.bolt_running_torque_nm} if c.bolt_running_torque_nm is not None else {}),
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
    # the off_head engage-then-turn policies' versions for the accumulated target: run with --accumulated-target-policies
    # --probe engage_guide_turn --searches engage_... (the engaged start's turns have none; the plan's own probe and
    # searches are refused there)
    accumulated={name: f"{name}_accum" for name in (
        "engage_guide_turn", "engage_estimate_turn", "engage_estimate_fast_turn", "engage_estimate_push_turn",
        "engage_estimate_lift_turn", "engage_search_turn", "engage_touch_turn", "engage_touch_fast_turn")},
)
"""The wrench's funnel evidence: the turn about the noisy bolt estimate, pressing onto the support, against turns
about the jaw where the hand's pose and the nominal grasp put it, level or pressing."""


# ---------------------------------------------------------------------------------------------------------------- #
# Engage-then-turn (WrenchConfig.start = "off_head"; docs/tasks/wrench.md, "Engagement under uncertainty")
# ---------------------------------------------------------------------------------------------------------------- #
ENGAGEMENTS = ("guide", "estimate", "search", "touch")

# the phases of WrenchEngageTurn, per env
_RETREAT, _OVER, _TAP, _BACK, _DESCEND, _SLIDE, _TURN = range(7)


@dataclass
class WrenchEngageTurn:
    """Engage the jaw on the head from an ``off_head`` start, then turn (the turn of :class:`WrenchTurn`, about the jaw
    where the hand's pose and the nominal grasp put it). Uses only what a policy sees: the noisy bolt estimate, the
    hand's pose (the jaw is ``grasp_distance_m`` ahead of it along the hand's x, to the grasp's ±5 mm) and the hand's
    own motion (a commanded move that does not happen is a contact).

    The engagement sets the height the jaw slides in at, along x onto the head, until the head stops it:

    - ``guide`` (the fixture probe): lower the jaw onto the support's top (descend until the hand stalls) and slide
      along it, pressed ``guide_press_m`` onto it.
    - ``estimate``: descend to the estimate's height.
    - ``search``: the estimate's height, then, while a slide passes where the head should be without being stopped,
      back off and slide again at the next of ``search_offsets_m`` around it.
    - ``touch``: first tap the head's top from above with the handle just behind the jaw (move over the head at the
      start height, descend until the hand stalls), take the head's mid-plane as the contact height less half the
      head's height and half the wrench's thickness, back off and slide in at that height.
    """

    num_envs: int
    device: str | torch.device = "cpu"
    engage: str = "estimate"
    """One of ``ENGAGEMENTS``."""
    rate_deg: float = 3.0
    """Commanded turn per control step once engaged, degrees (twice :class:`WrenchTurn`'s: the engagement takes about
    half the 50-step episode)."""
    final_deg: float = 45.0
    """Total commanded turn, degrees (past the 30-degree success: the bolt lags the hand by up to ~10 degrees once the
    engagement has pitched the wrench in the grasp)."""
    press_m: float = 0.0
    """How far below the engaged height the hand is held while turning, metres (a push-down turn: > 0; a lift: < 0)."""
    guide_press_m: float = 0.002
    """``guide``: how far below the support's top (where the hand stalled) the slide is commanded, metres."""
    search_offsets_m: tuple[float, ...] = (0.0, 0.003, -0.003, 0.006, -0.006)
    """``search``: the slide heights tried in turn, relative to the estimate's, metres."""
    back_m: float = 0.032
    """The jaw's centre is brought this far short of the estimate along x before it descends, metres (its arms' tips
    then clear the head's corners by 8.5 mm, past the grasp's ±5 mm and the estimate's error)."""
    tap_ahead_m: float = 0.02
    """``touch``: the jaw's centre this far past the estimate when tapping, so the handle just behind it is over the head."""
    slide_past_m: float = 0.012
    """The slide aims this far past the estimate; a jaw that gets there unstopped has missed the head, metres (past the
    grasp's ±5 mm and the estimate's error)."""
    max_step_m: float = 0.02
    """Largest commanded translation per step and axis on free moves, metres (the action's full ±2 cm)."""
    approach_m: float = 0.004
    """``guide``, ``touch``: the tap starts with the wrench's underside this far above the estimate's top, metres."""
    slide_step_m: float = 0.010
    """Commanded translation per step while sliding or tapping, metres."""
    stall_m: float = 0.0005
    """A step that moved the hand less than this along a commanded slide or tap is a contact, metres."""
    tap_slow_m: float = 0.002
    """A tap step that moved the hand down less than this is a contact, metres (free: ~3.5 mm at the 10 mm command)."""
    touch_bias_m: float = 0.0
    """``touch``: added to the contact height the tap reads, metres (a calibration of the tap's lag: see the funnel's docs)."""
    free_gain: float = 1.6
    """Commanded delta over the remaining distance on the free moves."""
    tolerance_m: float = 0.002
    """A go-to phase ends within this of its target per axis, metres."""
    head_height_m: float = 0.0053
    """The head's height (``WrenchConfig.head_height_m``, known geometry), metres."""
    wrench_thickness_m: float = 0.005
    """The wrench's thickness (``WrenchConfig.wrench_thickness_m``), metres."""
    start_z_m: float = 0.065
    """The ``off_head`` start height of the jaw (``head_mid_height_m + bolt_height_range_m + off_head_lift_m``), metres."""
    grasp_distance_m: float = 0.13
    """The task's nominal distance from the TCP to the jaw's centre (``WrenchConfig.grasp_distance_m``)."""

    def __post_init__(self):
        if self.engage not in ENGAGEMENTS:
            raise ValueError(f"engage must be one of {ENGAGEMENTS}, got {self.engage!r}")
        if not self.search_offsets_m:
            raise ValueError("search_offsets_m needs at least one height")
        self.reset()

    def reset(self, mask: torch.Tensor | None = None):
        n, dev = self.num_envs, self.device
        if mask is None:
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            self.phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.t_phase = torch.zeros(n, dtype=torch.long, device=dev)
            self.tries = torch.zeros(n, dtype=torch.long, device=dev)
            self.z_engage = torch.zeros(n, device=dev)
            self.prev_jaw = torch.zeros(n, 3, device=dev)
            self.prev2_z = torch.zeros(n, device=dev)
            self.p0 = torch.zeros(n, 3, device=dev)
            self.r0 = torch.eye(3, device=dev).expand(n, 3, 3).clone()
            self.c = torch.zeros(n, 3, device=dev)
            self.est = torch.zeros(n, 3, device=dev)
            self.started = torch.zeros(n, dtype=torch.bool, device=dev)
        self.phase[mask] = _RETREAT
        self.t_phase[mask] = 0
        self.tries[mask] = 0
        self.started[mask] = False

    def _retry_search(self, missed: torch.Tensor, est: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """``search``: a slide that missed goes back for the next height while heights are left; the misses that remain
        (every miss of another engagement) start the turn."""
        if self.engage != "search":
            return missed
        self.tries = self.tries + missed.long()
        retry = missed & (self.tries < len(self.search_offsets_m))
        nxt = offsets[self.tries.clamp(max=len(self.search_offsets_m) - 1)]
        self.z_engage = torch.where(retry, est[:, 2] + nxt, self.z_engage)
        self._enter(retry, _BACK)
        return missed & ~retry

    def _enter(self, mask: torch.Tensor, phase: int):
        self.phase = torch.where(mask, torch.full_like(self.phase, phase), self.phase)
        self.t_phase = torch.where(mask, torch.zeros_like(self.t_phase), self.t_phase)

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        tcp = extra["tcp_pose"]
        p, r = tcp[:, :3], quaternion_to_matrix(tcp[:, 3:])
        ahead = torch.tensor([self.grasp_distance_m, 0.0, 0.0], device=p.device)
        jaw = p + (r @ ahead[:, None])[..., 0]
        first = ~self.started
        self.est = torch.where(first[:, None], extra["bolt_pos_estimate"], self.est)
        self.prev_jaw = torch.where(first[:, None], jaw, self.prev_jaw)
        self.prev2_z = torch.where(first, jaw[:, 2], self.prev2_z)
        self.started = torch.ones_like(self.started)
        est = self.est
        moved = jaw - self.prev_jaw  # this step's motion of the jaw
        half_stack = (self.head_height_m + self.wrench_thickness_m) / 2
        offsets = torch.tensor(self.search_offsets_m, device=p.device)
        # the pinch grasp lets the wrench pitch: a jaw held up by a contact does not stop the hand, it slows it (from
        # ~3.5 mm to ~1-2 mm a step at the tap's 10 mm command)
        stalled_down = (self.t_phase >= 2) & (moved[:, 2] > -self.tap_slow_m)
        stalled_x = (self.t_phase >= 2) & (moved[:, 0] < self.stall_m)

        # --- phase transitions (each env at most one per step)
        ph = self.phase
        back_x = est[:, 0] - self.back_m
        # RETREAT: bring the jaw short of the head (within a step or two) while it descends: to the slide's height
        # (estimate, search), to ``approach_m`` above the estimate's top before tapping (guide), or, for the touch,
        # to that height while moving over the head
        if self.engage in ("estimate", "search"):
            self.z_engage = torch.where(first, est[:, 2] + (offsets[0] if self.engage == "search" else 0.0), self.z_engage)
        pre_z = est[:, 2] + half_stack + self.approach_m
        near_xy = ((jaw[:, 0] - back_x).abs() < self.tolerance_m) & ((jaw[:, 1] - est[:, 1]).abs() < self.tolerance_m)
        if self.engage == "touch":
            done = (ph == _RETREAT)
            self._enter(done, _OVER)
        elif self.engage == "guide":
            done = (ph == _RETREAT) & near_xy & ((jaw[:, 2] - pre_z).abs() < self.tolerance_m)
            self._enter(done, _TAP)
        else:
            done = (ph == _RETREAT) & near_xy & ((jaw[:, 2] - self.z_engage).abs() < self.tolerance_m)
            self._enter(done, _SLIDE)
        # OVER (touch): the handle just behind the jaw above the head
        done = (ph == _OVER) & ((jaw[:, 0] - est[:, 0] - self.tap_ahead_m).abs() < self.tolerance_m) & ((jaw[:, 2] - pre_z).abs() < self.tolerance_m)
        self._enter(done, _TAP)
        # TAP: descend until the hand stalls; guide: that is the support's top, touch: the head's. The contact began
        # before the stall shows (the grasp lets the wrench pitch as the hand goes on down): its height is the hand's
        # two steps before
        done = (ph == _TAP) & stalled_down
        touched = self.prev2_z
        if self.engage == "guide":
            self.z_engage = torch.where(done, touched - self.guide_press_m, self.z_engage)
            self._enter(done, _SLIDE)
        else:
            self.z_engage = torch.where(done, touched + self.touch_bias_m - half_stack, self.z_engage)
            self._enter(done, _BACK)
        # BACK (touch, search): short of the head, clear above the height to slide at
        done = (ph == _BACK) & ((jaw[:, 0] - back_x).abs() < self.tolerance_m)
        self._enter(done, _DESCEND)
        # DESCEND to the slide's height
        done = (ph == _DESCEND) & ((jaw[:, 2] - self.z_engage).abs() < self.tolerance_m)
        self._enter(done, _SLIDE)
        # SLIDE onto the head: stopped near it = engaged; past it unstopped = missed
        near = jaw[:, 0] > est[:, 0] - 0.012
        engaged = (ph == _SLIDE) & stalled_x & near
        missed = (ph == _SLIDE) & (jaw[:, 0] > est[:, 0] + self.slide_past_m)
        missed = self._retry_search(missed, est, offsets)
        start_turn = engaged | missed
        self.p0 = torch.where(start_turn[:, None], p, self.p0)
        self.r0 = torch.where(start_turn[:, None, None], r, self.r0)
        self.c = torch.where(start_turn[:, None], jaw, self.c)
        self._enter(start_turn, _TURN)

        # --- each phase's target for the jaw (x, y, z) and per-axis step limit
        ph = self.phase
        target = jaw.clone()
        step = torch.full((p.shape[0], 1), self.max_step_m, device=p.device)
        sel = ph == _RETREAT
        retreat_z = pre_z if self.engage == "guide" else self.z_engage
        target = torch.where(sel[:, None], torch.stack([back_x, est[:, 1], retreat_z], -1), target)
        sel = ph == _OVER
        # over the head with the underside ``approach_m`` above the estimate's top
        target = torch.where(sel[:, None], torch.stack([est[:, 0] + self.tap_ahead_m, est[:, 1], pre_z], -1), target)
        sel = ph == _TAP
        target = torch.where(sel[:, None], torch.stack([jaw[:, 0], est[:, 1], jaw[:, 2] - self.slide_step_m], -1), target)
        step = torch.where(sel[:, None], torch.full_like(step, self.slide_step_m), step)
        sel = ph == _BACK
        # clear of the head's top before moving back over its edge (touch), or at the next height (search)
        clear_z = torch.maximum(self.z_engage, est[:, 2]) + half_stack + 0.003 if self.engage == "touch" else self.z_engage
        target = torch.where(sel[:, None], torch.stack([back_x, est[:, 1], clear_z], -1), target)
        sel = ph == _DESCEND
        target = torch.where(sel[:, None], torch.stack([back_x, est[:, 1], self.z_engage], -1), target)
        sel = ph == _SLIDE
        target = torch.where(sel[:, None], torch.stack([est[:, 0] + self.slide_past_m + 0.01, est[:, 1], self.z_engage], -1), target)
        step = torch.where(sel[:, None], torch.full_like(step, self.slide_step_m), step)
        # the jaw's target as the hand's (the same offset: the hand holds the wrench rigidly, level)
        # the IK hand covers only part of a commanded delta per step: a gain above 1 on the free moves (not on the slide
        # or the tap, whose contact checks read the motion) keeps them from creeping up on their targets
        free = (ph == _RETREAT) | (ph == _OVER) | (ph == _BACK) | (ph == _DESCEND)
        gain = torch.ones(p.shape[0], 3, device=p.device)
        gain = torch.where(free[:, None], torch.full_like(gain, self.free_gain), gain)
        # and on the height while sliding: the arm's sag otherwise holds the hand 1-3 mm below the commanded height
        gain[:, 2] = torch.where(ph == _SLIDE, torch.full_like(gain[:, 2], self.free_gain), gain[:, 2])
        move = ((gain * (target - jaw)).clamp(-step, step)) / ACTION_SCALE_M
        rot = torch.zeros_like(move)

        # TURN: WrenchTurn's circle about the jaw where the hand put it when the slide stopped
        turning = ph == _TURN
        theta = ((self.t_phase + 1).float() * math.radians(self.rate_deg)).clamp(max=math.radians(self.final_deg))
        turn = _rot_z(-theta)
        arm = self.p0 - self.c
        arm[:, 2] = 0
        hand = self.c + (turn @ arm[..., None])[..., 0]
        # at the height the jaw slid in at (the hand may have sunk while the head stopped the jaw)
        hand[:, 2] = self.z_engage - self.press_m
        turn_err = hand - p
        turn_err[:, 2] = turn_err[:, 2] * self.free_gain
        turn_move = turn_err.clamp(-0.01, 0.01) / ACTION_SCALE_M
        turn_rot = (matrix_to_axis_angle(turn @ self.r0 @ r.transpose(-1, -2)) / ROT_SCALE_RAD).clamp(-1, 1)
        move = torch.where(turning[:, None], turn_move, move)
        rot = torch.where(turning[:, None], turn_rot, rot)

        self.prev2_z = self.prev_jaw[:, 2]
        self.prev_jaw = jaw
        self.t_phase = self.t_phase + 1
        return torch.cat([move.clamp(-1, 1), rot], -1)


OFF_HEAD_POLICIES = {
    # the fixture probe: the support as a guide, then the level turn
    "engage_guide_turn": partial(WrenchEngageTurn, engage="guide"),
    # no support: at the estimate's height, then a level, a fast and a push-down turn
    "engage_estimate_turn": partial(WrenchEngageTurn, engage="estimate"),
    "engage_estimate_fast_turn": partial(WrenchEngageTurn, engage="estimate", rate_deg=6.0),
    "engage_estimate_push_turn": partial(WrenchEngageTurn, engage="estimate", press_m=0.003),
    # and a lift turn: the hand held 2 mm above the engaged height against the arm's and the grasp's sag while turning
    # (added after the first funnel, from traces on seeds 0-15, outside the funnel's 1000-1039)
    "engage_estimate_lift_turn": partial(WrenchEngageTurn, engage="estimate", press_m=-0.002),
    # no support: a vertical search about the estimate, and a touch probe of the head's top
    "engage_search_turn": partial(WrenchEngageTurn, engage="search"),
    "engage_touch_turn": partial(WrenchEngageTurn, engage="touch"),
    "engage_touch_fast_turn": partial(WrenchEngageTurn, engage="touch", rate_deg=6.0),
}
OFF_HEAD_SEARCHES = tuple(k for k in OFF_HEAD_POLICIES if k != "engage_guide_turn")
"""The no-support strategies of the ``off_head`` funnel (``fixture-bench evidence --probe engage_guide_turn --searches ...``)."""
WRENCH_POLICIES.update(OFF_HEAD_POLICIES)


# ---------------------------------------------------------------------------------------------------------------- #
# The same engage-then-turn written for an impedance mode's accumulated target (pd_ee_impedance_pose_held; run
# wrapped in WithCommandedTarget): go-to moves are measured from the commanded target, pushes accumulate
# (docs/tasks/wrench.md, "Under the compliant mode, policies written for the accumulated target")
# ---------------------------------------------------------------------------------------------------------------- #
IMPEDANCE_FREE_LAG_S = 2.0 / math.sqrt(FRANKA_TRANSLATIONAL_STIFFNESS)
"""D / K of the impedance modes' translation (libfranka's K = 150 N/m, D = 2 sqrt(K)), seconds: a hand following a
target that moves at v in free space lags it by v D / K."""
CONTROL_DT_S = 0.05
"""The task's control period (20 Hz), seconds."""


@dataclass
class WrenchEngageTurnAccumulated(WrenchEngageTurn):
    """:class:`WrenchEngageTurn` for the accumulated target: the same engagements and phases, rewritten for a
    compliant hand whose action moves its impedance target (the commanded target, position and orientation, comes in
    the extras from ``WithCommandedTarget``). Uses only what a policy sees: the estimate, the hand's pose and motion,
    and its own commanded target.

    - Go-to moves (short of the head, over it, back, down to the slide's height, the slide's across line, the turn's
      circle and rotation) put the commanded target at the goal and let the hand settle; "arrived" is within
      ``tolerance_m`` and moved less than ``settled_m`` in the last step, or ``max_goto_steps`` spent.
    - Pushes accumulate: the descent onto the support or the head's top (``descend_step_m`` per step), the slide onto
      the head (``accum_slide_step_m`` per step; a jaw stopped short of the head, at its mouth, keeps being pushed, the
      spring's force growing to the controller's lead bound). A contact is a hand that stops while the target leads it
      by more than free motion does (speed x D/K).
    - The jaw's height is servoed: the commanded height is the goal plus an integral of the observed jaw height's
      error (``servo_gain`` per step, on steps the hand moves slowly), which takes up the arm's sag under the
      wrench's load (~7 mm at K = 150 N/m). ``guide`` presses the jaw onto the support with ``press_force_n`` while
      sliding and turning (the correction frozen at its free-space value, the target ``press_force_n / K`` below the
      landing height): the support, not the hand, then sets the jaw's height. Without a support the servo goes on,
      its goal the slide's height; ``press_m`` shifts the turn's goal down (> 0) or up.
    - The slide sways across (``dither_m``, ``dither_period_steps``) so that the jaw's mouth finds the flats.
    - The turn: the commanded target carried along a circle about the estimate's axis (x-y) and rotated by the same
      angle, ``rate_deg`` per step up to ``final_deg``, from the hand's position at the turn's start plus
      ``turn_push_m`` toward the axis (the jaw kept pressed onto the head) and the commanded orientation there.

    The retreat (``hold_height``: first across at the start height, then down at ``lower_step_m`` a step) and the
    constants were set on seeds 0-15 (docs/tasks/wrench.md has the values and what they gave there)."""

    back_m: float = 0.0275
    """The jaw's centre is brought this far short of the estimate before it descends, metres: the jaw (13.6 mm behind its
    centre to 16 mm ahead) then lands on the support whole, its back 8 mm inside the support's back edge and its arms'
    tips 8 mm short of the head's corners, each margin past the grasp's ±5 mm (at the IK policies' 32 mm the back
    overhangs the edge and, the compliant hand pitching the wrench, catches on the support's back face)."""
    accum_slide_step_m: float = 0.004
    """Advance of the target per control step while sliding onto the head (the IK slide's measured hand speed,
    ~3.5 mm a step at its 10 mm command)."""
    descend_step_m: float = 0.004
    """Descent of the target per control step while lowering onto the support or tapping the head's top."""
    press_force_n: float = 2.0
    """``guide``: the force the jaw is pressed onto the support with while sliding and turning, N: the target sits
    ``press_force_n / K`` below the landing height plus the servo's sag correction learned in free space (frozen there)."""
    stiffness_n_m: float = FRANKA_TRANSLATIONAL_STIFFNESS
    """The controller's translational K (N/m), to turn ``press_force_n`` into the target's depth."""
    free_lag_s: float = IMPEDANCE_FREE_LAG_S
    """D / K of the controller (s)."""
    settled_m: float = 0.002
    """A go-to has arrived once the jaw moved less than this over the last step (the compliant hand overshoots)."""
    lower_step_m: float = 0.004
    """Largest vertical move of the target per step on the go-to moves, metres (a slower descent overshoots less)."""
    hold_height: bool = True
    """The retreat holds the start height until the jaw is short of the head, then lowers (False: both at once)."""
    max_goto_steps: int = 15
    """A go-to phase ends after this many steps even if the hand has not settled, control steps."""
    servo_gain: float = 0.1
    """Integral gain of the height servo, per control step (the commanded height grows by this x the error)."""
    servo_window_m: float = 0.004
    """The error the servo integrates is clamped to this, metres."""
    servo_still_m: float = 0.0015
    """The servo integrates only on steps the jaw moved less than this vertically (no wind-up on long moves), metres."""
    servo_max_m: float = 0.02
    """Bound on the servo's correction, metres."""
    contact_still_m: float = 0.0003
    """A descent step that moved the jaw less than this (either way) may be a contact, metres."""
    stall_steps: int = 2
    """Consecutive blocked slide steps that make a contact."""
    dither_m: float = 0.010
    """The slide's target sways across (y) this far either side of the estimate's line, metres (K x it = 1.5 N). The jaw's
    mouth has 0.1 mm of clearance on the flats, and the estimate's σ is 1 mm: an arm's tip meets the hex's slanted face
    by a corner, where at the friction of 0.6 a push along x alone jams (the face is 30° off x); a push across frees
    it. The stiff IK hand forced its way there, the compliant one stops."""
    dither_period_steps: int = 16
    """The sway's period, control steps."""
    turn_push_m: float = 0.01
    """The turn's target leads the hand toward the bolt's axis by this when the turn starts, metres (K x it presses the
    jaw onto the head: 1.5 N)."""
    near_m: float = 0.010
    """A slide stopped with the jaw more than this short of the estimate is at the head's mouth, not seated: keep
    pushing, metres (the jaw's position from the hand's pose is known to the grasp's ±5 mm)."""

    def reset(self, mask: torch.Tensor | None = None):
        super().reset(mask)
        n, dev = self.num_envs, self.device
        if mask is None:
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            self.iz = torch.zeros(n, device=dev)
            self.stalls = torch.zeros(n, dtype=torch.long, device=dev)
            self.z_start = torch.zeros(n, device=dev)
            self.lowering = torch.zeros(n, dtype=torch.bool, device=dev)
            self.q0 = torch.zeros(n, 4, device=dev)
            self.q0[:, 0] = 1
        self.iz[mask] = 0
        self.stalls[mask] = 0
        self.lowering[mask] = False

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        tcp = extra["tcp_pose"]
        p, r = tcp[:, :3], quaternion_to_matrix(tcp[:, 3:])
        cmd, cmd_q = commanded_target(extra), commanded_target_quat(extra)
        n, dev = p.shape[0], p.device
        ahead = (r @ torch.tensor([self.grasp_distance_m, 0.0, 0.0], device=dev)[:, None])[..., 0]
        jaw, cmd_jaw = p + ahead, cmd + ahead  # the jaw where the hand, and where the commanded target, put it
        lead = cmd - p
        first = ~self.started
        self.est = torch.where(first[:, None], extra["bolt_pos_estimate"], self.est)
        self.prev_jaw = torch.where(first[:, None], jaw, self.prev_jaw)
        self.z_start = torch.where(first, cmd_jaw[:, 2], self.z_start)
        self.started = torch.ones_like(self.started)
        est = self.est
        moved = jaw - self.prev_jaw
        still = torch.linalg.norm(moved, dim=-1) < self.settled_m
        half_stack = (self.head_height_m + self.wrench_thickness_m) / 2
        offsets = torch.tensor(self.search_offsets_m, device=dev)
        back_x = est[:, 0] - self.back_m
        pre_z = est[:, 2] + half_stack + self.approach_m
        if self.engage in ("estimate", "search"):
            self.z_engage = torch.where(first, est[:, 2] + (offsets[0] if self.engage == "search" else 0.0), self.z_engage)
        clear_z = torch.maximum(self.z_engage, est[:, 2]) + half_stack + 0.003 if self.engage == "touch" else self.z_engage

        def at(goal, phase):  # a go-to phase has arrived (or spent its steps across: never before its height)
            close_z = (jaw[:, 2] - goal[:, 2]).abs() < self.tolerance_m
            close = ((jaw[:, :2] - goal[:, :2]).abs() < self.tolerance_m).all(-1) & close_z & still
            # (guide: its descent onto the support finds the height, so the retreat's timeout needs none)
            timeout = (self.t_phase >= self.max_goto_steps) & (close_z | (self.engage == "guide"))
            return (self.phase == phase) & (close | timeout)

        # --- phase transitions (each env at most one per step)
        ph = self.phase
        # the retreat holds the start height until the jaw is short of the head (the servo meanwhile learns the sag), then
        # descends: a compliant hand sent down 10-30 mm at once overshoots by the sag and more, under the head
        near_xy = ((jaw[:, 0] - back_x).abs() < 2 * self.tolerance_m) & ((jaw[:, 1] - est[:, 1]).abs() < 2 * self.tolerance_m)
        self.lowering = (self.lowering | near_xy | (not self.hold_height)) & (ph == _RETREAT)
        retreat_z = torch.where(self.lowering, pre_z if self.engage == "guide" else self.z_engage, self.z_start)
        retreat_goal = torch.stack([back_x, est[:, 1], retreat_z], -1)
        if self.engage == "touch":
            self._enter(ph == _RETREAT, _OVER)
        else:
            self._enter(at(retreat_goal, _RETREAT), _TAP if self.engage == "guide" else _SLIDE)
        over_goal = torch.stack([est[:, 0] + self.tap_ahead_m, est[:, 1], pre_z], -1)
        self._enter(at(over_goal, _OVER), _TAP)
        # TAP: the target descends; the hand has landed when it stops while the target leads it down by more than
        # free motion at the descent's speed
        free_lag_down = self.free_lag_s * self.descend_step_m / CONTROL_DT_S
        landed = (ph == _TAP) & (self.t_phase >= 3) & (moved[:, 2].abs() < self.contact_still_m) & (-lead[:, 2] > free_lag_down)
        if self.engage == "guide":
            self.z_engage = torch.where(landed, jaw[:, 2], self.z_engage)
            self._enter(landed, _SLIDE)
        else:
            self.z_engage = torch.where(landed, jaw[:, 2] + self.touch_bias_m - half_stack, self.z_engage)
            self._enter(landed, _BACK)
        back_goal = torch.stack([back_x, est[:, 1], clear_z], -1)
        self._enter(at(back_goal, _BACK), _DESCEND)
        descend_goal = torch.stack([back_x, est[:, 1], self.z_engage], -1)
        self._enter(at(descend_goal, _DESCEND), _SLIDE)
        # SLIDE: blocked = not advancing while the target leads along x by more than free motion; near the estimate
        # that is the head stopping the seated jaw, short of it the mouth (pushed on); past it unstopped = missed
        free_lag_x = self.free_lag_s * self.accum_slide_step_m / CONTROL_DT_S
        blocked = (ph == _SLIDE) & (self.t_phase >= 2) & (moved[:, 0] < self.stall_m) & (lead[:, 0] > free_lag_x)
        self.stalls = torch.where(blocked, self.stalls + 1, torch.zeros_like(self.stalls))
        engaged = (ph == _SLIDE) & (self.stalls >= self.stall_steps) & (jaw[:, 0] > est[:, 0] - self.near_m)
        missed = (ph == _SLIDE) & (jaw[:, 0] > est[:, 0] + self.slide_past_m)
        missed = self._retry_search(missed, est, offsets)
        start_turn = engaged | missed
        # the turn starts from the hand's pose, its target ``turn_push_m`` on toward the axis (keeps the jaw seated without
        # the slide's whole lead, which drives the jaw up the head)
        radial = est - p
        radial[:, 2] = 0
        radial = radial / torch.linalg.norm(radial, dim=-1, keepdim=True).clamp(min=1e-6)
        self.p0 = torch.where(start_turn[:, None], p + self.turn_push_m * radial, self.p0)
        self.q0 = torch.where(start_turn[:, None], cmd_q, self.q0)
        self.c = torch.where(start_turn[:, None], est, self.c)
        self._enter(start_turn, _TURN)
        self.stalls = torch.where(start_turn, torch.zeros_like(self.stalls), self.stalls)

        # --- each phase's goal for the jaw (go-to, from the commanded jaw) and the pushes (accumulated)
        ph = self.phase
        goal = cmd_jaw.clone()
        goal = torch.where((ph == _RETREAT)[:, None], retreat_goal, goal)
        goal = torch.where((ph == _OVER)[:, None], over_goal, goal)
        goal = torch.where((ph == _BACK)[:, None], back_goal, goal)
        goal = torch.where((ph == _DESCEND)[:, None], descend_goal, goal)
        tap_goal = torch.stack([cmd_jaw[:, 0], est[:, 1], cmd_jaw[:, 2]], -1)  # x held, y onto the estimate
        goal = torch.where((ph == _TAP)[:, None], tap_goal, goal)
        sliding = ph == _SLIDE
        # guide: pressed onto the support with press_force_n (the sag correction frozen, so the push stays that force)
        press_z = self.z_engage - self.press_force_n / self.stiffness_n_m
        sway = self.dither_m * torch.sin(2 * math.pi * self.t_phase.float() / self.dither_period_steps)
        slide_goal = torch.stack([cmd_jaw[:, 0], est[:, 1] + sway, press_z if self.engage == "guide" else self.z_engage], -1)
        goal = torch.where(sliding[:, None], slide_goal, goal)
        # the height servo: on every phase that holds a height without the support under the jaw
        servoed = (ph == _RETREAT) | (ph == _OVER) | (ph == _BACK) | (ph == _DESCEND)
        if self.engage != "guide":
            servoed = servoed | sliding | (ph == _TURN)
        corrected = servoed | ((sliding | (ph == _TURN)) if self.engage == "guide" else False)
        turn_z = press_z if self.engage == "guide" else self.z_engage - self.press_m
        goal_z = torch.where(ph == _TURN, turn_z, goal[:, 2])
        err = goal_z - jaw[:, 2]
        # integrate while the hand is slow (the sag is static; no wind-up over a long move), the error clamped
        integrate = servoed & (moved[:, 2].abs() < self.servo_still_m)
        step_err = err.clamp(-self.servo_window_m, self.servo_window_m)
        self.iz = torch.where(integrate, (self.iz + self.servo_gain * step_err).clamp(-self.servo_max_m, self.servo_max_m), self.iz)
        goal[:, 2] = goal[:, 2] + torch.where(corrected, self.iz, torch.zeros_like(self.iz))
        move = (goal - cmd_jaw).clamp(-self.max_step_m, self.max_step_m)
        move[:, 2] = move[:, 2].clamp(-self.lower_step_m, self.lower_step_m)
        move[:, 2] = torch.where(ph == _TAP, torch.full_like(move[:, 2], -self.descend_step_m), move[:, 2])
        move[:, 0] = torch.where(sliding, torch.full_like(move[:, 0], self.accum_slide_step_m), move[:, 0])
        rot = torch.zeros(n, 3, device=dev)

        # TURN: the commanded pose carried about the estimate's axis from where it was when the slide stopped
        turning = ph == _TURN
        theta = ((self.t_phase + 1).float() * math.radians(self.rate_deg)).clamp(max=math.radians(self.final_deg))
        turn = _rot_z(-theta)
        arm = self.p0 - self.c
        arm[:, 2] = 0
        hand = self.c + (turn @ arm[..., None])[..., 0]
        hand[:, 2] = cmd[:, 2] + (turn_z + torch.where(corrected, self.iz, torch.zeros_like(self.iz)) - cmd_jaw[:, 2])
        turn_move = (hand - cmd).clamp(-self.max_step_m, self.max_step_m)
        want = turn @ quaternion_to_matrix(self.q0)
        turn_rot = (matrix_to_axis_angle(want @ quaternion_to_matrix(cmd_q).transpose(-1, -2)) / ROT_SCALE_RAD).clamp(-1, 1)
        move = torch.where(turning[:, None], turn_move, move)
        rot = torch.where(turning[:, None], turn_rot, rot)

        self.prev_jaw = jaw
        self.t_phase = self.t_phase + 1
        return torch.cat([(move / ACTION_SCALE_M).clamp(-1, 1), rot], -1)


ACCUM_OVERRIDES = {
    # the fixture probe lowers onto the support at once and at full speed: its descent onto the support finds the
    # height, and it slides and turns pressed onto it (constants of seeds 0-15)
    "engage_guide_turn": dict(hold_height=False, lower_step_m=0.02, max_goto_steps=8),
}
"""Settings of an ``OFF_HEAD_POLICIES`` entry that differ for its accumulated-target version."""
OFF_HEAD_ACCUM_POLICIES = {
    # each off_head policy with the same engagement and turn, rewritten for the accumulated target (the no-support
    # ones servo the height against the sag)
    f"{name}_accum": partial(WrenchEngageTurnAccumulated, **{**p.keywords, **ACCUM_OVERRIDES.get(name, {})})
    for name, p in OFF_HEAD_POLICIES.items()
}
OFF_HEAD_ACCUM_SEARCHES = tuple(k for k in OFF_HEAD_ACCUM_POLICIES if k != "engage_guide_turn_accum")
"""The no-support strategies of the ``off_head`` funnel under the accumulated target."""
WRENCH_POLICIES.update(OFF_HEAD_ACCUM_POLICIES)
register_task("FixtureWrench-v1", WRENCH_POLICIES, FUNNEL_PLAN)
