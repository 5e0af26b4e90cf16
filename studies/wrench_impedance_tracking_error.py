"""The compliant mode's tracking error on FixtureWrench-v1, in free space: how far the hand is from its commanded
pose while it carries the held wrench through the task's own turn, the bolt moved out of reach (docs/tasks/wrench.md,
"A nut that runs down its thread": what sizes ``UncertaintyConfig.motor_noise_rot`` and ``motor_noise``).

Per seed (fresh reset, no support, no motor noise, ``pd_ee_impedance_pose_held``): the bolt's stud and head moved
1 m away, then the level turn's commanded path open loop: each action moves the accumulated target along the circle
about the jaw's nominal centre (0.13 m ahead of the TCP) and turns it by 1.5 degrees (clockwise from above), 30 steps
(45 degrees), then 20 steps holding; after every control step the error e = target - TCP (translation per base axis, m; rotation as the axis-angle
of target x TCP^-1, rad). Reported: the RMS over steps, seeds and the three components, raw and with each episode's
mean removed (the mean is the held wrench's sag and the turn's steady lag, a bias a policy sees and corrects).

    PYTHONPATH=. python studies/wrench_impedance_tracking_error.py --seeds 0-15 [--json-out FILE]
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
from mani_skill.utils.structs.pose import Pose  # noqa: E402

import fixture_bench  # noqa: E402,F401
from fixture_bench.scripted.common import ACTION_SCALE_M, ROT_SCALE_RAD  # noqa: E402
from fixture_bench.vector.vec_env import freeze_imports_out_of_gc  # noqa: E402
from wrench_running_torque_trace import seed_range  # noqa: E402

RATE_DEG, TURN_STEPS, HOLD_STEPS = 1.5, 30, 20
GRASP_M = 0.13


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=seed_range, default=seed_range("0-15"))
    ap.add_argument("--json-out", type=Path, default=None)
    args = ap.parse_args(argv)
    rec = None
    if args.json_out is not None:
        from study_json import StudyRecord
        rec = StudyRecord.start("wrench_impedance_tracking_error", [sys.argv[0], *argv], args.json_out)
    freeze_imports_out_of_gc()
    env = gym.make("FixtureWrench-v1", control_mode="pd_ee_impedance_pose_held", obs_mode="state_dict", sim_backend="physx_cpu",
                   render_backend="cpu", uncertainty={"motor_noise": 0.0})
    u = env.unwrapped
    pos_err, rot_err, rows = [], [], []
    for seed in args.seeds:
        env.reset(seed=seed, options={"fixture": "none"})
        away = Pose.create_from_pq(torch.tensor([[1.0, 1.0, 0.05]]), torch.tensor([[1.0, 0, 0, 0]]))
        u.stud.set_pose(away)
        u.head.set_pose(away)
        arm = u.agent.controller.controllers["arm"]
        p0, q0 = arm.target_pose_at_base
        r0 = quaternion_to_matrix(q0)[0]
        centre = p0[0] + r0 @ torch.tensor([GRASP_M, 0.0, 0.0])
        prev = p0[0].clone()
        ep_p, ep_r = [], []
        for t in range(TURN_STEPS + HOLD_STEPS):
            a = torch.zeros(6)
            if t < TURN_STEPS:
                th = -math.radians(RATE_DEG) * (t + 1)
                rz = torch.tensor([[math.cos(th), -math.sin(th), 0.0], [math.sin(th), math.cos(th), 0.0], [0.0, 0.0, 1.0]])
                nxt = centre + rz @ (p0[0] - centre)
                a[:3] = (nxt - prev) / ACTION_SCALE_M
                a[5] = -math.radians(RATE_DEG) / ROT_SCALE_RAD
                prev = nxt
            env.step(a[None])
            (tp, tq), (gp, gq) = arm.tcp_pose_at_base(), arm.target_pose_at_base
            ep_p.append((gp - tp)[0])
            ep_r.append(matrix_to_axis_angle(quaternion_to_matrix(gq) @ quaternion_to_matrix(tq).transpose(-1, -2))[0])
        ep_p, ep_r = torch.stack(ep_p), torch.stack(ep_r)
        pos_err.append(ep_p)
        rot_err.append(ep_r)
        row = dict(seed=seed, pos_rms_mm=round(1e3 * float(ep_p.pow(2).mean().sqrt()), 3),
                   pos_demeaned_rms_mm=round(1e3 * float((ep_p - ep_p.mean(0)).pow(2).mean().sqrt()), 3),
                   pos_mean_mm=[round(1e3 * float(v), 2) for v in ep_p.mean(0)],
                   rot_rms_deg=round(math.degrees(float(ep_r.pow(2).mean().sqrt())), 3),
                   rot_demeaned_rms_deg=round(math.degrees(float((ep_r - ep_r.mean(0)).pow(2).mean().sqrt())), 3),
                   rot_mean_deg=[round(math.degrees(float(v)), 2) for v in ep_r.mean(0)])
        rows.append(row)
        print(row, flush=True)
    P, R = torch.stack(pos_err), torch.stack(rot_err)  # (seeds, steps, 3)
    Pd, Rd = P - P.mean(1, keepdim=True), R - R.mean(1, keepdim=True)
    summary = dict(seeds=len(args.seeds), pos_rms_mm=1e3 * float(P.pow(2).mean().sqrt()),
                   pos_demeaned_rms_mm=1e3 * float(Pd.pow(2).mean().sqrt()),
                   rot_rms_deg=math.degrees(float(R.pow(2).mean().sqrt())), rot_demeaned_rms_deg=math.degrees(float(Rd.pow(2).mean().sqrt())),
                   pos_demeaned_rms_per_axis_mm=[1e3 * float(v) for v in Pd.pow(2).mean((0, 1)).sqrt()],
                   rot_demeaned_rms_per_axis_deg=[math.degrees(float(v)) for v in Rd.pow(2).mean((0, 1)).sqrt()])
    summary["motor_noise_from_demeaned"] = summary["pos_demeaned_rms_mm"] / 20.0  # action units: 1 = 2 cm
    summary["motor_noise_rot_from_demeaned"] = math.radians(summary["rot_demeaned_rms_deg"]) / 0.1  # 1 = 0.1 rad
    print("summary", summary, flush=True)
    env.close()
    if rec is not None:
        rec.write(rows + [dict(summary=summary)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
