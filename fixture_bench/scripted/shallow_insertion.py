"""FixtureShallowInsertion-v1's scripted policies (action: dx, dz, dpitch, gripper; ±1 = ±2 cm, ±0.1 rad, > 0 opens) and its funnel plan."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_invert, quaternion_multiply, quaternion_to_matrix

from fixture_bench.scene.impedance import FRANKA_TRANSLATIONAL_STIFFNESS
from fixture_bench.scripted.common import (ACTION_SCALE_M, COMMANDED_TARGET_QUAT_KEY, ROT_SCALE_RAD, FunnelPlan, commanded_target,
                                           noise_and_timing, register_task, toward)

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
        d0 = toward(edge[:, [0, 2]], start[:, [0, 2]], 0.01)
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


FACE_RELEASES = ("slide", "press")


@dataclass
class FacePinchRelease(ShallowInsertProbe):
    """Kim & Seo's release under the face pinch (``task_config={"grasp": "face_pinch", ...}``): the edge found and
    seated as ``ShallowInsertProbe`` does (``strategy``), rotated down about it to ``release_deg``; then the hand
    slides ``slide_m`` along its finger axis toward the end wall still pinching, opens (to the thickness + the task's
    gap), and withdraws along its finger axis, the fingers sliding out along the battery's faces, then lifts.

    ``release="press"``: the Panda's fingers are coupled, so "one finger presses while the other withdraws" is the
    hand lowered along the battery's normal by ``press_m`` after opening (the upper finger onto the top face, the
    lower one away from the bottom face) and pitched ``press_flatter_deg`` flatter than the battery, held so during
    the withdrawal. Uses only what a policy sees (the estimate, the TCP pose, the held battery's pose and edge)."""

    release: str = "slide"
    """One of ``FACE_RELEASES``."""
    hover_m: float = 0.0015
    """Height of the edge above the estimated top while sliding onto the stop: lower than the sides probe's 3 mm, as
    the tilted end face's upper corner leads the edge by up to 3.9 mm in height at 40 deg, and 3 + 3.9 mm above the
    top reaches the 8 mm stop's top edge (traced on seed 1000: the edge rode over the stop)."""
    release_deg: float = 28.0
    """Tilt at which the rotation stops (pre-registered from the fingers' collision hulls: the lower finger clears
    the slot floor by 7 mm at 28 deg with the edge on the floor; docs/tasks/shallow_insertion.md)."""
    slide_m: float = 0.01
    """Slide along the finger axis toward the end wall, pinched, before opening."""
    slide_step_face_m: float = 0.002
    """That slide per step."""
    open_steps: int = 2
    """Steps holding still with the fingers open before withdrawing."""
    withdraw_m: float = 0.06
    """Withdrawal along the finger axis (the fingers out of the battery: they reach 5.4 cm past the TCP's 1.2 cm)."""
    withdraw_step_m: float = 0.005
    """Withdrawal per step."""
    press_m: float = 0.0035
    """``press``: how far the hand is lowered along the battery's normal after opening (half the 4 mm gap + 1.5 mm)."""
    press_flatter_deg: float = 4.0
    """``press``: how much flatter than the battery the hand is pitched while withdrawing."""

    def __post_init__(self):
        if self.release not in FACE_RELEASES:
            raise ValueError(f"unknown release {self.release!r}; allowed: {', '.join(FACE_RELEASES)}")
        if self.strategy == "drop":
            raise ValueError("FacePinchRelease takes strategy 'stop' or 'wall', got 'drop'")
        super().__post_init__()

    def _hand_quat(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        # the hand's orientation the release's directions and the press's pitch are taken from: the TCP's
        return extra["tcp_pose"][:, 3:]

    def _probe_actions(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        # the parent's phases up to the rotation (an accumulated-target version replaces them)
        return ShallowInsertProbe.__call__(self, extra)

    def __call__(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        seat_phase = 2 if self.strategy == "stop" else 3
        rotate, first = seat_phase + 1, seat_phase + 2  # the parent's rotation phase; the parent opens at `first`
        before, steps_before = self.phase.clone(), self.phase_steps.clone()
        a = self._probe_actions(extra)
        n, dev = a.shape[0], a.device
        k = before - first  # this release's phase: 0 slide, 1 open, 2 withdraw, 3 lift
        r = quaternion_to_matrix(self._hand_quat(extra))
        fingers = r[:, :, 2]  # the TCP's z axis: along the fingers, toward the tips
        f_xz = torch.stack([fingers[:, 0], fingers[:, 2]], -1)
        f_xz = f_xz / torch.linalg.norm(f_xz, dim=-1, keepdim=True).clamp(min=1e-9)
        hand_tilt = torch.atan2(-f_xz[:, 1], f_xz[:, 0])
        bat = quaternion_to_matrix(extra["battery_pose"][:, 3:])
        tilt = torch.acos(bat[:, 2, 2].abs().clamp(max=1.0))
        normal = torch.stack([torch.sin(hand_tilt), torch.cos(hand_tilt)], -1)  # the battery's normal in x-z, as the hand holds it
        out = a.clone()
        # a start already flatter than release_deg holds still instead of the parent's one rotation step
        hold = (before == rotate) & (tilt <= math.radians(self.release_deg))
        out[:, :3] = torch.where(hold[:, None], torch.zeros_like(out[:, :3]), out[:, :3])
        act = k >= 0
        slide = k == 0
        opening = k == 1
        withdraw = k == 2
        lift = k >= 3
        mv = torch.zeros(n, 2, device=dev)
        mv = torch.where(slide[:, None], f_xz * self.slide_step_face_m, mv)
        mv = torch.where(withdraw[:, None], -f_xz * self.withdraw_step_m, mv)
        mv = torch.where(lift[:, None], torch.tensor([0.0, 0.01], device=dev).expand(n, 2), mv)
        dpitch = torch.zeros(n, device=dev)
        if self.release == "press":
            # the first open step lowers the hand along -normal by press_m; then the pitch follows the battery, flatter
            first_open = opening & (steps_before == 0)
            mv = torch.where(first_open[:, None], -normal * self.press_m, mv)
            target = tilt - math.radians(self.press_flatter_deg)
            dpitch = torch.where(withdraw | (opening & ~first_open), -(hand_tilt - target), dpitch)
        out[:, 0] = torch.where(act, mv[:, 0] / ACTION_SCALE_M, out[:, 0])
        out[:, 1] = torch.where(act, mv[:, 1] / ACTION_SCALE_M, out[:, 1])
        out[:, 2] = torch.where(act, (dpitch / ROT_SCALE_RAD).clamp(-1, 1), out[:, 2])
        out[:, 3] = torch.where(act, torch.where(slide, -1.0, 1.0), out[:, 3])
        done = (slide & (steps_before + 1 >= round(self.slide_m / self.slide_step_face_m))) \
            | (opening & (steps_before + 1 >= self.open_steps)) \
            | (withdraw & (steps_before + 1 >= math.ceil(self.withdraw_m / self.withdraw_step_m)))
        self.phase = torch.where(act, before + done.long(), self.phase)
        self.phase_steps = torch.where(act, torch.where(done, 0, steps_before + 1), self.phase_steps)
        return out.clamp(-1, 1)




# ---------------------------------------------------------------------------------------------------------------
# The face-pinch release written for the impedance mode's accumulated target (pd_ee_impedance_planar_pitch_gripper,
# run wrapped in WithCommandedTarget), as the peg's *_accum policies: every go-to move (to the search's start, the
# slide's hover height, the drag's press height, the circle about the edge) is measured from the commanded target,
# so the target stops at the goal and the compliant hand settles there; every push (the slide onto the stop, the
# drag into the end wall, the seat, the release's slide and withdrawal) keeps accumulating, up to the controller's
# bound on the target's lead. A stall is the edge not advancing while the target leads the hand along the slide by
# more than free motion does.

IMPEDANCE_FREE_LAG_S = 2.0 / math.sqrt(FRANKA_TRANSLATIONAL_STIFFNESS)
"""D / K of the mode's translation (libfranka's K = 150 N/m, D = 2 sqrt(K)), seconds: a hand following a target that
moves at v in free space lags it by v D / K."""
CONTROL_DT_S = 0.05
"""The task's control period (20 Hz), seconds."""
GRAVITY_M_S2 = 9.81
SETTLED_M = 0.001
"""Arrived at a go-to point: within 2 mm of it and moved less than this over the last control step."""


@dataclass
class FacePinchReleaseAccumulated(FacePinchRelease):
    """``FacePinchRelease`` (strategy ``stop`` or ``wall``) for the accumulated target: the same phases and constants;
    go-to moves from the commanded target, pushes accumulated (above). The drag presses the edge onto the floor with
    ``press_force_n`` (the target ``press_force_n / K`` below the measured floor: the IK search's ``press_m`` is a depth
    under a stiff hand). The hand orientation the release uses is the commanded one."""

    slide_step_m: float = 0.002
    """Advance of the target per control step while sliding onto the stop or dragging into the end wall (the IK
    policies' 4 mm per step lifts the tilted battery's edge on the soft wrist and rides it over the 8 mm stop; 2 mm,
    the peg's accumulated slide, chosen on development seeds 2000-2007: 7/8 and 5/8 against 3/8 and 3/8 at 4 mm)."""
    press_force_n: float = 0.002 * FRANKA_TRANSLATIONAL_STIFFNESS
    """``wall``: the drag's press onto the floor, N (default K x the IK search's 2 mm, 0.3 N)."""
    stiffness_n_m: float = FRANKA_TRANSLATIONAL_STIFFNESS
    """The controller's translational K (N/m), to turn the press force into the target's depth below the floor."""
    free_lag_s: float = IMPEDANCE_FREE_LAG_S
    """D / K of the controller (s)."""
    settled_m: float = SETTLED_M
    """Arrived at the start: within 2 mm of it and moved less than this over the last step."""
    held_mass_kg: float = 0.065 * 0.040 * 0.005 * 2500.0
    """The battery's design mass (the task's 65 x 40 x 5 mm at 2.5 g/cm³, 32.5 g), known to the policy as its
    geometry is: its weight sags the compliant hand by m g / K (2.1 mm), uncompensated by the controller."""

    def _hand_quat(self, extra):
        if COMMANDED_TARGET_QUAT_KEY not in extra:
            commanded_target(extra)  # the clear error: run it wrapped in WithCommandedTarget
            raise ValueError(f"this policy needs the commanded orientation ({COMMANDED_TARGET_QUAT_KEY!r}) too")
        return extra[COMMANDED_TARGET_QUAT_KEY]

    def _probe_actions(self, extra: dict[str, torch.Tensor]) -> torch.Tensor:
        """``ShallowInsertProbe.__call__``'s phases (find the end, seat, rotate, open, pull up) on the commanded target."""
        edge = extra["battery_edge_pos"]
        tcp = extra["tcp_pose"][:, :3]
        cmd = commanded_target(extra)
        lead = cmd - tcp
        cmd_edge = edge + lead  # where the commanded target would put the edge (the grasp's offset now)
        est = extra["slot_pos_estimate"]
        n, dev = edge.shape[0], edge.device
        tilt = torch.acos(quaternion_to_matrix(extra["battery_pose"][:, 3:])[:, 2, 2].abs().clamp(max=1.0))
        end_x = est[:, 0] + self.slot_half_length_m
        top_z = est[:, 2] + self.slot_depth_m
        start = torch.stack([end_x - self.start_in_m, edge[:, 1], top_z + self.hover_m], -1)
        a = torch.zeros(n, 4, device=dev)
        a[:, -1] = -1.0
        p = self.phase
        # the held battery's weight sags the hand by m g / K below its target: the go-to goals are raised by as much,
        # so the edge, not the target, reaches them
        moved = torch.linalg.norm(edge - self.prev_edge, dim=-1)
        goal = start + torch.tensor([0.0, 0.0, self.held_mass_kg * GRAVITY_M_S2 / self.stiffness_n_m], device=dev)
        # phase 0: the target to the search's start; wait for the hand to come to rest there
        a[:, :2] = torch.where((p == 0)[:, None], toward(cmd_edge[:, [0, 2]], goal[:, [0, 2]], 0.01), a[:, :2])
        still = moved < self.settled_m
        at_start = (p == 0) & (torch.linalg.norm(edge[:, [0, 2]] - start[:, [0, 2]], dim=-1) < 0.002) & still
        advance = edge[:, 0] - self.prev_edge[:, 0]
        free_lag = self.free_lag_s * self.slide_step_m / CONTROL_DT_S
        blocked = (advance < self.stall_m) & (lead[:, 0] > free_lag)
        p1 = p == 1
        if self.strategy == "stop":
            # phase 1: slide toward +x (accumulated), the height a go-to at the hover height
            slide = torch.stack([torch.full((n,), self.slide_step_m / ACTION_SCALE_M, device=dev),
                                 ((goal[:, 2] - cmd_edge[:, 2]).clamp(-0.005, 0.005)) / ACTION_SCALE_M], -1)
            a[:, :2] = torch.where(p1[:, None], slide, a[:, :2])
            self.stalls = torch.where(p1 & blocked, self.stalls + 1, torch.zeros_like(self.stalls))
            done1 = p1 & ((self.stalls >= 2) | (edge[:, 0] > end_x + self.max_past_m))
            done2 = torch.zeros_like(done1)
        else:
            # phase 1: the target descends 2 mm per step (accumulated) until the edge stops on the floor while the
            # target leads it down by more than free motion
            down = torch.zeros(n, 2, device=dev)
            down[:, 1] = -0.002 / ACTION_SCALE_M
            a[:, :2] = torch.where(p1[:, None], down, a[:, :2])
            lag_down = self.free_lag_s * 0.002 / CONTROL_DT_S
            done1 = p1 & (self.phase_steps >= 2) & ((self.prev_edge[:, 2] - edge[:, 2]).abs() < 0.0003) & (-lead[:, 2] > lag_down)
            self.surface_z = torch.where(done1, edge[:, 2], self.surface_z)
            # phase 2: drag toward +x (accumulated), pressed onto the floor with press_force_n (go-to height)
            p2 = p == 2
            z_goal = self.surface_z - self.press_force_n / self.stiffness_n_m
            drag = torch.stack([torch.full((n,), self.slide_step_m / ACTION_SCALE_M, device=dev),
                                ((z_goal - cmd_edge[:, 2]).clamp(-0.005, 0.005)) / ACTION_SCALE_M], -1)
            a[:, :2] = torch.where(p2[:, None], drag, a[:, :2])
            self.stalls = torch.where(p2 & blocked, self.stalls + 1, torch.zeros_like(self.stalls))
            done2 = p2 & ((self.stalls >= 2) | (edge[:, 0] > end_x + self.max_past_m))
        # seat: push the edge down and toward +x (accumulated)
        seat_phase = 2 if self.strategy == "stop" else 3
        ps = p == seat_phase
        seat = torch.tensor([0.001 / ACTION_SCALE_M, -0.003 / ACTION_SCALE_M], device=dev).expand(n, 2)
        a[:, :2] = torch.where(ps[:, None], seat, a[:, :2])
        done_seat = ps & (self.phase_steps >= self.seat_steps - 1)
        # rotate about the edge: the target placed as the IK mode places it, from the hand's pose (the next point of the
        # circle about the edge through the TCP, the pitch the hand's plus rotate_rad), whatever the slide and the seat
        # left it leading by: a target still leading along +x pushes the hand's top forward and steepens the battery
        # about its edge; a pitch target leading by the whole rotation turns the soft wrist (10 N·m/rad) about the TCP
        pr = p == seat_phase + 1
        v = tcp - edge
        ang = torch.full((n,), -self.rotate_rad, device=dev)
        c, s = torch.cos(ang), torch.sin(ang)
        vx = c * v[:, 0] + s * v[:, 2]
        vz = -s * v[:, 0] + c * v[:, 2]
        goal_tcp = torch.stack([edge[:, 0] + vx + 0.0005, edge[:, 2] + vz - 0.001], -1)
        rel = quaternion_to_matrix(quaternion_multiply(extra["tcp_pose"][:, 3:], quaternion_invert(self._hand_quat(extra))))
        pitch_lag = torch.atan2(rel[:, 0, 2], rel[:, 2, 2])  # the hand's pitch from the commanded one, about y
        rot = torch.cat([((goal_tcp - cmd[:, [0, 2]]) / ACTION_SCALE_M), ((pitch_lag + ang) / ROT_SCALE_RAD)[:, None]], -1)
        a[:, :3] = torch.where(pr[:, None], rot, a[:, :3])
        done_rot = pr & (tilt <= math.radians(self.release_deg))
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
    # under task_config grasp="face_pinch" (Kim & Seo's release; docs/tasks/shallow_insertion.md)
    "face_stop_probe": partial(FacePinchRelease, strategy="stop"),
    "face_wall_search": partial(FacePinchRelease, strategy="wall"),
    "face_slow_release": partial(FacePinchRelease, strategy="wall", withdraw_step_m=0.0015),
    "face_press_flat": partial(FacePinchRelease, strategy="wall", release="press"),
    # the same with the withdrawal at the action's 2 cm per step (after the pre-registered funnel: its traces showed
    # the withdrawing lower finger dragging the battery toward the hand; docs/tasks/shallow_insertion.md)
    "face_stop_probe_fast": partial(FacePinchRelease, strategy="stop", withdraw_step_m=0.02),
    "face_wall_search_fast": partial(FacePinchRelease, strategy="wall", withdraw_step_m=0.02),
    "face_press_flat_fast": partial(FacePinchRelease, strategy="wall", release="press", withdraw_step_m=0.02),
    # the same for pd_ee_impedance_planar_pitch_gripper's accumulated target (run wrapped in WithCommandedTarget)
    "face_stop_probe_accum": partial(FacePinchReleaseAccumulated, strategy="stop"),
    "face_wall_search_accum": partial(FacePinchReleaseAccumulated, strategy="wall"),
    "face_slow_release_accum": partial(FacePinchReleaseAccumulated, strategy="wall", withdraw_step_m=0.0015),
    "face_press_flat_accum": partial(FacePinchReleaseAccumulated, strategy="wall", release="press"),
    "face_stop_probe_fast_accum": partial(FacePinchReleaseAccumulated, strategy="stop", withdraw_step_m=0.02),
    "face_wall_search_fast_accum": partial(FacePinchReleaseAccumulated, strategy="wall", withdraw_step_m=0.02),
    "face_press_flat_fast_accum": partial(FacePinchReleaseAccumulated, strategy="wall", release="press", withdraw_step_m=0.02),
}




def funnel_parameters(env) -> dict:
    base = env.unwrapped
    c = base.cfg
    return {
        "battery_mm": [c.battery_length_m * 1000, c.battery_width_m * 1000, c.battery_thickness_m * 1000],
        "slot_depth_mm": c.slot_depth_m * 1000,
        "slot_clearance_mm": c.slot_clearance_m * 1000,
        "stop_mm": [c.stop_thickness_m * 1000, c.stop_width_m * 1000, c.stop_height_m * 1000],
        "tilt_deg": list(c.tilt_deg),
        "battery_friction": c.battery_friction,
        "phone_friction": c.phone_friction,
    } | ({} if c.grasp == "sides" else {  # the face pinch's fields (sides rows keep the keys they always had)
        "grasp": c.grasp, "jig_height_mm": c.jig_height_m * 1000, "pad_friction": c.pad_friction,
        "squeeze_force_n": c.squeeze_force_n, "open_gap_mm": c.face_pinch_open_gap_m * 1000,
    }) | noise_and_timing(env)


FUNNEL_PLAN = FunnelPlan(
    probe="stop_probe",
    searches=("wall_search", "drop_search"),
    extra_runs=(),
    targets={"probe_optimal_min": 0.80, "probe_blocking_max": 0.0, "best_search_none_max": 0.30,
             "probe_minus_best_search_min": 0.40},
    parameters=funnel_parameters,
    results_subdir="funnel_shallow_insertion",
    table="funnel_shallow_insertion.md",
    # the face pinch's release for pd_ee_impedance_planar_pitch_gripper (--probe face_stop_probe
    # --searches face_wall_search ... --accumulated-target-policies; docs/tasks/shallow_insertion.md)
    accumulated={name: f"{name}_accum" for name in (
        "face_stop_probe", "face_wall_search", "face_slow_release", "face_press_flat", "face_stop_probe_fast",
        "face_wall_search_fast", "face_press_flat_fast")},
)
"""The shallow insertion's funnel evidence: the release against the stop, against a release at the slot's end wall
and a drop, without a fixture."""
register_task("FixtureShallowInsertion-v1", SHALLOW_POLICIES, FUNNEL_PLAN)
