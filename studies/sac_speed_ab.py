"""Interleaved A/B of SAC's cost on a task: the learner at a reference commit (old) against the working tree's (new),
in one process, so that both sides see the same machine load. It times

- one gradient update at the card's settings (old and new agents built from the same seed, fed the same batches,
  in alternating blocks; the old side goes first in even blocks, the new side in odd ones), and checks how far the
  two sides' parameters are apart after the same updates (the identical-math claim: 0, or float rounding);
- one training env step with its per-step work (normaliser update, the actor's action, the env, the n-step window,
  the replay buffer), alternating old and new the same way;

and projects a quick run's training time from them: ``steps * per_step + (steps - learning_starts) * utd * per_update``.
The evaluation comes on top (it is the same code on both sides).

    python studies/sac_speed_ab.py                                     # peg, old = 5ed3ca9
    python studies/sac_speed_ab.py --threads 2                          # both sides with 2 torch threads
    python studies/sac_speed_ab.py --new-args "--hidden 128 128"        # what a narrower network would cost (new side)
    python studies/sac_speed_ab.py --json-out leaderboards/experiments/sac_speed_ab__peg__<what>.json   # keep a record
"""

from __future__ import annotations

import importlib.util
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import torch
import tyro

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import resolve_task
from fixture_bench.learners import card_settings
from fixture_bench.learners import sac as new_sac

REPO = Path(__file__).resolve().parents[1]


@dataclass
class ABConfig:
    task: str = "peg_insertion"
    """Task card whose SAC settings, observation and action sizes are timed."""
    reference: str = "5ed3ca9"
    """Commit whose ``fixture_bench/learners/sac.py`` is the old side."""
    blocks: int = 10
    """Alternating timed blocks per side."""
    updates_per_block: int = 40
    """Gradient updates in each timed block."""
    steps_per_block: int = 100
    """Env steps in each timed block."""
    threads: int = 1
    """torch intra-op threads of both sides."""
    new_args: str = ""
    """SAC options over the card's for the new side only (``--hidden 128 128``): a setting's cost, not the same math."""
    json_out: Optional[Path] = None
    """Write the timings as a study record (command, commit, machine, load averages before and after); never
    overwrites."""


def load_reference(commit: str):
    """The reference commit's sac.py as a module (it imports the rest of the package from the working tree)."""
    if not all(c in "0123456789abcdefABCDEF" for c in commit) or not 4 <= len(commit) <= 40:
        raise ValueError(f"reference={commit!r} must be a commit's hex id (4-40 digits)")
    text = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:fixture_bench/learners/sac.py"], check=True,
                          capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="sac_ref_")) / "sac_reference.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("sac_reference", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["sac_reference"] = mod
    spec.loader.exec_module(mod)
    return mod


def _agent(mod, cfg, shapes, act_dim, low, high):
    torch.manual_seed(cfg.seed)
    return mod._make_agent(shapes, act_dim, cfg, low, high, torch.device("cpu"))


def _batches(n: int, b: int, obs_dim: int, act_dim: int, gamma: float, seed: int = 0) -> list:
    g = torch.Generator().manual_seed(seed)
    return [(torch.randn(b, obs_dim, generator=g), 2 * torch.rand(b, act_dim, generator=g) - 1,
             -torch.rand(b, generator=g), torch.randn(b, obs_dim, generator=g), torch.rand(b, generator=g) < 0.02,
             torch.full((b,), gamma)) for _ in range(n)]


