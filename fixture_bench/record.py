"""Moved to :mod:`fixture_bench.harness.record` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.harness.record")
else:
    moved("fixture_bench.record", "fixture_bench.harness.record")
