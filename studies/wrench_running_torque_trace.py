"""Trace FixtureWrench-v1's turns under the compliant mode with a nut that runs down its thread
(``WrenchConfig.bolt_running_torque_nm``; docs/tasks/wrench.md, "A nut that runs down its thread").

Per policy, condition and seed (one fresh env per policy and condition, one episode per seed, the task's 50 steps):
success, the bolt's end angle, the jaw's height above the head's mid-plane (start, min, max), the wrench's largest tilt,
the step 30 degrees was reached, the target's largest lead over the hand (rotation about z, degrees; horizontal
translation, mm) with K x lead (N·m, N), the steps the target sat on its box's floor, and how far the hand and the
wrench turned about the vertical (degrees, tightening positive) and the jaw centre's largest horizontal distance from
the head's axis (mm; the jaw's slot lets it slide out along the handle). Calibration uses seeds 0-15 only; traces of funnel seeds read 1000-1039 after the run.

    PYTHONPATH=. python studies/wrench_running_torque_trace.py --seeds 0-15 [--torque 0.85] [--floor workspace]
        [--motor-noise 0.18 --motor-noise-rot 0.096] [--start off_head --max-steps 50 --sigma-along 0.001
        --sigma-vertical 0.0011] [--runs turn_about_estimate_to45:optimal engage_guide_turn_accum:optimal ...] [--json-out FILE]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from mani_skill.utils.geometry.rotation_conversions import matrix_to_axis_angle, quaternion_to_matrix  # noqa: E402

import fixture_bench  # noqa: E402,F401
from fixture_bench.scripted import observation_extras, scripted_policies  # noqa: E402
from fixture_bench.scripted.common import WithCommandedTarget  # noqa: E402
from fixture_bench.tasks.base import IMPEDANCE_TARGET_FLOORS  # noqa: E402
from fixture_bench.tasks.wrench import BOLT_M8_PREVAILING_TORQUE_NM  # noqa: E402
from fixture_bench.vector.vec_env import freeze_imports_out_of_gc  # noqa: E402

DEFAULT_RUNS = ("turn_about_estimate_to45:optimal", "turn_about_estimate_to45:none", "turn_about_estimate_to45:blocking",
                "turn_about_grasp_level_to45:none", "turn_about_grasp_fast_to45:none", "turn_about_grasp_to45:none")
FIXTURES = ("none", "optimal", "suboptimal", "blocking")


def _turn_deg(r: torch.Tensor, r0: torch.Tensor) -> float:
    """The turn from ``r0`` to ``r`` about the world's vertical, degrees, tightening (clockwise from above) positive."""
    return -math.degrees(float(matrix_to_axis_angle(r @ r0.transpose(-1, -2))[0, 2]))