def main(cfg: ABConfig) -> dict:
    if cfg.threads < 1 or cfg.blocks < 1 or cfg.updates_per_block < 1 or cfg.steps_per_block < 1:
        raise ValueError("threads, blocks, updates_per_block and steps_per_block must be >= 1")
    rec = None
    if cfg.json_out is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from study_json import StudyRecord  # beside this script; refuses an existing path before any work

        rec = StudyRecord.start("sac_speed_ab", sys.argv, cfg.json_out)
    load_before = os.getloadavg()
    torch.set_num_threads(cfg.threads)
    card = resolve_task(cfg.task)
    old_sac = load_reference(cfg.reference)
    base = dict(env_id=card.env_id, **card_settings(card, "sac"))
    old_cfg = old_sac.SACConfig(**base)
    new_cfg = new_sac.SACConfig(**base)
    if cfg.new_args:
        new_cfg = tyro.cli(new_sac.SACConfig, args=shlex.split(cfg.new_args), default=new_cfg)
    from fixture_bench.vector.vec_env import make_vec_env
    envs = make_vec_env(card.env_id, 1, backend="cpu", obs_mode="state",
                        env_kwargs={**card.condition_kwargs("optimal"), "max_episode_steps": card.max_episode_steps})
    try:
        shapes = new_sac.obs_shapes(envs.single_observation_space)
        act_dim = envs.single_action_space.shape[0]
        low, high = envs.action_low, envs.action_high
        sides = {"old": (old_sac, old_cfg), "new": (new_sac, new_cfg)}
        agents = {k: _agent(m, c, shapes, act_dim, low, high) for k, (m, c) in sides.items()}
        bounds = (-1.0 / (1 - new_cfg.gamma), 5.0)

        # --- the identical-math check: the same 20 updates on both sides, same RNG stream
        same = not cfg.new_args
        if same:
            check = _batches(20, new_cfg.batch_size, shapes["state"][0], act_dim, new_cfg.gamma, seed=1)
            for k, (m, c) in sides.items():
                torch.manual_seed(123)
                for bt in check:
                    m.update(*agents[k], bt, c, bounds)
            diff = max((p - q).abs().max().item() for p, q in zip(agents["old"][0].parameters(), agents["new"][0].parameters()))
            print(f"after 20 identical updates: max |old - new| over all parameters = {diff:.3g}")

        # --- per update, interleaved
        per_update = {"old": [], "new": []}
        batches = {k: _batches(cfg.updates_per_block, c.batch_size, shapes["state"][0], act_dim, c.gamma)
                   for k, (m, c) in sides.items()}
        for k, (m, c) in sides.items():  # warm-up, untimed
            for bt in batches[k][:10]:
                m.update(*agents[k], bt, c, bounds)
        for blk in range(cfg.blocks):
            for k in (("old", "new") if blk % 2 == 0 else ("new", "old")):
                m, c = sides[k]
                t0 = time.perf_counter()
                for bt in batches[k]:
                    m.update(*agents[k], bt, c, bounds)
                per_update[k].append((time.perf_counter() - t0) / cfg.updates_per_block)

        # --- per env step (with the loop's per-step work), interleaved
        per_step = {"old": [], "new": []}
        bufs = {k: m.ReplayBuffer(cfg.blocks * cfg.steps_per_block + 10, shapes, act_dim, torch.device("cpu"))
                for k, (m, c) in sides.items()}
        wins = {k: m.NStepWindow(c.n_step, c.gamma) for k, (m, c) in sides.items()}
        obs, _ = envs.reset(seed=2**30)
        for blk in range(cfg.blocks):
            for k in (("old", "new") if blk % 2 == 0 else ("new", "old")):
                agent = agents[k][0]
                t0 = time.perf_counter()
                for _ in range(cfg.steps_per_block):
                    agent.pre.update(obs)
                    with torch.no_grad():
                        action, _ = agent.actor.sample(agent.pre(obs))
                    next_obs, reward, terminated, truncated, info = envs.step(action)
                    done = wins[k].push(obs, action, reward, info["final_obs"], terminated, truncated)
                    if done is not None:
                        bufs[k].add(*done)
                    bufs[k].note_rewards(reward, terminated)
                    bufs[k].bounds(sides[k][1].gamma)
                    obs = next_obs
                per_step[k].append((time.perf_counter() - t0) / cfg.steps_per_block)
    finally:
        envs.close()

    out = {"task": card.name, "threads": cfg.threads, "reference": cfg.reference, "new_args": cfg.new_args,
           "blocks": cfg.blocks, "updates_per_block": cfg.updates_per_block, "steps_per_block": cfg.steps_per_block,
           "load_avg_before": list(load_before), "load_avg_after": list(os.getloadavg()),
           "max_param_diff_after_20_updates": diff if same else None,
           "per_update_ms_blocks": {k: [round(v * 1e3, 3) for v in per_update[k]] for k in per_update},
           "per_env_step_ms_blocks": {k: [round(v * 1e3, 3) for v in per_step[k]] for k in per_step}}
    steps = card.protocol.training_steps
    print(f"{card.name}, torch threads {cfg.threads}, {cfg.blocks} blocks per side"
          + (f", new side with {cfg.new_args!r}" if cfg.new_args else ""))
    print(f"{'side':<5} {'ms/update':>10} {'ms/env step':>12} {'updates/run':>12} {'projected training min':>22}")
    for k, (m, c) in sides.items():
        u, s = statistics.median(per_update[k]), statistics.median(per_step[k])
        n_upd = max(0, steps - c.learning_starts) * c.utd_ratio
        proj = (steps * s + n_upd * u) / 60
        out[k] = {"ms_per_update": u * 1e3, "ms_per_env_step": s * 1e3, "projected_training_min": proj}
        print(f"{k:<5} {u * 1e3:>10.2f} {s * 1e3:>12.2f} {n_upd:>12.0f} {proj:>22.1f}")
    ratios_u = [a / b for a, b in zip(per_update["old"], per_update["new"])]
    ratios_s = [a / b for a, b in zip(per_step["old"], per_step["new"])]
    out["update_ratio_old_over_new"] = statistics.median(ratios_u)
    out["step_ratio_old_over_new"] = statistics.median(ratios_s)
    print(f"old / new per update: median {out['update_ratio_old_over_new']:.3f} (blocks {min(ratios_u):.2f}-{max(ratios_u):.2f}); "
          f"per env step: median {out['step_ratio_old_over_new']:.3f} (blocks {min(ratios_s):.2f}-{max(ratios_s):.2f})")
    print(f"load averages (1, 5, 15 min) before {tuple(round(x, 2) for x in load_before)}, after "
          f"{tuple(round(x, 2) for x in out['load_avg_after'])}")
    if rec is not None:
        print(f"wrote {rec.write([out])}")
    return out


if __name__ == "__main__":
    main(tyro.cli(ABConfig))
