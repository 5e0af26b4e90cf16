"""Do soft contacts, as in the paper's public code, make the wrench's support or the shallow slot's stop matter? A
study, not part of the benchmark.

The paper's PyBullet code makes its contacts soft (``contactStiffness`` 300 for the wrench and bolt, 1.0 for the
shallow-insertion objects). PhysX 5 in SAPIEN 3 has compliant contacts too, though SAPIEN exposes no flag for them:
a material with a *negative* restitution makes each contact point roughly a spring of that stiffness (N/m; the
solver's iteration count shifts it by ~20%), and a pair of materials takes the average of their two restitutions
(PhysX's default combine mode), so a compliant material against a rigid one (restitution 0) gives half its
stiffness (``tests/test_soft_contact.py``). This softens the
task's own objects and the fixture (the fingers stay rigid) and runs the task's evidence policies, the fixture probe
with the optimal fixture and the no-fixture strategies, over the same seeds at each stiffness:

    python studies/soft_contact_study.py --task wrench --stiffness 3000 30000 100000 300000 --seeds 10
    python studies/soft_contact_study.py --task shallow_insertion --stiffness 3000 10000 30000 100000 --seeds 10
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
from fixture_bench.scripted import SHALLOW_POLICIES, WRENCH_POLICIES, run_scripted_episodes
from fixture_bench.vector.single_env import make_single_env
from fixture_bench.tasks.shallow_insertion import FixtureShallowInsertionEnv
from fixture_bench.tasks.wrench import FixtureWrenchEnv


def soften(actor, stiffness_n_per_m: float) -> None:
    """Give every collision shape of ``actor`` a compliant copy of its material: same friction, restitution
    ``-stiffness_n_per_m`` (PhysX 5's compliant contact)."""
    if not (math.isfinite(stiffness_n_per_m) and stiffness_n_per_m > 0):
        raise ValueError(f"stiffness_n_per_m must be a finite number > 0, got {stiffness_n_per_m!r}")
    for body in actor._bodies:
        for shape in body.get_collision_shapes():
            m = shape.get_physical_material()
            shape.set_physical_material(sapien.physx.PhysxMaterial(m.static_friction, m.dynamic_friction, -stiffness_n_per_m))


class _Softened:
    """Mixin: after the scene (and the fixture) is built, soften ``soft_actor_names`` at ``stiffness_n_per_m``."""

    stiffness_n_per_m = 1e5
    soft_actor_names: tuple[str, ...] = ()

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        for name in self.soft_actor_names:
            soften(getattr(self, name), type(self).stiffness_n_per_m)


@register_env("WrenchSoftContactStudy-v0", max_episode_steps=50)
class SoftWrench(_Softened, FixtureWrenchEnv):
    soft_actor_names = ("head", "wrench", "fixture")


@register_env("ShallowSoftContactStudy-v0", max_episode_steps=50)
class SoftShallow(_Softened, FixtureShallowInsertionEnv):
    soft_actor_names = ("phone", "battery", "fixture")


STUDIES = {
    "wrench": (SoftWrench, "WrenchSoftContactStudy-v0", WRENCH_POLICIES,
               (("turn_about_estimate", "optimal"), ("turn_about_grasp_level", "none"), ("turn_about_estimate", "none")),
               "bolt_angle_deg", 1.0),
    "shallow_insertion": (SoftShallow, "ShallowSoftContactStudy-v0", SHALLOW_POLICIES,
                          (("stop_probe", "optimal"), ("wall_search", "none"), ("drop_search", "none")),
                          "battery_bottom_height", 1000.0),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=sorted(STUDIES), required=True)
    ap.add_argument("--stiffness", type=float, nargs="+", required=True, help="contact stiffness per point, N/m")
    ap.add_argument("--seeds", type=int, default=10, help="episodes per policy (reset seeds 1000, 1001, ...)")
    ap.add_argument("--json-out", type=Path, help="also write the rows to this JSON file (refuses to overwrite)")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.json_out:
        from study_json import StudyRecord  # beside this script; imported only when a record is asked for

        rec = StudyRecord.start(f"soft_contact_study {args.task}", sys.argv, args.json_out)
    rows = []
    cls, env_id, policies, runs, key, scale = STUDIES[args.task]
    seeds = range(1000, 1000 + args.seeds)
    for k in args.stiffness:
        cls.stiffness_n_per_m = k
        env = make_single_env(env_id, obs_mode="state_dict")
        try:
            for policy, fixture in runs:
                r = run_scripted_episodes(env, policies[policy](num_envs=1), seeds, fixture=fixture, info_keys=(key,))
                final = np.round(r[f"final_{key}"] * scale, 1).tolist()
                print(f"stiffness {k:8.0f} N/m  {policy:24s} fixture={fixture:8s} success {np.mean(r['success_once']):.2f}  "
                      f"final {key}{' (mm)' if scale == 1000.0 else ''} {final}", flush=True)
                rows.append({"stiffness_n_per_m": k, "policy": policy, "fixture": fixture, "seeds": [seeds[0], seeds[-1]],
                             "success_once": np.asarray(r["success_once"]).tolist(),
                             "success_rate": float(np.mean(r["success_once"])), f"final_{key}": final})
        finally:
            env.close()
    if args.json_out:
        rec.write(rows)


if __name__ == "__main__":
    main()
