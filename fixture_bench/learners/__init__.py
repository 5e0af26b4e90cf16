"""The inner-loop learners: PPO and SAC, one readable CleanRL-style file each.

Each is a function of a config (``ppo.train(PPOConfig(...))``, ``sac.train(SACConfig(...))``, returning a
summary dict; the outer loop calls it once per round) and a script (``python -m fixture_bench.learners.sac
--help``). Their runs, logs and checkpoints are laid out by ``runlog``; any checkpoint becomes a deterministic
policy for evaluation with :func:`load_policy`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import torch

if TYPE_CHECKING:
    from fixture_bench.cards import TaskCard

LEARNERS = ("ppo", "sac")
NOT_CARD_SETTINGS = ("exp_name", "init_from")
"""Learner fields a task card's ``[learners.<name>]`` must not set (besides the shared ``RunConfig`` fields, which the
harness sets from the card and the run)."""


def config_class(learner: str) -> type:
    """The config dataclass of ``learner`` (``sac`` or ``ppo``)."""
    if learner == "sac":
        from fixture_bench.learners.sac import SACConfig

        return SACConfig
    if learner == "ppo":
        from fixture_bench.learners.ppo import PPOConfig

        return PPOConfig
    raise ValueError(f"unknown learner {learner!r}; allowed: {', '.join(LEARNERS)}")


def hyperparameter_defaults(learner: str) -> dict[str, Any]:
    """The learner's own config fields (not the shared ``RunConfig`` ones, nor ``NOT_CARD_SETTINGS``) with their
    defaults: what a card may set and what the leaderboard reports when it differs."""
    from fixture_bench.learners.runlog import RunConfig

    cls = config_class(learner)
    shared = {f.name for f in dataclasses.fields(RunConfig)} | set(NOT_CARD_SETTINGS)
    default = cls()
    return {f.name: getattr(default, f.name) for f in dataclasses.fields(cls) if f.name not in shared}


def card_settings(card: TaskCard, learner: str) -> dict[str, Any]:
    """The task card's settings for ``learner`` (its ``[learners.<learner>]`` table; empty if none) as config keyword
    arguments, checked against the learner's config: a ``ValueError`` names the card, the field and the value."""
    cls = config_class(learner)
    where = f"task card {card.source}: [learners.{learner}]"
    unknown = sorted(set(card.learners) - set(LEARNERS))
    if unknown:
        raise ValueError(f"task card {card.source}: [learners] names unknown learner(s) {unknown}; allowed: {', '.join(LEARNERS)}")
    defaults = hyperparameter_defaults(learner)
    out: dict[str, Any] = {}
    for k, v in card.learners.get(learner, {}).items():
        if k not in defaults:
            raise ValueError(f"{where} {k} is not a setting of {cls.__name__} a card may choose; allowed: {', '.join(defaults)}")
        d = defaults[k]
        if isinstance(d, tuple) and isinstance(v, list):
            v = tuple(v)
        ok = (isinstance(v, bool) if isinstance(d, bool) else
              isinstance(v, (int, float)) and not isinstance(v, bool) if isinstance(d, float) else
              isinstance(v, type(d)) and not isinstance(v, bool) if d is not None else not isinstance(v, (list, dict)))
        if not ok:
            raise ValueError(f"{where} {k}={v!r}: expected a value like the default {d!r}")
        out[k] = float(v) if isinstance(d, float) else v
    try:
        cls(**out).check()
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from e
    return out


def load_checkpoint(checkpoint_path: str | Path) -> dict:
    """A learner checkpoint file (``checkpoints/step_*.pt`` or ``resume.pt`` of a run) read onto the CPU with
    ``weights_only=True`` (tensors and plain data: the file cannot run code); a missing file or one that is not a
    complete fixture-bench learner checkpoint raises one ``ValueError`` naming the file."""
    from fixture_bench.learners.runlog import CHECKPOINT_KEYS, check_payload, load_torch_file

    path = Path(checkpoint_path)
    return check_payload(load_torch_file(path, "learner checkpoint"), path, "learner checkpoint", CHECKPOINT_KEYS)


def checkpoint_policy(ckpt: dict, device: str | torch.device = "cpu",
                      source: str | Path = "checkpoint") -> Callable[[object], torch.Tensor]:
    """A loaded checkpoint (:func:`load_checkpoint`) as a deterministic policy: a callable from a batched
    observation (a ``(n, d)`` tensor, or the RGB dict of ``fixture_bench.vector.vec_env``) to a batched action tensor
    ``(n, action_dim)`` on ``device``, without gradients. Networks that do not fit the checkpoint's own config and
    shapes raise a ``ValueError`` naming ``source`` (the file)."""
    if ckpt["algo"] == "sac":
        from fixture_bench.learners.sac import policy_from_checkpoint
    else:
        from fixture_bench.learners.ppo import policy_from_checkpoint
    try:
        return policy_from_checkpoint(ckpt, torch.device(device))
    except (KeyError, TypeError, RuntimeError, AttributeError) as e:  # a hand-edited or foreign payload
        raise ValueError(f"{source} is not a usable fixture-bench {ckpt['algo']} checkpoint: its networks do not match "
                         f"its config and shapes ({type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else e!r})") from None


def load_policy(checkpoint_path: str | Path, device: str | torch.device = "cpu") -> Callable[[object], torch.Tensor]:
    """:func:`load_checkpoint` then :func:`checkpoint_policy`."""
    return checkpoint_policy(load_checkpoint(checkpoint_path), device, checkpoint_path)


__all__ = ["LEARNERS", "card_settings", "checkpoint_policy", "config_class", "hyperparameter_defaults", "load_checkpoint",
           "load_policy"]
