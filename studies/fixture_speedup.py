"""The fixture's learning speed-up from result files of any training budget: the step at which each set's seed-mean
learning curve first reaches 20% (``fixture_bench.harness.stats``, as the leaderboard) and their ratio. Where the
runs without the fixture never get there, the ratio is a lower bound over the steps every one of their seeds
evaluated; the leaderboard's bound stops at the card's budget, which longer runs (kept as experiments, not in
``leaderboards/results``) go past.

    python studies/fixture_speedup.py \\
        --with-fixture leaderboards/results/peg_insertion/sac__optimal__quick__seed{0,1,2}.json \\
        --without leaderboards/experiments/peg_insertion__sac__none__50k__seed{0,1,2}.json
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import tyro

from fixture_bench.harness import stats
from fixture_bench.harness.leaderboard import seed_mean_curve, steps_to_20pct

SAME = ("task", "env_id", "learner", "profile", "metric", "reward_mode")
"""What both sets of result files must share for their curves to be compared."""


def fixture_speedup(with_fixture: list[dict], without: list[dict]) -> dict:
    """``steps_with`` / ``steps_without``: the first step the seed-mean curve reaches ``stats.THRESHOLD`` (None:
    never); ``horizon_without``: the last step every seed without the fixture evaluated; ``ratio`` and its
    ``text`` as ``stats.speedup`` gives them (a lower bound, ``>= ...``, where no fixture never reached it)."""
    if not with_fixture or not without:
        raise ValueError("fixture_speedup needs at least one result file in each set")
    ref = with_fixture[0]
    for r in with_fixture + without:
        diff = {k: (ref.get(k), r.get(k)) for k in SAME if r.get(k) != ref.get(k)}
        if diff:
            raise ValueError(f"result files differ in {diff} (seed {r.get('seed')}, condition {r.get('condition')}): "
                             f"the curves are not comparable")
    for name, results in (("with_fixture", with_fixture), ("without", without)):
        seeds = [r["seed"] for r in results]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"{name} holds seed(s) {sorted(s for s in set(seeds) if seeds.count(s) > 1)} more than once")
        conds = {r["condition"] for r in results}
        if len(conds) != 1:
            raise ValueError(f"{name} mixes conditions {sorted(conds)}")
    curve_with, curve_without = seed_mean_curve(with_fixture, ref["metric"]), seed_mean_curve(without, ref["metric"])
    if not curve_without:
        raise ValueError("the runs without the fixture share no evaluated step")
    steps_with, steps_without = steps_to_20pct(curve_with), steps_to_20pct(curve_without)
    horizon = curve_without[-1][0]
    ratio, text = stats.speedup(steps_with, steps_without, horizon)
    return {"condition_with": ref["condition"], "condition_without": without[0]["condition"],
            "seeds_with": sorted(r["seed"] for r in with_fixture), "seeds_without": sorted(r["seed"] for r in without),
            "steps_with": steps_with, "steps_without": steps_without, "horizon_without": horizon,
            "max_mean_without": max(m for _, m, _, _ in curve_without), "ratio": ratio, "text": text}


@dataclass
class SpeedupConfig:
    with_fixture: tuple[Path, ...]
    """Result files of the runs with the fixture (one per seed)."""
    without: tuple[Path, ...]
    """Result files of the runs without it (one per seed; any budget)."""


def main(cfg: SpeedupConfig) -> dict:
    load = lambda paths: [json.loads(Path(p).read_text()) for p in paths]  # noqa: E731
    out = fixture_speedup(load(cfg.with_fixture), load(cfg.without))
    print(f"{out['condition_with']} (seeds {out['seeds_with']}): seed mean first at {stats.THRESHOLD:.0%} at "
          f"{out['steps_with']} steps")
    print(f"{out['condition_without']} (seeds {out['seeds_without']}): first at {out['steps_without']} steps "
          f"(evaluated to {out['horizon_without']}; highest seed mean {out['max_mean_without']:.3f})")
    print(f"speed-up: {out['text']}")
    return out


if __name__ == "__main__":
    main(tyro.cli(SpeedupConfig))
