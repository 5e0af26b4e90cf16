"""Is it the learned placement's error or its per-episode variation that SAC cannot learn from? SAC trained and
evaluated (as ``fixture-bench learned --learner sac`` does: ``harness.train.train_main`` with the wrapper on the
training and the evaluation envs) with the wall at the optimal pose plus
- ``--arm fixed``: the errors file's per-axis median of the signed per-episode errors, in every episode;
- ``--arm sampled``: each episode one row of the errors file, (x, y, theta) jointly, chosen by the episode's seed;
- ``--arm zero``: the control: the optimal pose through the same wrapper (offset 0), so the harness path alone is measured.

    python studies/placement_perturbation.py --arm fixed \
        --errors-name peg_insertion__study__placement_errors_peg_pooled_2400r_fullres_relative.json \
        --json-out leaderboards/experiments/peg_insertion__study__placement_perturbation_fixed_seed0.json

Writes the harness's result file as ``<out_dir>/<task>__<learner>__perturbed_<arm>__<profile>__seed<k>.json``
(``leaderboards/experiments/``, never the leaderboard's ``results/``; its ``condition`` field is the harness's
``learned``, the no-fixture env in the table frame whose fixture the wrapper places, and ``training.perturbation``
says which arm and offsets). Training runs go under ``runs/placement_perturbation/<arm>/``.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import tyro

from fixture_bench.io import path_inside, read_json, results_dir as default_results_dir, runs_dir as default_runs_dir
from fixture_bench.outer.perturbed import (PerturbationConfig, PerturbedPlacementWrapper, experiments_dir, info_keys,
                                           read_error_rows)

ARMS = ("fixed", "sampled", "zero")


@dataclass
class PerturbationStudyConfig:
    arm: Literal["fixed", "sampled", "zero"]
    """``fixed``: the file's per-axis median error in every episode; ``sampled``: one of its rows per episode;
    ``zero``: offset 0 through the same wrapper (the control of the other two)."""
    errors_name: str
    """The placement-errors file (``studies/learned_placement_errors.py --json-out``) inside ``errors_dir``."""
    errors_dir: Path = field(default_factory=experiments_dir)
    """Folder of the errors file."""
    task: str = "peg_insertion"
    """Task card name, env ID or card path."""
    learner: Literal["sac", "ppo"] = "sac"
    """The learner, with the card's settings."""
    seed: int = 0
    """Training seed (one of the card's ``training_seeds``)."""
    profile: str = "quick"
    """Evaluation profile."""
    sample_seed: int = 0
    """``sampled``: mixed with each episode's seed to choose its row."""
    eval_num_envs: int = 1
    """Evaluation envs (CPU worker processes)."""
    num_envs: int = 1
    """Training envs (CPU worker processes)."""
    training_steps: Optional[int] = None
    """Training budget in env steps; default the card's (a smaller one: a result marked unfinished)."""
    checkpoint_interval_steps: Optional[int] = None
    """Checkpoint interval in env steps; default the card's."""
    learner_args: str = ""
    """Further learner options (``fixture-bench train --learner-args``); empty for the card's settings."""
    runs_dir: Path = field(default_factory=lambda: default_runs_dir() / "placement_perturbation")
    """Folder above the arms' run folders (``<runs_dir>/<arm>/``)."""
    resume: bool = False
    """Continue this arm's killed run (with the same offsets: the run folder pins them)."""
    out_dir: Path = field(default_factory=experiments_dir)
    """Folder of the result file (not the leaderboard's results folder)."""
    json_out: Optional[Path] = None
    """Also write the study record (``study_json.py``) here (refuses to overwrite)."""
    accept_dirty: bool = False
    """Run from a checkout with uncommitted code (the result records it as dirty)."""


def median_offset(names: tuple[str, ...], rows: np.ndarray) -> tuple[float, ...]:
    """Per-axis median of the signed per-episode errors (task units)."""
    return tuple(float(v) for v in np.median(rows, axis=0))


def shown(names: tuple[str, ...], offset) -> dict:
    """An offset in the errors file's units (mm, deg) for reading."""
    return {n: round(float(v) * (180.0 / math.pi if n in ("theta", "yaw") else 1000.0), 4) for n, v in zip(names, offset)}


def out_path(cfg: PerturbationStudyConfig, card) -> Path:
    return path_inside(cfg.out_dir, f"{card.name}__{cfg.learner}__perturbed_{cfg.arm}__{cfg.profile}__seed{cfg.seed}.json",
                       what="task card name")


