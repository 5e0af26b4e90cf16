"""Trace FixtureShallowInsertion-v1's face-pinch release (Kim & Seo's, issue 32 section 3) step by step: the battery's
tilt, where its lower edge is relative to the slot's +x end wall and floor, the policy's phase, whether it is held.
A study, not part of the benchmark (the funnel is ``fixture-bench evidence``; docs/tasks/shallow_insertion.md):

    python studies/shallow_face_release_trace.py --policy face_stop_probe --fixture optimal --seeds 1000 1001
    python studies/shallow_face_release_trace.py --control-mode pd_ee_impedance_planar_pitch_gripper \
        --policy face_stop_probe_accum --fixture optimal --seeds 1000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.scene.agents import IMPEDANCE_MODES
from fixture_bench.scripted import WithCommandedTarget, scripted_policies
from fixture_bench.scripted.common import episode_limit, observation_extras
from fixture_bench.tasks.shallow_insertion import FixtureShallowInsertionEnv

FACE_PINCH = {"grasp": "face_pinch", "jig_height_m": 0.08}
"""The pre-registered face-pinch config (docs/tasks/shallow_insertion.md); the other fields are the task's defaults."""
FACE_PINCH_STEPS = 80
"""Episode length of the face-pinch runs (the slide and the 6 cm withdrawal add 17 steps to the sides release)."""


def trace_episode(env, policy, seed: int, fixture: str) -> list[dict]:
    """One episode's per-step rows (mm and degrees; edge x from the end wall, + beyond it; z from the slot floor)."""
    base = env.unwrapped
    env.reset(seed=seed, options={"fixture": fixture})
    policy.reset()
    inner = getattr(policy, "policy", policy)  # WithCommandedTarget wraps the state machine
    arm = base.agent.controller.controllers["arm"]
    impedance = base.control_mode in IMPEDANCE_MODES
    rows = []
    for t in range(episode_limit(env)):
        phase = int(inner.phase[0])
        _, _, _, _, info = env.step(policy(observation_extras(base)))
        slot = base.reference_pos_true()[0]
        edge = base.battery_edge_pos[0]
        end_x = slot[0] + base.slot_half_m[0]
        corners = base._battery_corners()[0]
        rows.append({"step": t + 1, "phase": phase, "tilt_deg": round(float(base.battery_tilt()[0]) * 180 / np.pi, 1),
                     "edge_from_end_wall_mm": round(float(edge[0] - end_x) * 1000, 1),
                     "edge_above_floor_mm": round(float(edge[2] - slot[2]) * 1000, 1),
                     "bottom_above_floor_mm": round(float(corners[:, 2].min() - slot[2]) * 1000, 1),
                     "battery_x_from_slot_centre_mm": round(float(base.battery.pose.p[0, 0] - slot[0]) * 1000, 1),
                     "held": bool(base.agent.is_grasping(base.battery)[0]),
                     "gripper_mm": round(float(base.agent.robot.get_qpos()[0, -2:].sum()) * 1000, 1),
                     "success": bool(info["success"][0])})
        if impedance:  # how far the impedance target leads the TCP (x, z; mm): the spring's push is K times it
            lead = (arm.target_pose_at_base[0] - arm.tcp_pose_at_base()[0])[0]
            rows[-1] |= {"target_lead_x_mm": round(float(lead[0]) * 1000, 1), "target_lead_z_mm": round(float(lead[2]) * 1000, 1)}
    return rows


def summarize(rows: list[dict], policy) -> dict:
    """The release in a few numbers: the battery at the end of the pinched slide, when the fingers open (the first step of the policy's open phase),
    at the end of the withdrawal, and at the episode's end (mm, degrees)."""
    opened = (2 if getattr(policy, "policy", policy).strategy == "stop" else 3) + 3  # the open phase: seat (stop 2, wall 3), rotate, slide, open
    at = lambda ph: next((r for r in rows if r["phase"] == ph), None)  # noqa: E731
    o, w = at(opened), [r for r in rows if r["phase"] == opened + 1]
    slid = [r for r in rows if r["phase"] == opened - 1]
    end = rows[-1]
    pick = lambda r: None if r is None else {"tilt_deg": r["tilt_deg"], "edge_from_end_wall_mm": r["edge_from_end_wall_mm"],  # noqa: E731
                                             "battery_x_from_slot_centre_mm": r["battery_x_from_slot_centre_mm"]}
    return {"success": any(r["success"] for r in rows), "first_success_step": next((r["step"] for r in rows if r["success"]), None),
            "end_of_slide": pick(slid[-1] if slid else None), "at_open": pick(o), "end_of_withdrawal": pick(w[-1] if w else None),
            "withdrawal_drag_mm": None if not w or o is None else round(w[-1]["battery_x_from_slot_centre_mm"] - o["battery_x_from_slot_centre_mm"], 1),
            "final": {"tilt_deg": end["tilt_deg"], "battery_x_from_slot_centre_mm": end["battery_x_from_slot_centre_mm"],
                      "bottom_above_floor_mm": end["bottom_above_floor_mm"]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="face_stop_probe", choices=[k for k in scripted_policies() if k.startswith("face_")])
    ap.add_argument("--fixture", default="optimal", choices=["none", "optimal", "suboptimal", "blocking"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    ap.add_argument("--steps", action="store_true", help="print every step's row, not only each episode's summary")
    ap.add_argument("--max-steps", type=int, default=FACE_PINCH_STEPS, help="episode length (the face-pinch runs: 80)")
    ap.add_argument("--json-out", type=Path, help="also write the rows to this JSON file (refuses to overwrite)")
    ap.add_argument("--control-mode", default=FixtureShallowInsertionEnv.default_control_mode,
                    choices=FixtureShallowInsertionEnv.supported_control_modes,
                    help="the task's control mode; under the impedance mode the policy must be one written for the "
                         "accumulated target (*_accum), run wrapped in WithCommandedTarget")
    args = ap.parse_args()
    impedance = args.control_mode in IMPEDANCE_MODES
    if impedance != args.policy.endswith("_accum"):
        ap.error(f"--policy {args.policy!r} under --control-mode {args.control_mode!r}: the impedance mode runs the "
                 "policies written for its accumulated target (*_accum), the IK mode the others")
    if args.json_out:
        from study_json import StudyRecord  # beside this script

        rec = StudyRecord.start("shallow_face_release_trace", sys.argv, args.json_out)
    env = gym.make("FixtureShallowInsertion-v1", obs_mode="state_dict", fixture="optimal", task_config=FACE_PINCH,
                   max_episode_steps=args.max_steps, control_mode=args.control_mode)
    policy = scripted_policies()[args.policy](num_envs=1)
    if impedance:
        policy = WithCommandedTarget(policy, env)
    out = []
    try:
        for seed in args.seeds:
            rows = trace_episode(env, policy, seed, args.fixture)
            summary = summarize(rows, policy)
            print(f"seed {seed} {args.policy} fixture={args.fixture}: " + " ".join(f"{k}={v}" for k, v in summary.items()))
            if args.steps:
                for r in rows:
                    print("  " + " ".join(f"{k}={v}" for k, v in r.items()))
            out.append({"seed": seed, "policy": args.policy, "fixture": args.fixture, "control_mode": args.control_mode,
                        "summary": summary, "rows": rows})
    finally:
        env.close()
    if args.json_out:
        rec.write(out)


if __name__ == "__main__":
    main()
