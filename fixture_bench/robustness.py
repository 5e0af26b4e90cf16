"""Moved to :mod:`fixture_bench.benchmarks.robustness` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.benchmarks.robustness")
else:
    moved("fixture_bench.robustness", "fixture_bench.benchmarks.robustness")
