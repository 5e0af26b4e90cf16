"""Baseline `optimal`. The optimal fixture: the wall tangent to the hole's far edge, a peg slid along the approach stops over the hole.

Trains and evaluates every learner (the scripted probe, SAC, PPO) with each of the task card's training seeds
in the card's `optimal` condition, skipping runs whose result exists and resuming killed ones:

    python baselines/optimal.py --task peg_insertion --profile quick
    python baselines/optimal.py --learners sac --profile paper

Then `fixture-bench leaderboard` regenerates the tables.
"""

import sys

from fixture_bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["baseline", "optimal", *sys.argv[1:]]))
