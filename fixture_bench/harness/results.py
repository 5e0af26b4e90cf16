"""Moved to :mod:`fixture_bench.results.store` (docs/moves.md); these names work for one release."""

import warnings
from typing import Any

from fixture_bench._compat import REMOVED_IN
from fixture_bench.results.store import (HARNESS_REQUIRED_KEYS as REQUIRED_KEYS,  # noqa: F401
                                         HARNESS_SCHEMA as SCHEMA, build_result, card_sha256, check_learner_name, check_result_free,
                                         load_task_results, result_path, validate_harness_result, write_result_file)

warnings.warn(f"fixture_bench.harness.results moved to fixture_bench.results.store; the old name works until "
              f"{REMOVED_IN} (docs/moves.md)", DeprecationWarning, stacklevel=2)


def validate_result(obj: Any, source: str = "result") -> dict:
    """The old name of :func:`fixture_bench.results.store.validate_harness_result`."""
    return validate_harness_result(obj, source)


def __getattr__(name: str):
    if name == "RESULTS_DIR":  # was the checkout's leaderboards/results; now the output root's
        from fixture_bench.io import results_dir

        return results_dir()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
