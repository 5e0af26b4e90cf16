"""The fixture-bench tasks; importing this module registers them with ManiSkill."""

from fixture_bench.tasks.base import FIXTURE_MODES, ContextCameraConfig, FixtureTaskEnv, UncertaintyConfig
from fixture_bench.tasks.peg_insertion import FixturePegInsertionEnv, PegInsertionConfig

TASK_IDS = ("FixturePegInsertion-v1",)

__all__ = [
    "FIXTURE_MODES",
    "TASK_IDS",
    "ContextCameraConfig",
    "FixturePegInsertionEnv",
    "FixtureTaskEnv",
    "PegInsertionConfig",
    "UncertaintyConfig",
]
