"""A learner checkpoint on the funnel evidence's episodes (``python -m fixture_bench.benchmarks.funnel``: seeds 1000-1039, the
full episode), so that a learned policy can be set beside the scripted probe and the no-fixture searches of
leaderboards/funnel.md. Prints its success_once with a 95% Wilson interval and the steps to each success (does the
policy need the whole episode?); not part of the benchmark's tables:

    python studies/policy_on_funnel_seeds.py RUN/checkpoints/step_00040000.pt --fixture none

The task is the one the checkpoint was trained on (state observations only).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.benchmarks.funnel import EvidenceConfig
from fixture_bench.harness.stats import wilson_interval
from fixture_bench.learners import load_checkpoint
from fixture_bench.harness.record import checkpoint_env_kwargs, state_checkpoint_policy
from fixture_bench.vector.single_env import make_single_env


def success_on_seeds(checkpoint: str, fixture: str, seeds: list[int]) -> list[Optional[int]]:
    """The first success's step (1-based) of each episode (reset with each of ``seeds``) of the checkpoint's task,
    None where it never succeeded; terminations ignored."""
    env_id = load_checkpoint(Path(checkpoint))["config"]["env_id"]
    policy, _ = state_checkpoint_policy(Path(checkpoint), env_id)  # refuses an RGB checkpoint
    env = make_single_env(env_id, fixture=fixture, obs_mode="state", ignore_terminations=True,
                          **checkpoint_env_kwargs(Path(checkpoint), env_id))  # its own control mode and task variant
    out = []
    try:
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            first, t, done = None, 0, False
            while not done:
                with torch.no_grad():
                    action = policy(torch.as_tensor(obs)[None])[0]
                obs, _, _, truncated, info = env.step(action.numpy())
                t += 1
                if first is None and bool(info["success"]):
                    first = t
                done = bool(truncated)
            out.append(first)
    finally:
        env.close()
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", help="a SAC or PPO checkpoint (state observations)")
    ap.add_argument("--fixture", default="none", help="the fixture mode to run it with")
    ap.add_argument("--first-seed", type=int, default=EvidenceConfig.first_seed, help="the funnel evidence's first seed")
    ap.add_argument("--seeds", type=int, default=EvidenceConfig.seeds, help="how many episodes (seeds from --first-seed)")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {a.seeds}")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    first = success_on_seeds(a.checkpoint, a.fixture, seeds)
    steps = sorted(t for t in first if t is not None)
    k, n = len(steps), len(first)
    lo, hi = wilson_interval(k, n)
    print(f"{a.checkpoint} with fixture={a.fixture}, seeds {seeds[0]}..{seeds[-1]}: success_once {k}/{n} = {k / n:.2f} "
          f"[{lo:.2f}, {hi:.2f}]")
    if steps:
        print(f"  steps to success: median {steps[len(steps) // 2]}, {steps[0]}..{steps[-1]}; by seed: "
              + ", ".join(f"{s}: {t}" for s, t in zip(seeds, first) if t is not None))
    return dict(k=k, n=n, ci95=(lo, hi), first_success_step=first)


if __name__ == "__main__":
    main()
