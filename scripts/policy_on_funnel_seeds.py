"""A learner checkpoint on the funnel evidence's episodes (``python -m fixture_bench.evidence``: seeds 1000-1039, the
full episode), so that a learned policy can be set beside the scripted probe and the no-fixture searches of
leaderboards/funnel.md. Prints its success_once with a 95% Wilson interval; not part of the benchmark's tables:

    python scripts/policy_on_funnel_seeds.py RUN/checkpoints/step_00040000.pt --fixture none

The task is the one the checkpoint was trained on (state observations only).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.evidence import EvidenceConfig, wilson_interval
from fixture_bench.learners import load_checkpoint
from fixture_bench.record import state_checkpoint_policy
from fixture_bench.single_env import make_single_env


def success_on_seeds(checkpoint: str, fixture: str, seeds: list[int]) -> list[bool]:
    """success_once of each episode (reset with each of ``seeds``) of the checkpoint's task, terminations ignored."""
    env_id = load_checkpoint(Path(checkpoint))["config"]["env_id"]
    policy, _ = state_checkpoint_policy(Path(checkpoint), env_id)  # refuses an RGB checkpoint
    env = make_single_env(env_id, fixture=fixture, obs_mode="state", ignore_terminations=True)
    out = []
    try:
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            once, done = False, False
            while not done:
                with torch.no_grad():
                    action = policy(torch.as_tensor(obs)[None])[0]
                obs, _, _, truncated, info = env.step(action.numpy())
                once, done = once or bool(info["success"]), bool(truncated)
            out.append(once)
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
    ok = success_on_seeds(a.checkpoint, a.fixture, seeds)
    k, n = sum(ok), len(ok)
    lo, hi = wilson_interval(k, n)
    print(f"{a.checkpoint} with fixture={a.fixture}, seeds {seeds[0]}..{seeds[-1]}: success_once {k}/{n} = {k / n:.2f} "
          f"[{lo:.2f}, {hi:.2f}]; successful seeds: {[s for s, x in zip(seeds, ok) if x]}")
    return dict(k=k, n=n, ci95=(lo, hi), success=ok)


if __name__ == "__main__":
    main()
