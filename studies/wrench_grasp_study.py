"""Does a compliant grasp make the wrench's support matter? A study, not part of the benchmark.

FixtureWrench-v1 holds the wrench in a firm 200 N pinch. Here a variant holds it by a D6 joint at the TCP instead:
locked except for the pitch about the finger axis (world y), which is damped (``--pitch-damping``, N·m·s/rad), so
the jaw end sags under its weight unless something carries it; the fingers stop touching the handle. Optionally the
bolt's and wrench's friction are lowered (``--friction``). Runs the fixture probe with the optimal support and the
level no-support turn about the grasp-implied jaw, and prints each success rate.

    python studies/wrench_grasp_study.py --seeds 20 --pitch-damping 0.05 --friction 0.03
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.scripted import WRENCH_POLICIES, run_scripted_episodes
from fixture_bench.vector.single_env import make_single_env
from fixture_bench.tasks.wrench import FixtureWrenchEnv

_FINGER_GROUP_BIT = 29
"""A collision-group bit no ManiSkill actor uses: set on the fingers and the wrench, they stop colliding."""


@register_env("WrenchPivotGraspStudy-v0", max_episode_steps=50)
class PivotGraspWrench(FixtureWrenchEnv):
    pitch_damping_nms = 0.05

    def _load_task_scene(self, options):
        super()._load_task_scene(options)
        joint_x_to_world_y = [0.7071068, 0, 0, 0.7071068]
        in_tcp = sapien.Pose(q=[0, 1, 0, 0]).inv() * sapien.Pose(q=joint_x_to_world_y)  # the rest TCP points down
        in_wrench = sapien.Pose(p=[-self.cfg.grasp_distance_m, 0, 0], q=joint_x_to_world_y)
        self.grasp = self.scene.create_drive(self.agent.tcp, in_tcp, self.wrench, in_wrench)
        for d in self.grasp._objs:
            d.set_limit_x(0, 0)
            d.set_limit_y(0, 0)
            d.set_limit_z(0, 0)
            d.set_limit_cone(0, 0)
            d.set_drive_property_swing(1e4, 10.0)  # a zero cone limit does not lock the swing; a stiff drive does
            d.set_limit_twist(-math.pi / 2, math.pi / 2)
            d.set_drive_property_twist(0.0, self.pitch_damping_nms, 1.0, "force")
        for link in (self.agent.finger1_link, self.agent.finger2_link):
            link.set_collision_group_bit(2, _FINGER_GROUP_BIT, 1)
        self.wrench.set_collision_group_bit(2, _FINGER_GROUP_BIT, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--pitch-damping", type=float, default=0.05)
    ap.add_argument("--friction", type=float, nargs="+", default=[None],
                    help="bolt and wrench friction, one run per value (default: the task's)")
    ap.add_argument("--json-out", type=Path, help="also write the rows to this JSON file (refuses to overwrite)")
    a = ap.parse_args()
    if a.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {a.seeds}")
    if a.json_out:
        from study_json import StudyRecord  # beside this script; imported only when a record is asked for

        rec = StudyRecord.start("wrench_grasp_study", sys.argv, a.json_out)
    rows = []
    PivotGraspWrench.pitch_damping_nms = a.pitch_damping
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    for friction in a.friction:
        task = dict(grasp_offset_m=0.0)  # the joint holds the nominal grasp
        if friction is not None:
            task.update(bolt_friction=friction, wrench_friction=friction)
        env = make_single_env("WrenchPivotGraspStudy-v0", obs_mode="state", task_config=task)
        try:
            for policy, fixture in (("turn_about_estimate", "optimal"), ("turn_about_grasp_level", "none")):
                r = run_scripted_episodes(env, WRENCH_POLICIES[policy](num_envs=1), seeds, fixture=fixture)
                print(f"pitch damping {a.pitch_damping} N·m·s/rad, friction {friction or 'task default'}: {policy} with "
                      f"fixture={fixture}: success {np.mean(r['success_once']):.2f} over {a.seeds} seeds", flush=True)
                rows.append({"pitch_damping_nms": a.pitch_damping, "friction": friction, "policy": policy,
                             "fixture": fixture, "seeds": [seeds[0], seeds[-1]],
                             "success_once": np.asarray(r["success_once"]).tolist(),
                             "success_rate": float(np.mean(r["success_once"]))})
        finally:
            env.close()
    if a.json_out:
        rec.write(rows)


if __name__ == "__main__":
    main()
