"""How far from the optimal pose the peg task's wall may stand: the scripted wall probe's success with the wall at
the optimal pose plus offsets in x (negative: toward the hole), y (along the wall) and theta (about the wall's
centre), on the card's first held-out evaluation seeds. The learned placement's errors
(``studies/learned_placement_errors.py``) read against it.

    python studies/peg_wall_tolerance.py --dy-mm 0 15 -15 --dtheta-deg 0 5 -5 10 -10 --seeds 20
    python studies/peg_wall_tolerance.py --dx-mm -2 -1 -0.5 0 0.5 1 2 --dy-mm 0 --dtheta-deg 0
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
from fixture_bench.scripted import PegWallProbe, run_scripted_episodes
from fixture_bench.vector.single_env import make_single_env


@dataclass
class ToleranceConfig:
    dx_mm: tuple[float, ...] = (0.0,)
    """Offsets of the wall along x (across it; negative is toward the hole), millimetres."""
    dy_mm: tuple[float, ...] = (0.0, 15.0, -15.0)
    """Offsets of the wall along y (its length), millimetres."""
    dtheta_deg: tuple[float, ...] = (0.0, 5.0, -5.0, 10.0, -10.0)
    """Offsets of the wall's yaw about its centre, degrees."""
    seeds: int = 20
    """Held-out evaluation seeds per offset (the card's first)."""
    json_out: Optional[Path] = None
    """Also write the rates to this JSON file (refuses to overwrite)."""


def main(cfg: ToleranceConfig) -> dict:
    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    if cfg.json_out:
        from study_json import StudyRecord  # beside this script; imported only when a record is asked for

        rec = StudyRecord.start("peg_wall_tolerance", sys.argv, cfg.json_out)
    torch.set_num_threads(1)
    card = load_card("peg_insertion")
    # the task frame: the optimal pose is the same for every scene (the wall at a fixed offset from the hole)
    env = make_single_env(card.env_id, obs_mode="state", reward_mode="sparse", fixture="optimal",
                          max_episode_steps=card.max_episode_steps)
    env.reset(seed=int(card.evaluation_seeds[0]))
    optimal = env.unwrapped.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
    seeds = card.evaluation_seeds[:cfg.seeds]
    rates = {}
    for dx in cfg.dx_mm:
        for dy in cfg.dy_mm:
            for dth in cfg.dtheta_deg:
                pose = optimal + np.array([dx / 1000.0, dy / 1000.0, math.radians(dth)])
                r = run_scripted_episodes(env, PegWallProbe(1), seeds, fixture="custom", fixture_pose=pose)
                rates[(dx, dy, dth)] = float(r["success_once"].mean())
                print(f"dx {dx:+5.1f} mm, dy {dy:+5.1f} mm, dtheta {dth:+5.1f} deg: success {rates[(dx, dy, dth)]:.2f} "
                      f"over {len(seeds)} episodes", flush=True)
    env.close()
    if cfg.json_out:
        rec.write([{"dx_mm": dx, "dy_mm": dy, "dtheta_deg": dth, "seeds": [int(seeds[0]), int(seeds[-1])],
                    "success_rate": rate} for (dx, dy, dth), rate in rates.items()])
    return rates


if __name__ == "__main__":
    main(tyro.cli(ToleranceConfig))
