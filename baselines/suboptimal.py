"""Baseline `suboptimal`. The suboptimal fixture: the wall 1 cm further than the optimal pose (the paper's second version).

Trains and evaluates every learner (the scripted probe, SAC, PPO) with each of the task card's training seeds
in the card's `suboptimal` condition, skipping runs whose result exists and resuming killed ones:

    python baselines/suboptimal.py --task peg_insertion --profile quick
    python baselines/suboptimal.py --learners sac --profile paper

Then `fixture-bench leaderboard` regenerates the tables.
"""

import sys

from fixture_bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["baseline", "suboptimal", *sys.argv[1:]]))