def check(cfg: PerturbationStudyConfig, card) -> Path:
    """Every argument, before any env starts; returns the result file's path."""
    from fixture_bench.results.provenance import git_state

    if cfg.arm not in ARMS:
        raise ValueError(f"arm={cfg.arm!r} is not allowed; allowed: {', '.join(ARMS)}")
    out_dir = Path(cfg.out_dir).resolve()
    if out_dir.is_relative_to(default_results_dir().resolve()):
        raise ValueError(f"out_dir={str(cfg.out_dir)!r} is inside the leaderboard's results folder "
                         f"{default_results_dir()}: these runs are experiments, not leaderboard rows")
    if cfg.seed not in card.training_seeds:
        raise ValueError(f"seed={cfg.seed!r} is not one of task card {card.name!r}'s training_seeds {list(card.training_seeds)}")
    path = out_path(cfg, card)
    if path.exists():
        raise ValueError(f"{path} exists; experiment result files are never overwritten")
    git = git_state()
    if git.get("dirty") and not cfg.accept_dirty:
        raise ValueError(f"the checkout has uncommitted code ({git.get('dirty_files', [])[:5]}): commit first, or pass "
                         "--accept-dirty")
    return path


def main(cfg: PerturbationStudyConfig) -> dict:
    import torch

    from fixture_bench.cards import LEARNED_CONDITION, resolve_task
    from fixture_bench.harness.train import TrainConfig, train_main
    from fixture_bench.results.store import result_path, validate_harness_result, write_result_file

    card = resolve_task(cfg.task)
    path = check(cfg, card)
    names, rows = read_error_rows(cfg.errors_dir, cfg.errors_name)
    if cfg.arm == "fixed":
        pcfg = PerturbationConfig("fixed", offset=median_offset(names, rows))
    elif cfg.arm == "zero":
        pcfg = PerturbationConfig("fixed", offset=(0.0,) * len(names))
    else:
        pcfg = PerturbationConfig("sampled", errors_name=cfg.errors_name, errors_dir=cfg.errors_dir,
                                  sample_seed=cfg.sample_seed)
    if cfg.json_out:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from study_json import StudyRecord  # beside this script

        rec = StudyRecord.start("placement_perturbation", sys.argv, cfg.json_out)
    wrapper = PerturbedPlacementWrapper(pcfg)
    arm_dir = cfg.runs_dir / cfg.arm
    staging = arm_dir / "results"  # the harness names its file by condition; the experiment's name is set below
    tcfg = TrainConfig(task=cfg.task, learner=cfg.learner, condition=LEARNED_CONDITION, seed=cfg.seed,
                       profile=cfg.profile, eval_num_envs=cfg.eval_num_envs, results_dir=staging,
                       num_envs=cfg.num_envs, training_steps=cfg.training_steps,
                       checkpoint_interval_steps=cfg.checkpoint_interval_steps, learner_args=cfg.learner_args,
                       runs_dir=arm_dir, resume=cfg.resume)
    desc = pcfg.describe()
    desc["offset_shown"] = (shown(names, pcfg.offset) if cfg.arm in ("fixed", "zero")
                            else {"median": shown(names, median_offset(names, rows)), "rows": len(rows)})
    desc["errors_name"] = cfg.errors_name
    desc["errors_file_sha256"] = hashlib.sha256(path_inside(cfg.errors_dir, cfg.errors_name).read_bytes()).hexdigest()
    torch.set_num_threads(1)
    load_start = os.getloadavg()
    train_main(tcfg, env_wrapper=wrapper, extra_info_keys=info_keys(names), training_extra={"perturbation": desc})
    staged = result_path(staging, card, cfg.learner, LEARNED_CONDITION, cfg.profile, cfg.seed)
    result = validate_harness_result(read_json(staged), str(staged))
    write_result_file(path, result, overwrite=False)
    load_end = os.getloadavg()
    final = result["final"]
    print(f"[placement_perturbation {cfg.arm}] {card.metric} {final[card.metric]:.2f} at step {final['step']} over "
          f"{final['episodes']} episodes; load average at start {load_start}, at end {load_end}; wrote {path}", flush=True)
    out = {"arm": cfg.arm, "result_file": str(path), "final": final, "offset": desc["offset_shown"],
           "curve": [(r["step"], r[card.metric]) for r in result["curve"]],
           "training_wall_time_s": result["training_wall_time_s"], "evaluation_wall_time_s": result["evaluation_wall_time_s"],
           "load_avg_start": list(load_start), "load_avg_end": list(load_end)}
    if cfg.json_out:
        rec.write([out])
    return out


if __name__ == "__main__":
    main(tyro.cli(PerturbationStudyConfig))
