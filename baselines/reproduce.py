"""Reproduce the whole leaderboard: every task card x {none, suboptimal, optimal} x {probe, SAC, PPO} x the card's
training seeds, then regenerate ``leaderboards/``. Runs one process at a time; results that exist are kept,
killed training runs resume, so it may span several sittings (rerun the same command):

    python baselines/reproduce.py                     # quick profile, sparse track
    python baselines/reproduce.py --profile paper
    python baselines/reproduce.py --learners sac      # only SAC's rows

It prints the wall time of this sitting; each result file records its own.
"""

import time
from dataclasses import replace

from fixture_bench.cards import REQUIRED_CONDITIONS, list_cards
from fixture_bench.harness.baseline import BaselineConfig, run_baseline, script_main
from fixture_bench.harness.leaderboard import LeaderboardConfig
from fixture_bench.harness.leaderboard import main as leaderboard

def reproduce(cfg: BaselineConfig) -> None:
    t0 = time.perf_counter()
    for card in list_cards():
        for condition in REQUIRED_CONDITIONS:
            run_baseline(condition, replace(cfg, task=card.name))
    leaderboard(LeaderboardConfig(results_dir=cfg.results_dir))
    print(f"reproduce: this sitting took {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    raise SystemExit(script_main(BaselineConfig, reproduce))
