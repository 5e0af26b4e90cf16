"""Where a peg-insertion policy puts the peg's tip relative to the true hole: a look at a learner checkpoint, not
part of the benchmark. For each held-out episode it prints, at a few steps, the tip's offset from the hole's entrance
(x, y, z in mm), its distance from the hole's axis, its depth below the entrance, the step's dense reward, and how far
the peg has moved in the gripper since reset (its centre's shift in mm and its axis's tilt in
degrees, both in the TCP's frame; the fingers settle on the peg in the first two or three steps, about 1-1.5 mm and
up to 2-3 degrees under a zero action):

    python studies/peg_policy_tip_offsets.py RUN/checkpoints/step_00040000.pt --fixture optimal --episodes 4

A policy that hovers above the entrance (negative depth, small axis distance) found the hole and did not go in. A
grasp that gives way (the peg pivoting in the fingers as it is pushed or slid) shows as a growing shift and tilt.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch
from mani_skill.utils.structs.pose import Pose

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.harness.record import checkpoint_env_kwargs, state_checkpoint_policy
from fixture_bench.vector.single_env import make_single_env

PEG_ID = "FixturePegInsertion-v2"


def _peg_in_tcp(u) -> Pose:
    return u.agent.tcp.pose.inv() * u.peg.pose


def _grasp_change(start: Pose, now: Pose) -> tuple[float, float]:
    """(shift of the peg's centre in mm, tilt of its axis in degrees) from ``start`` to ``now``, both peg-in-TCP."""
    shift_mm = float(torch.linalg.norm(now.p - start.p, dim=-1)[0]) * 1000
    a0, a1 = start.to_transformation_matrix()[0, :3, 2], now.to_transformation_matrix()[0, :3, 2]  # the peg's axis
    tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(a0 @ a1)))))
    return shift_mm, tilt_deg


def tip_offsets(checkpoint: str, fixture: str, first_seed: int, episodes: int, steps: tuple[int, ...]) -> list[dict]:
    """One row per (episode, step in ``steps``): ``seed, step, offset_mm (x, y, z), axis_mm, depth_mm, reward,
    grasp_shift_mm, grasp_tilt_deg`` (the grasp's change since the state after reset), ``grasp_max_shift_mm,
    grasp_max_tilt_deg`` (their largest over every step so far, printed or not) and ``success_once`` (so far)."""
    policy, _ = state_checkpoint_policy(Path(checkpoint), PEG_ID)  # refuses another task's or an RGB checkpoint
    env = make_single_env(PEG_ID, fixture=fixture, obs_mode="state", reward_mode="dense", ignore_terminations=True,
                          **checkpoint_env_kwargs(Path(checkpoint), PEG_ID))  # its own control mode and task variant
    u = env.unwrapped
    rows = []
    try:
        for seed in range(first_seed, first_seed + episodes):
            obs, _ = env.reset(seed=seed)
            grasp_at_reset = _peg_in_tcp(u)
            max_shift_mm = max_tilt_deg = 0.0
            success_once = False
            for t in range(1, max(steps) + 1):
                with torch.no_grad():
                    action = policy(torch.as_tensor(obs)[None])[0]
                obs, reward, _, _, info = env.step(action.numpy())
                shift_mm, tilt_deg = _grasp_change(grasp_at_reset, _peg_in_tcp(u))
                max_shift_mm, max_tilt_deg = max(max_shift_mm, shift_mm), max(max_tilt_deg, tilt_deg)
                success_once = success_once or bool(info["success"])
                if t in steps:
                    offset = (u.peg_tip_pos - u._ref_origin)[0] * 1000
                    rows.append(dict(seed=seed, step=t, offset_mm=[round(float(v), 1) for v in offset],
                                     axis_mm=round(float(info["peg_hole_radial_distance"]) * 1000, 1),
                                     depth_mm=round(float(info["insertion_depth"]) * 1000, 1),
                                     reward=round(float(reward), 2),
                                     grasp_shift_mm=round(shift_mm, 1), grasp_tilt_deg=round(tilt_deg, 1),
                                     grasp_max_shift_mm=round(max_shift_mm, 1), grasp_max_tilt_deg=round(max_tilt_deg, 1),
                                     success_once=success_once))
    finally:
        env.close()
    return rows


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", help="a SAC or PPO checkpoint of FixturePegInsertion-v2 (state observations)")
    ap.add_argument("--fixture", default="optimal", help="the fixture mode to run it with")
    ap.add_argument("--first-seed", type=int, default=10000, help="the first held-out evaluation seed")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--steps", type=int, nargs="+", default=[5, 20, 50, 100], help="the steps to print (1-based)")
    a = ap.parse_args(argv)
    if a.episodes < 1 or min(a.steps) < 1:
        ap.error(f"--episodes and --steps must be >= 1, got {a.episodes} and {a.steps}")
    rows = tip_offsets(a.checkpoint, a.fixture, a.first_seed, a.episodes, tuple(a.steps))
    print("seed  step  tip - entrance (x, y, z) mm   axis mm  depth mm  reward  grasp shift mm  tilt deg"
          "  (max so far: shift, tilt)  success so far")
    for r in rows:
        print(f"{r['seed']:5d} {r['step']:5d}  {str(r['offset_mm']):28s} {r['axis_mm']:7.1f} {r['depth_mm']:9.1f} {r['reward']:7.2f}"
              f" {r['grasp_shift_mm']:15.1f} {r['grasp_tilt_deg']:9.1f}  {r['grasp_max_shift_mm']:12.1f} {r['grasp_max_tilt_deg']:6.1f}"
              f"  {'yes' if r['success_once'] else 'no':>17s}")
    return rows


if __name__ == "__main__":
    main()
