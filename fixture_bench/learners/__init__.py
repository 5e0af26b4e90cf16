"""The inner-loop learners: PPO and SAC, one readable CleanRL-style file each.

Each is a function of a config (``ppo.train(PPOConfig(...))``, ``sac.train(SACConfig(...))``, returning a
summary dict; the outer loop calls it once per round) and a script (``python -m fixture_bench.learners.sac
--help``). Their runs, logs and checkpoints are laid out by ``runlog``; any checkpoint becomes a deterministic
policy for evaluation with :func:`load_policy`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import torch

LEARNERS = ("ppo", "sac")


def load_policy(checkpoint_path: str | Path, device: str | torch.device = "cpu") -> Callable[[object], torch.Tensor]:
    """A checkpoint (``checkpoints/step_*.pt`` or ``resume.pt`` of a run) as a deterministic policy: a callable
    from a batched observation (a ``(n, d)`` tensor, or the RGB dict of ``fixture_bench.vec``) to a batched
    action tensor ``(n, action_dim)`` on ``device``, without gradients."""
    path = Path(checkpoint_path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    algo = ckpt.get("algo") if isinstance(ckpt, dict) else None
    if algo not in LEARNERS:
        raise ValueError(f"{path} is not a fixture-bench learner checkpoint (algo {algo!r}; allowed: {', '.join(LEARNERS)})")
    if algo == "sac":
        from fixture_bench.learners.sac import policy_from_checkpoint
    else:
        from fixture_bench.learners.ppo import policy_from_checkpoint
    return policy_from_checkpoint(ckpt, torch.device(device))


__all__ = ["LEARNERS", "load_policy"]
