"""Baseline `none`. No fixture: the task as it is (the paper's hardest version).

Trains and evaluates every learner (the scripted probe, SAC, PPO) with each of the task card's training seeds
in the card's `none` condition, skipping runs whose result exists and resuming killed ones:

    python baselines/none.py --task peg_insertion --profile quick
    python baselines/none.py --learners sac --profile paper

Then `fixture-bench leaderboard` regenerates the tables.
"""

import sys

from fixture_bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["baseline", "none", *sys.argv[1:]]))
