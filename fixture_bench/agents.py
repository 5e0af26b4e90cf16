"""Moved to :mod:`fixture_bench.scene.agents` (docs/moves.md); this name works for one release."""

from fixture_bench._compat import moved, run_moved

if __name__ == "__main__":
    run_moved("fixture_bench.scene.agents")
else:
    moved("fixture_bench.agents", "fixture_bench.scene.agents")
