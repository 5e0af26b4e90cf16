"""Baseline `suboptimal`. The suboptimal fixture: the wall 1 cm further than the optimal pose (the paper's second version).

Trains and evaluates every learner (the scripted probe, SAC, PPO) with each of the task card's training seeds
in the card's `suboptimal` condition, skipping runs whose result exists and resuming killed ones:

    python baselines/suboptimal.py --task peg_insertion --profile quick
    python baselines/suboptimal.py --learners sac --profile paper

Then `fixture-bench leaderboard` regenerates the tables.
"""

from functools import partial

from fixture_bench.harness.baseline import BaselineConfig, run_baseline, script_main

if __name__ == "__main__":
    raise SystemExit(script_main(BaselineConfig, partial(run_baseline, "suboptimal")))
