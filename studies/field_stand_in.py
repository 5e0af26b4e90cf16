"""How well the potential field stands in for the physical fixture for one trained policy: its checkpoint evaluated
on the card's held-out episodes in each given condition (e.g. ``optimal``: the wall; ``removed_field``: the field
alone), each under the card it is read from (a second card gives a second field model). Prints one line per
condition with the per-episode successes; writes nothing.

    python studies/field_stand_in.py --checkpoint runs/peg_insertion__sac__optimal__seed0/checkpoints/step_00040000.pt \
        --conditions tasks/peg_insertion.toml:optimal tasks/peg_insertion.toml:removed_field
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import load_card
from fixture_bench.harness.evaluate import Evaluator
from fixture_bench.learners import load_policy


@dataclass
class Args:
    checkpoint: Path
    """A SAC or PPO checkpoint (``<run>/checkpoints/step_*.pt``)."""
    conditions: tuple[str, ...] = ("tasks/peg_insertion.toml:optimal", "tasks/peg_insertion.toml:removed_field")
    """``CARD:CONDITION`` pairs, CARD a card name or path."""
    episodes: int = 20
    """Held-out episodes per condition (the card's first evaluation seeds)."""
    num_envs: int = 2
    """Evaluation envs (CPU worker processes)."""


def main(args: Args) -> None:
    policy = load_policy(args.checkpoint)
    for pair in args.conditions:
        card_name, sep, condition = pair.rpartition(":")
        if not sep or not card_name:
            raise SystemExit(f"--conditions takes CARD:CONDITION pairs, got {pair!r}")
        card = load_card(card_name)
        with Evaluator(card, condition, num_envs=args.num_envs) as ev:
            s = ev.run(policy, args.episodes).summary(0)
        print(f"{card_name}:{condition}: success_once {s['success_once']:.2f} {s['episode_success_once']}", flush=True)


if __name__ == "__main__":
    main(tyro.cli(Args))
