"""Moved to :mod:`fixture_bench.vector.single_env` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.vector.single_env")
else:
    moved("fixture_bench.single_env", "fixture_bench.vector.single_env")
