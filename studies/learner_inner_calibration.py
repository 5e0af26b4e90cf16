"""What R^f a learner inner loop can give at all: ``fixture_bench.outer.inner.LearnerInner`` (the outer loop's
``--inner sac`` / ``--inner ppo`` round) run with the fixture at each layout's *optimal* pose. If R^f is near 0 even
there, no number of outer rounds at that budget separates the good band from the rest.

    python studies/learner_inner_calibration.py --layouts 4 3 --seeds 1000006 1000036 --inner-steps 5000 \
        --json-out leaderboards/experiments/peg_insertion__study__learner_inner_at_optimal_5k.json

One row per (layout, seed): the optimal pose (table frame), R^f (the success rate of the round's last 20 training
episodes), the training episodes and the wall time.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import tyro


@dataclass
class CalibrationConfig:
    layouts: list[int] = field(default_factory=lambda: [4, 3])
    """Layout seeds (the outer run's ``contexts/<layout>.npz`` scenes), one round each."""
    seeds: list[int] = field(default_factory=lambda: [1000006, 1000036])
    """The round's seed per layout (the outer run's episode seeds of those rounds), as many as ``layouts``."""
    json_out: Path = Path("learner_inner_calibration.json")
    """The study record (refuses an existing file)."""
    task: str = "peg_insertion"
    """Task card name or env ID."""
    learner: Literal["sac", "ppo"] = "sac"
    """The inner loop's learner, with the card's settings."""
    inner_steps: int = 5000
    """Training budget per round, env steps (the outer run's ``--inner-steps``)."""


def check(cfg: CalibrationConfig) -> None:
    """Every argument but ``json_out`` (``StudyRecord.start`` refuses an existing one), before any env starts."""
    ints = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0  # noqa: E731
    if not cfg.layouts or not all(ints(v) for v in cfg.layouts):
        raise ValueError(f"layouts must be a non-empty list of ints >= 0, got {cfg.layouts!r}")
    if len(cfg.seeds) != len(cfg.layouts) or not all(ints(v) for v in cfg.seeds):
        raise ValueError(f"seeds must be {len(cfg.layouts)} ints >= 0 (one per layout), got {cfg.seeds!r}")
    if not ints(cfg.inner_steps) or cfg.inner_steps < 1:
        raise ValueError(f"inner_steps must be an int >= 1, got {cfg.inner_steps!r}")
    if cfg.learner not in ("sac", "ppo"):
        raise ValueError(f"learner={cfg.learner!r} is not allowed; allowed: sac, ppo")


def main(cfg: CalibrationConfig) -> list[dict]:
    check(cfg)
    from fixture_bench.cards import resolve_task
    from fixture_bench.outer.inner import LearnerInner, reset_scene, task_env

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from study_json import StudyRecord  # beside this script

    card = resolve_task(cfg.task)
    rec = StudyRecord.start("learner_inner_calibration", sys.argv, cfg.json_out)
    env, rows = task_env(card), []
    for layout, seed in zip(cfg.layouts, cfg.seeds):
        reset_scene(env, layout, seed)
        pose = env.unwrapped.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
        t0 = time.monotonic()
        res = LearnerInner(cfg.learner)(card, layout, pose, cfg.inner_steps, seed)
        rows.append({"layout_seed": layout, "seed": seed, "optimal_pose_table": pose.tolist(), "reward": res.performance,
                     "episodes": res.episodes, "details": res.details, "wall_s": round(time.monotonic() - t0, 1)})
        print(f"[learner_inner_calibration] layout {layout} R^f {res.performance:.2f} ({res.episodes} episodes)", flush=True)
    rec.write(rows)
    return rows


if __name__ == "__main__":
    main(tyro.cli(CalibrationConfig))
