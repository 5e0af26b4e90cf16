"""Where a fitted Q_w + CEM puts the fixture on the held-out contexts, axis by axis, against each context's optimal
pose; and whether the CEM finds Q_w's maximum (a dense grid over the pose box, as a check). The learned baseline's
result file keeps only the (x, y) distance; this shows which axis a placement loses on.

    python studies/learned_placement_errors.py --task peg_insertion \
        --qnet leaderboards/outer/runs/peg_probe_1600r_k2_64l_credit/qnet.pt --episodes 20

Prints one line per held-out evaluation seed (chosen minus optimal pose per axis, in mm and degrees; Q_w at the
optimal pose, at the CEM's pose and at the grid's best) and the median absolute error per axis.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import tyro

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import load_card
from fixture_bench.outer.cem import CEMConfig
from fixture_bench.outer.qnet import QNet
from fixture_bench.vector.single_env import make_single_env


@dataclass
class ErrorsConfig:
    qnet: Path
    """The Q-network file (an outer run's ``qnet.pt``)."""
    task: str = "peg_insertion"
    """Task card name, env ID or card path."""
    episodes: int = 20
    """Held-out evaluation seeds to look at (the card's first ones, as the quick profile's)."""
    cem_seed: int = 0
    """Seed of the CEM samples (``fixture-bench learned --cem-seed``)."""
    grid_points: int = 40
    """Grid points per pose axis of the check of the CEM's argmax."""
    json_out: Optional[Path] = None
    """Also write the errors to this JSON file (refuses to overwrite)."""


def _units(name: str) -> tuple[float, str]:
    return (180.0 / math.pi, "deg") if name in ("theta", "yaw") else (1000.0, "mm")


def main(cfg: ErrorsConfig) -> dict:
    if cfg.episodes < 1 or cfg.grid_points < 2:
        raise ValueError(f"episodes must be >= 1 and grid_points >= 2, got {cfg.episodes}, {cfg.grid_points}")
    if cfg.json_out:
        from study_json import StudyRecord  # beside this script; imported only when a record is asked for

        rec = StudyRecord.start("learned_placement_errors", sys.argv, cfg.json_out)
    rows = []
    torch.set_num_threads(1)
    card = load_card(cfg.task)
    net = QNet.load(cfg.qnet)
    env = make_single_env(card.env_id, obs_mode="state", reward_mode="sparse", fixture="none", fixture_frame="table",
                          max_episode_steps=card.max_episode_steps)
    base = env.unwrapped
    names = tuple(base.fixture_pose_names)
    if len(names) != net.pose_low.numel():
        raise ValueError(f"the Q-network chooses {net.pose_low.numel()}-D poses; {card.env_id} has fixture poses {names}")
    scale = np.array([_units(n)[0] for n in names])
    lo, hi = net.pose_low.numpy(), net.pose_high.numpy()
    axes = [np.linspace(lo[i], hi[i], cfg.grid_points) for i in range(len(names))]
    grid = torch.as_tensor(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(names)), dtype=torch.float32)
    errors = []
    for seed in card.evaluation_seeds[:cfg.episodes]:
        env.reset(seed=int(seed), options={"fixture": "none"})
        depth = base.fixture_context()[0].cpu().numpy().astype(np.float32)
        optimal = base.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
        chosen = net.best_pose(depth, CEMConfig(), cfg.cem_seed)
        with torch.no_grad():
            feats = net.encode(net.check_contexts(depth))
            q_grid = net.q_from_features(feats.expand(len(grid), -1), grid)
            q_opt = float(net.q_from_features(feats, torch.as_tensor(optimal[None], dtype=torch.float32))[0])
        err = np.asarray(chosen.x, dtype=np.float64) - optimal
        errors.append(err)
        rows.append({"seed": int(seed), "qnet": str(cfg.qnet),
                     "chosen_minus_optimal": {n: float(e * s) for n, e, s in zip(names, err, scale)},
                     "q_optimal": q_opt, "q_cem": float(chosen.value), "q_grid_best": float(q_grid.max())})
        shown = "  ".join(f"{n} {e * s:+6.1f} {_units(n)[1]}" for n, e, s in zip(names, err, scale))
        print(f"seed {seed}: chosen - optimal: {shown} | Q_w optimal {q_opt:.2f}, CEM {float(chosen.value):.2f}, "
              f"grid best {float(q_grid.max()):.2f}", flush=True)
    med = np.median(np.abs(np.array(errors)), axis=0) * scale
    print("median |error|: " + ", ".join(f"{n} {m:.1f} {_units(n)[1]}" for n, m in zip(names, med)))
    env.close()
    if cfg.json_out:
        rec.write([*rows, {"median_abs_error": {n: float(m) for n, m in zip(names, med)},
                           "units": {n: _units(n)[1] for n in names}}])
    return {"names": names, "errors": np.array(errors), "median_abs": med}


if __name__ == "__main__":
    main(tyro.cli(ErrorsConfig))
