"""The harness's per-episode metrics: which info entries each needs and how the episodes' values reduce to one number.

``success_once`` is the paper's "completing the task before the end of the episode" (ManiSkill's ``success_once``);
``turning_rate`` the paper's wrench metric (:func:`fixture_bench.tasks.wrench.turning_rate` of the bolt's angle at
each episode's end, which the task reports as ``info["bolt_angle_deg"]``).
"""

from __future__ import annotations

import types
from typing import Any, Callable, Mapping

from fixture_bench.tasks.wrench import turning_rate

END_OF_EPISODE_METRICS: Mapping[str, tuple[str, Callable[..., float]]] = types.MappingProxyType(
    {"turning_rate": ("bolt_angle_deg", turning_rate)})
"""Metrics of a per-step info entry's value at each episode's last step: metric -> (info key, reduction over the
episodes' values)."""
METRICS = ("success_once", *END_OF_EPISODE_METRICS)
"""Metrics the harness computes over evaluation episodes."""
METRIC_INFO_KEYS: Mapping[str, tuple[str, ...]] = types.MappingProxyType(
    {"success_once": (), **{m: (key,) for m, (key, _) in END_OF_EPISODE_METRICS.items()}})
"""The per-step info entries each metric needs at the evaluation episodes' last step."""


def end_of_episode_metrics(final_info: Mapping[str, Any]) -> dict[str, float]:
    """Every ``END_OF_EPISODE_METRICS`` entry whose info key ``final_info`` holds (key -> the episodes' last values)."""
    return {m: reduce(final_info[key]) for m, (key, reduce) in END_OF_EPISODE_METRICS.items() if key in final_info}
