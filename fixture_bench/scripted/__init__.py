"""Scripted policies: each task's fixture probe, its strongest no-fixture searches and its funnel plan, one file per
task (``scripted/<task>.py``), offered through one explicit registry (:func:`register_task`).

Importing this package registers the built-in tasks' files; an outside task's scripted file registers itself when
imported (docs/adding_a_task.md).
"""

from fixture_bench.scripted.common import (ACTION_SCALE_M, ROT_SCALE_RAD, FunnelPlan, ScriptedTask, TcpRelativeActions, WithCommandedTarget, commanded_target,
                                           ee_action_limit_mm, episode_limit, funnel_plan, funnel_plans, noise_and_timing, observation_extras, register_task, registered_tasks, run_scripted_episodes, scripted_policies)
from fixture_bench.scripted.peg_insertion import (PEG_POLICIES, SEARCH_PATTERNS, PegDescendOnEstimate, PegPressSearch, PegWallProbe)
from fixture_bench.scripted.shallow_insertion import SHALLOW_POLICIES, SHALLOW_STRATEGIES, ShallowInsertProbe
from fixture_bench.scripted.wrench import TURN_CENTERS, WRENCH_POLICIES, WrenchTurn

__all__ = [
    "ACTION_SCALE_M", "ROT_SCALE_RAD", "FunnelPlan", "ScriptedTask", "TcpRelativeActions", "WithCommandedTarget", "commanded_target", "ee_action_limit_mm", "episode_limit", "funnel_plan", "funnel_plans",
    "noise_and_timing", "observation_extras", "register_task", "registered_tasks", "run_scripted_episodes",
    "scripted_policies", "PEG_POLICIES", "SEARCH_PATTERNS", "PegDescendOnEstimate", "PegPressSearch", "PegWallProbe", "SHALLOW_POLICIES",
    "SHALLOW_STRATEGIES", "ShallowInsertProbe", "TURN_CENTERS", "WRENCH_POLICIES", "WrenchTurn",
]