def seed_range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    try:
        a, b = int(lo), int(hi or lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds wants A-B or A (integers), got {text!r}") from None
    if a < 0 or b < a:
        raise argparse.ArgumentTypeError(f"--seeds wants 0 <= A <= B, got {text!r}")
    return list(range(a, b + 1))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=seed_range, default=seed_range("0-15"))
    ap.add_argument("--torque", type=lambda v: None if v == "viscous" else float(v), default=BOLT_M8_PREVAILING_TORQUE_NM,
                    help="bolt_running_torque_nm, N·m, or 'viscous' (the task's default drive)")
    ap.add_argument("--control-mode", default="pd_ee_impedance_pose_held", choices=("pd_ee_impedance_pose_held", "pd_ee_delta_pose_held"))
    ap.add_argument("--floor", default="workspace", choices=IMPEDANCE_TARGET_FLOORS)
    ap.add_argument("--motor-noise", type=float, default=None, help="UncertaintyConfig.motor_noise (default: the task's 0.1)")
    ap.add_argument("--motor-noise-rot", type=float, default=0.0, help="UncertaintyConfig.motor_noise_rot (default 0)")
    ap.add_argument("--start", default="engaged", choices=("engaged", "off_head"), help="WrenchConfig.start")
    ap.add_argument("--max-steps", type=int, default=50, help="episode length (the task's 50)")
    ap.add_argument("--sigma-along", type=float, default=None, help="UncertaintyConfig.sigma_along_m (default: the task's)")
    ap.add_argument("--sigma-vertical", type=float, default=None, help="UncertaintyConfig.sigma_vertical_m (default: the task's)")
    ap.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="POLICY:FIXTURE pairs")
    ap.add_argument("--json-out", type=Path, default=None)
    args = ap.parse_args(argv)
    policies = scripted_policies()
    runs = []
    for r in args.runs:
        name, _, fx = r.partition(":")
        if name not in policies or fx not in FIXTURES:
            ap.error(f"--runs wants POLICY:FIXTURE with a registered policy and a fixture in {FIXTURES}, got {r!r}")
        runs.append((name, fx))
    rec = None
    if args.json_out is not None:
        from study_json import StudyRecord
        rec = StudyRecord.start("wrench_running_torque_trace", [sys.argv[0], *argv], args.json_out)
    freeze_imports_out_of_gc()
    rows = []
    for name, fx in runs:
        task_config = {"bolt_running_torque_nm": args.torque, "start": args.start}
        if args.control_mode != "pd_ee_delta_pose_held":  # the IK mode refuses any floor but its workspace's
            task_config["impedance_target_floor"] = args.floor
        noise = {"motor_noise_rot": args.motor_noise_rot} | ({} if args.motor_noise is None else {"motor_noise": args.motor_noise})
        noise |= ({} if args.sigma_along is None else {"sigma_along_m": args.sigma_along})
        noise |= ({} if args.sigma_vertical is None else {"sigma_vertical_m": args.sigma_vertical})
        env = gym.make("FixtureWrench-v1", control_mode=args.control_mode, obs_mode="state_dict", sim_backend="physx_cpu",
                       render_backend="cpu", task_config=task_config, uncertainty=noise, max_episode_steps=args.max_steps)
        u = env.unwrapped
        wins = 0
        for seed in args.seeds:
            env.reset(seed=seed, options={"fixture": fx})
            # the accumulated-target policies read the commanded target (as the funnel runs them)
            p = WithCommandedTarget(policies[name](num_envs=1), env) if name.endswith("_accum") else policies[name](num_envs=1)
            p.reset()
            arm = u.agent.controller.controllers["arm"]  # rebuilt at every reset: take it after
            compliant = hasattr(arm, "target_pose_at_base")
            k_t = float(torch.as_tensor(arm.config.translational_stiffness).reshape(-1)[0]) if compliant else math.nan
            k_r = float(torch.as_tensor(arm.config.rotational_stiffness).reshape(-1)[0]) if compliant else math.nan
            info = u.evaluate()
            z0 = float(info["jaw_height_offset"][0])
            zmin = zmax = z0
            tilt = 0.0
            lead_rot = lead_pos = 0.0
            reached = None
            low_z = arm.config.target_low_m[2] if compliant else math.nan
            on_floor = 0
            r0_tcp = quaternion_to_matrix(u.agent.tcp.pose.q)
            r0_wrench = quaternion_to_matrix(u.wrench.pose.q)
            off_axis = 0.0
            turn_z, turn_from = [], None  # the jaw's height while the bolt turns (past 1 degree, short of 29.5)
            for t in range(args.max_steps):
                _, _, term, trunc, info = env.step(p(observation_extras(u)))
                z = float(info["jaw_height_offset"][0])
                zmin, zmax = min(zmin, z), max(zmax, z)
                tilt = max(tilt, float(info["wrench_tilt_deg"][0]))
                if compliant:
                    (tp, tq), (gp, gq) = arm.tcp_pose_at_base(), arm.target_pose_at_base
                    rel = quaternion_to_matrix(gq) @ quaternion_to_matrix(tq).transpose(-1, -2)
                    lead_rot = max(lead_rot, abs(float(matrix_to_axis_angle(rel)[0, 2])))
                    lead_pos = max(lead_pos, float(torch.linalg.norm(gp[0, :2] - tp[0, :2])))
                    on_floor += abs(float(gp[0, 2]) - low_z) < 1e-4
                off_axis = max(off_axis, float(torch.linalg.norm(u.wrench_head_pos[0, :2] - u.reference_pos_true()[0, :2])))
                ang = float(info["bolt_angle_deg"][0])
                if 1.0 < ang < 29.5:
                    turn_z.append(z)
                    turn_from = t + 1 if turn_from is None else turn_from
                if reached is None and bool(info["success"][0]):
                    reached = t + 1
                if bool(term[0]) or bool(trunc[0]):
                    break
            ok = bool(info["success"][0]) or reached is not None
            wins += ok
            row = dict(policy=name, fixture=fx, seed=seed, success=ok, end_angle_deg=round(float(info["bolt_angle_deg"][0]), 2),
                       step_30deg=reached, jaw_height_mm=[round(1e3 * v, 2) for v in (z0, zmin, zmax)],
                       max_tilt_deg=round(tilt, 2), max_lead_rot_deg=round(math.degrees(lead_rot), 2),
                       k_lead_rot_nm=round(k_r * lead_rot, 3), max_lead_xy_mm=round(1e3 * lead_pos, 1),
                       k_lead_xy_n=round(k_t * lead_pos, 2), steps_target_on_floor=on_floor,
                       hand_turn_deg=round(_turn_deg(quaternion_to_matrix(u.agent.tcp.pose.q), r0_tcp), 2),
                       wrench_turn_deg=round(_turn_deg(quaternion_to_matrix(u.wrench.pose.q), r0_wrench), 2),
                       max_jaw_off_axis_mm=round(1e3 * off_axis, 2), bolt_past_1deg_at_step=turn_from,
                       jaw_height_while_turning_mm=[round(1e3 * min(turn_z), 2), round(1e3 * max(turn_z), 2)] if turn_z else None)
            rows.append(row)
            print(row, flush=True)
        print(f"== {name} {fx}: {wins}/{len(args.seeds)}", flush=True)
        env.close()
    if rec is not None:
        rec.write(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
