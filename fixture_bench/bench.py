"""Moved to :mod:`fixture_bench.benchmarks.throughput` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.benchmarks.throughput")
else:
    moved("fixture_bench.bench", "fixture_bench.benchmarks.throughput")
