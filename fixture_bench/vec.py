"""Moved to :mod:`fixture_bench.vector.vec_env` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.vector.vec_env")
else:
    moved("fixture_bench.vec", "fixture_bench.vector.vec_env")
