"""Statistics of the leaderboard with rliable (Agarwal et al. 2021): per (task, learner, condition, profile)
the final metric's mean over seeds with a 95% stratified-bootstrap CI, the interquartile mean where there are
at least ``IQM_MIN_SEEDS`` seeds, and the probability that one condition improves on another; plus the env
steps to first reach 20% success on the seed-mean learning curve, and the fixture's speed-up ratio.

One task per table here, so the score matrices rliable takes are ``(seeds, 1)``: its stratified bootstrap then
resamples seeds with replacement.
"""

from __future__ import annotations

import math
import warnings
from typing import Optional, Sequence

import numpy as np

BOOTSTRAP_REPS = 10_000
"""Bootstrap replications of a mean or IQM CI (rliable's default is 50k; 10k keeps the CI ends' Monte-Carlo error
near 0.005 at a tenth of a second)."""
PROBABILITY_REPS = 2_000
"""Replications of the probability-of-improvement CI: each one runs a Mann-Whitney test (~1 ms), so rliable's 50k
would take a minute per pair."""
IQM_MIN_SEEDS = 5
"""The interquartile mean trims a quarter of the runs at each end: below 5 seeds it trims nothing meaningful."""
THRESHOLD = 0.2
"""The learning-speed threshold: the paper reports the steps to 20% success (5k with the optimal fixture, 40k without)."""


def _interval_estimate(data, aggregate, seed: int, reps: int) -> tuple[float, tuple[float, float]]:
    """rliable's point estimate of ``aggregate`` over ``data`` (a score matrix; a list of them for a statistic of
    several, bootstrapped independently) and its 95% percentile stratified-bootstrap CI, seeded by ``seed``. The
    bootstrap draws from numpy's global RNG besides the ``random_state`` it is given (measured: the same scores gave a
    P(X > Y) CI lower bound of 0.11 or 0.22 after ``np.random.seed(3)`` or ``(4)``), so the global RNG is seeded for it
    and restored after: a table does not depend on what ran before it."""
    from rliable import library as rly

    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch 7 deprecates the RandomState that rliable passes
            point, ci = rly.get_interval_estimates({"s": data}, lambda *a: np.array([aggregate(*a)]), reps=reps,
                                                   random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(state)
    return float(point["s"][0]), (float(ci["s"][0, 0]), float(ci["s"][1, 0]))


def _matrix(scores: Sequence[float]) -> np.ndarray:
    a = np.asarray(scores, dtype=np.float64).reshape(-1, 1)
    if a.size == 0:
        raise ValueError("no scores: a statistic needs at least one seed")
    if not np.isfinite(a).all():
        raise ValueError(f"scores must be finite, got {a.ravel().tolist()}")
    return a


def mean_ci(scores: Sequence[float], seed: int = 0, reps: int = BOOTSTRAP_REPS) -> tuple[float, tuple[float, float]]:
    """Mean over seeds and its 95% percentile stratified-bootstrap CI. One seed gives a zero-width CI (there is no
    spread over seeds to resample)."""
    from rliable import metrics

    return _interval_estimate(_matrix(scores), metrics.aggregate_mean, seed, reps)


def iqm_ci(scores: Sequence[float], seed: int = 0, reps: int = BOOTSTRAP_REPS) -> Optional[tuple[float, tuple[float, float]]]:
    """Interquartile mean and its 95% CI, or None with fewer than ``IQM_MIN_SEEDS`` seeds."""
    from rliable import metrics

    m = _matrix(scores)
    if m.shape[0] < IQM_MIN_SEEDS:
        return None
    return _interval_estimate(m, metrics.aggregate_iqm, seed, reps)


def probability_of_improvement(x: Sequence[float], y: Sequence[float], seed: int = 0,
                               reps: int = PROBABILITY_REPS) -> tuple[float, tuple[float, float]]:
    """P(X > Y) over seeds (Mann-Whitney: ties count one half) and its 95% CI (rliable's stratified independent
    bootstrap of both sets of runs)."""
    from rliable import metrics

    return _interval_estimate([_matrix(x), _matrix(y)], metrics.probability_of_improvement, seed, reps)


def mean_curve(curves: Sequence[Sequence[tuple[int, float]]]) -> list[tuple[int, float, float, float]]:
    """Seed curves ``[(step, value), ...]`` -> ``(step, mean, min, max)`` at the steps every seed evaluated."""
    if not curves:
        return []
    common = set.intersection(*({s for s, _ in c} for c in curves))
    out = []
    for step in sorted(common):
        vals = [dict(c)[step] for c in curves]
        out.append((step, float(np.mean(vals)), float(np.min(vals)), float(np.max(vals))))
    return out


def steps_to_threshold(curve: Sequence[tuple[int, float]], threshold: float = THRESHOLD) -> Optional[int]:
    """The first step of a ``(step, value)`` curve whose value reaches ``threshold``; None if none does."""
    for step, v in sorted(curve):
        if v >= threshold - 1e-12:
            return int(step)
    return None


def speedup(steps_fixture: Optional[int], steps_none: Optional[int], budget: int) -> tuple[Optional[float], str]:
    """How many times sooner the fixture reaches the threshold than no fixture: ``(ratio, text)``. Where no
    fixture never reaches it within ``budget``, the ratio is a lower bound (``>= budget / steps_fixture``);
    where the fixture never does, there is no ratio."""
    if steps_fixture is None:
        return None, "–" if steps_none is None else "< 1 (the fixture never reached it)"
    if steps_none is None:
        r = budget / steps_fixture
        return r, f">= {r:.3g}"
    r = steps_none / steps_fixture
    return r, f"{r:.3g}"


def mean_curve_ci(curves: Sequence[Sequence[tuple[int, float]]], seed: int = 0,
                  reps: int = BOOTSTRAP_REPS) -> list[tuple[int, float, float, float]]:
    """Seed curves ``[(step, value), ...]`` -> ``(step, mean, ci_low, ci_high)`` at the steps every seed evaluated:
    the seed mean and its 95% percentile stratified-bootstrap CI, the method ``mean_ci`` runs through rliable (one
    task: seeds resampled with replacement), drawn once for all steps from a generator seeded by ``seed`` so a figure
    is the same on every rebuild; one seed gives a zero-width band."""
    if not curves:
        return []
    common = sorted(set.intersection(*({s for s, _ in c} for c in curves)))
    if not common:
        return []
    m = np.array([[dict(c)[s] for s in common] for c in curves], dtype=np.float64)  # (seeds, steps)
    if not np.isfinite(m).all():
        raise ValueError(f"curve values must be finite, got {m.tolist()}")
    # one resampling of the seeds per replication, shared by every step: a band is a curve's, not per-point noise
    idx = np.random.default_rng(seed).integers(0, m.shape[0], size=(reps, m.shape[0]))
    boot = m[idx].mean(axis=1)  # (reps, steps)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    mean = m.mean(axis=0)
    return [(int(s), float(mean[i]), float(lo[i]), float(hi[i])) for i, s in enumerate(common)]


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate k/n (one seed's episodes: a probe row, a funnel condition)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))
