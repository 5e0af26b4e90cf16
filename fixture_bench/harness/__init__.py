"""The harness: task cards -> runs -> result files -> leaderboard and figures.

- :func:`evaluate_policy` (``evaluate.py``): any policy under a card's protocol, into a result file;
  :func:`evaluate_checkpoints`: an outside method's policy per checkpoint, into a full learning-curve result
  (``fixture-bench evaluate --policy MODULE:FACTORY --checkpoints DIR``, ``outside.py``; docs/submit.md);
- ``train.py``: ``fixture-bench train`` / ``evaluate`` (SAC, PPO, the scripted probe);
- ``results.py``: result files and their provenance; ``stats.py``: rliable statistics;
- ``leaderboard.py``: ``fixture-bench leaderboard`` (``leaderboards/README.md``, ``<task>.json``, figures);
- ``demos.py``: ``fixture-bench demos`` (the probe's successful episodes as ManiSkill trajectories).
"""

from fixture_bench.harness.evaluate import EpisodeStats, Evaluator, ProbePolicy, evaluate_checkpoints, evaluate_policy

__all__ = ["EpisodeStats", "Evaluator", "ProbePolicy", "evaluate_checkpoints", "evaluate_policy"]
