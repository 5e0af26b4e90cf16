"""Baseline `learned`. The fixture where the outer loop's fitted Q_w + CEM places it, chosen per episode from the
episode's context depth image (the paper's learned fixture placement).

Evaluates the scripted probe and trains and evaluates SAC / PPO with each of the task card's training seeds in the
`learned` condition, skipping runs whose result exists and resuming killed ones. It needs a Q-network fitted on the
task's outer-loop rounds (`fixture-bench outer ...` writes `qnet.pt`):

    python baselines/learned.py --task peg_insertion --qnet leaderboards/outer/runs/peg_probe_800r_k2_credit/qnet.pt
    python baselines/learned.py --task peg_insertion --qnet ... --learners sac

Then `fixture-bench leaderboard` regenerates the tables.
"""

import sys

from fixture_bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["baseline", "learned", *sys.argv[1:]]))
