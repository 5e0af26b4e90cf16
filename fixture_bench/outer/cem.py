"""The cross-entropy method (Rubinstein and Kroese, 2004) as the paper uses it to take the argmax of Q_w over
fixture poses: sample ``num_samples`` (M) poses, fit a Gaussian to the best ``num_elite`` (N), repeat for
``iterations`` (6) rounds. Pure numpy; the objective is called once per iteration on all M poses at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fixture_bench.bandits.algorithms import _check_box


@dataclass(frozen=True)
class CEMConfig:
    """Settings of one CEM maximisation."""

    num_samples: int = 64
    """M: poses sampled per iteration (one batched objective call each)."""
    num_elite: int = 6
    """N: the best samples the next Gaussian is fitted to."""
    iterations: int = 6
    """Sampling rounds (the paper's six)."""
    init_std_frac: float = 0.5
    """Initial standard deviation per dimension, as a fraction of the box's width (the first mean is the box's
    centre): 0.5 spreads the first samples over the whole box once they are clipped into it."""
    min_std_frac: float = 1e-3
    """Floor of the standard deviation, as a fraction of the width, so the search never collapses to a point
    before its last iteration."""

    def __post_init__(self):
        for k in ("num_samples", "num_elite", "iterations"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"CEMConfig.{k} must be an int >= 1, got {v!r}")
        if self.num_elite > self.num_samples:
            raise ValueError(f"CEMConfig.num_elite ({self.num_elite}) must be <= num_samples ({self.num_samples})")
        for k in ("init_std_frac", "min_std_frac"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CEMConfig.{k} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class CEMResult:
    """The best pose seen and what the search did."""

    x: np.ndarray
    """The best sample over all iterations, shape ``(d,)``, inside the box."""
    value: float
    """Its objective value."""
    mean: np.ndarray
    """The last Gaussian's mean."""
    std: np.ndarray
    """The last Gaussian's standard deviation per dimension."""
    evaluations: int
    """Poses evaluated (M x iterations)."""


def cem_maximize(objective: Callable[[np.ndarray], np.ndarray], low, high, cfg: CEMConfig = CEMConfig(),
                 seed: int = 0) -> CEMResult:
    """Maximise ``objective`` over the box ``[low, high]``.

    ``objective`` takes poses ``(M, d)`` (float64, inside the box) and returns ``(M,)`` values. Samples are
    clipped into the box (a maximum on the boundary stays reachable). Deterministic for a given ``seed``.
    """
    lo, hi = _check_box(low, high)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    width = hi - lo
    mean = (lo + hi) / 2.0
    std = cfg.init_std_frac * width
    best_x, best_v = None, -math.inf
    for it in range(cfg.iterations):
        x = np.clip(mean + std * rng.standard_normal((cfg.num_samples, lo.size)), lo, hi)
        v = np.asarray(objective(x), dtype=np.float64).reshape(-1)
        if v.shape != (cfg.num_samples,):
            raise ValueError(f"objective must return {cfg.num_samples} values for {cfg.num_samples} poses, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"objective returned non-finite values at iteration {it}: {v[~np.isfinite(v)][:5].tolist()}")
        order = np.argsort(-v, kind="stable")
        if v[order[0]] > best_v:
            best_v, best_x = float(v[order[0]]), x[order[0]].copy()
        elite = x[order[: cfg.num_elite]]
        mean = elite.mean(axis=0)
        std = np.maximum(elite.std(axis=0), cfg.min_std_frac * width)
    assert best_x is not None
    return CEMResult(x=best_x, value=best_v, mean=mean, std=std, evaluations=cfg.num_samples * cfg.iterations)
