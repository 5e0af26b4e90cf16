"""fixture-bench: fixture-scaffolded robot skill learning on ManiSkill3 (Shao, Migimatsu, Bohg, ICRA 2020).

``import fixture_bench`` registers the tasks, so ``gym.make("FixturePegInsertion-v2", fixture="optimal")``
works. ``make_single_env`` gives one CPU env with numpy in and out that passes gymnasium's ``check_env``.
"""

from fixture_bench.tasks import TASK_IDS, FixtureTaskEnv, UncertaintyConfig  # noqa: F401  (registers)
from fixture_bench.vector.single_env import make_single_env  # noqa: E402

__version__ = "0.1.0"
__all__ = ["TASK_IDS", "FixtureTaskEnv", "UncertaintyConfig", "make_single_env", "__version__"]
