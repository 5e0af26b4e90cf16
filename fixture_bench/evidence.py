"""Moved to :mod:`fixture_bench.benchmarks.funnel` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.benchmarks.funnel")
else:
    moved("fixture_bench.evidence", "fixture_bench.benchmarks.funnel")
