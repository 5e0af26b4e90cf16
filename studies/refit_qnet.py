"""Fit a fresh Q_w on the (context, pose, R^f) triples of one or more finished outer-loop runs of the same task and
pose box, with a chosen network shape: the data of several runs pooled, or another architecture tried on the same
data, without rerunning any round. The runs' own ``qnet.pt`` files are left alone; the new file is written atomically
and never over an existing one.

    python studies/refit_qnet.py --runs leaderboards/outer/runs/peg_probe_800r_k2_credit \
        leaderboards/outer/runs/peg_probe_1600r_k2_64l_credit --strides 1 1 1 --relative-pose \
        --out leaderboards/outer/runs/peg_refit_2400r_full_rel/qnet.pt

Beside the network it writes ``refit.json`` (the runs, their triples and layouts, the configs, the command, the
fit's final losses). A layout seed that two runs both rendered must have the same context image in both.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from fixture_bench.io import atomic_write_text
from fixture_bench.results.provenance import utc_timestamp
from fixture_bench.outer.driver import OuterConfig, pooled_triples
from fixture_bench.outer.qnet import FitConfig, QNet, QNetConfig


@dataclass
class RefitConfig:
    runs: tuple[Path, ...]
    """Outer-loop run folders (each with ``rounds.jsonl``, ``contexts/`` and ``qnet.pt``), same task and pose box."""
    out: Path
    """The new Q-network file (its folder also gets ``refit.json``); must not exist."""
    channels: tuple[int, int, int] = QNetConfig.channels
    """``QNetConfig.channels`` (the last is the number of keypoints)."""
    strides: tuple[int, int, int] = QNetConfig.strides
    """``QNetConfig.strides``."""
    relative_pose: bool = QNetConfig.relative_pose
    """``QNetConfig.relative_pose``."""
    epochs: int = OuterConfig.fit_epochs
    """Adam epochs (the outer loop's ``fit_epochs`` default)."""
    seed: int = 0
    """Seed of the initial weights and the fit's shuffling."""


def main(cfg: RefitConfig) -> Path:
    out = Path(cfg.out)
    record = out.parent / "refit.json"
    # both checked before the fit: a record left by another refit must not fail us after the network is written
    for path in (out, record):
        if path.exists():
            raise ValueError(f"{path} exists; choose another --out folder (a refit never replaces a network or its record)")
    torch.set_num_threads(1)
    ctx, idx, poses, rewards, seeds, (low, high) = pooled_triples(tuple(cfg.runs))
    qcfg = QNetConfig(channels=tuple(cfg.channels), strides=tuple(cfg.strides), relative_pose=cfg.relative_pose)
    fcfg = FitConfig(epochs=cfg.epochs, seed=cfg.seed)
    t0 = time.time()
    net = QNet(low, high, qcfg, seed=cfg.seed)
    hist = net.fit(ctx, idx, poses, rewards, fcfg)
    wall = time.time() - t0
    net.save(out)
    info = {"runs": [str(r) for r in cfg.runs], "triples": int(len(rewards)), "layouts": len(seeds),
            "mean_reward": float(rewards.mean()), "qnet_config": dataclasses.asdict(qcfg),
            "fit_config": dataclasses.asdict(fcfg), "final_bce": hist[-1]["bce"], "final_mse": hist[-1]["mse"],
            "fit_wall_time_s": round(wall, 1), "finished_utc": utc_timestamp(),
            "command": " ".join(shlex.quote(a) for a in ["python", *sys.argv])}
    atomic_write_text(record, json.dumps(info, indent=2) + "\n", overwrite=False, what="refit record")
    print(f"refit: {len(rewards)} triples on {len(seeds)} layouts, final cross-entropy {hist[-1]['bce']:.4f}, "
          f"{wall:.0f} s -> {out}")
    return out


if __name__ == "__main__":
    try:
        main(tyro.cli(RefitConfig))
    except ValueError as e:
        sys.exit(f"refit_qnet: {e}")
