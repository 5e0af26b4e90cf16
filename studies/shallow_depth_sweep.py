"""Does a shallower slot make FixtureShallowInsertion-v1's stop block matter? A study, not part of the benchmark.

For each slot depth, runs the stop probe with the optimal stop block and the two no-fixture searches (drag the edge
along the slot floor into the end wall; set it down beyond the end and drag it back until it drops in) over the same
seeds, and prints each success rate and the final battery bottom height, tilt and offset per episode:

    python studies/shallow_depth_sweep.py --depths-mm 3 1.5 1 0.7 --seeds 10
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.scripted import ShallowInsertProbe, run_scripted_episodes
from fixture_bench.vector.single_env import make_single_env

RUNS = (("stop", "optimal"), ("wall", "none"), ("drop", "none"))
KEYS = ("battery_bottom_height", "battery_tilt_deg", "battery_slot_offset")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depths-mm", type=float, nargs="+", default=[3.0, 1.5, 1.0, 0.7])
    ap.add_argument("--seeds", type=int, default=10, help="episodes per run (reset seeds 2000, 2001, ...)")
    ap.add_argument("--json-out", type=Path, help="also write the rows to this JSON file (refuses to overwrite)")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.json_out:
        from study_json import StudyRecord  # beside this script; imported only when a record is asked for

        rec = StudyRecord.start("shallow_depth_sweep", sys.argv, args.json_out)
    rows = []
    seeds = range(2000, 2000 + args.seeds)
    for depth_mm in args.depths_mm:
        d = depth_mm / 1000.0
        env = make_single_env("FixtureShallowInsertion-v1", obs_mode="state_dict", task_config={"slot_depth_m": d})
        try:
            for strategy, fixture in RUNS:
                policy = ShallowInsertProbe(num_envs=1, strategy=strategy, slot_depth_m=d)
                r = run_scripted_episodes(env, policy, seeds, fixture=fixture, info_keys=KEYS)
                print(f"slot {depth_mm:.1f} mm  {strategy:4s} {fixture:8s} success {r['success_once'].mean():.2f}", flush=True)
                print(f"    bottom mm {np.round(r['final_battery_bottom_height'] * 1000, 1).tolist()}\n"
                      f"    tilt deg  {np.round(r['final_battery_tilt_deg'], 1).tolist()}\n"
                      f"    offset mm {np.round(r['final_battery_slot_offset'] * 1000, 1).tolist()}", flush=True)
                rows.append({"slot_depth_mm": depth_mm, "strategy": strategy, "fixture": fixture,
                             "seeds": [seeds[0], seeds[-1]], "success_once": np.asarray(r["success_once"]).tolist(),
                             "success_rate": float(np.mean(r["success_once"])),
                             "bottom_mm": np.round(r["final_battery_bottom_height"] * 1000, 2).tolist(),
                             "tilt_deg": np.round(r["final_battery_tilt_deg"], 2).tolist(),
                             "slot_offset_mm": np.round(r["final_battery_slot_offset"] * 1000, 2).tolist()})
        finally:
            env.close()
    if args.json_out:
        rec.write(rows)


if __name__ == "__main__":
    main()
