"""The fixture-bench tasks; importing this module registers them with ManiSkill."""

from fixture_bench.tasks.base import FIXTURE_MODES, ContextCameraConfig, FixtureTaskEnv, UncertaintyConfig
from fixture_bench.tasks.peg_insertion import FixturePegInsertionEnv, PegInsertionConfig
from fixture_bench.tasks.shallow_insertion import FixtureShallowInsertionEnv, ShallowInsertionConfig
from fixture_bench.tasks.wrench import FixtureWrenchEnv, WrenchConfig

TASK_IDS = ("FixturePegInsertion-v2", "FixtureWrench-v1", "FixtureShallowInsertion-v1")

__all__ = [
    "FIXTURE_MODES",
    "TASK_IDS",
    "ContextCameraConfig",
    "FixturePegInsertionEnv",
    "FixtureShallowInsertionEnv",
    "FixtureWrenchEnv",
    "FixtureTaskEnv",
    "PegInsertionConfig",
    "ShallowInsertionConfig",
    "UncertaintyConfig",
    "WrenchConfig",
]
