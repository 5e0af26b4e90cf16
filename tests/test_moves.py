"""The names before the structure move keep working for one release (docs/moves.md): each old module imports with a
DeprecationWarning and is the new module itself; the split ones re-export their names; ``python -m <old>`` runs the
new module."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import pytest

MOVED = {
    "fixture_bench.fixtures": "fixture_bench.scene.fixtures",
    "fixture_bench.potential_field": "fixture_bench.scene.potential_field",
    "fixture_bench.agents": "fixture_bench.scene.agents",
    "fixture_bench.impedance": "fixture_bench.scene.impedance",
    "fixture_bench.meshes": "fixture_bench.scene.meshes",
    "fixture_bench.vulkan_check": "fixture_bench.scene.vulkan_check",
    "fixture_bench.vec": "fixture_bench.vector.vec_env",
    "fixture_bench.single_env": "fixture_bench.vector.single_env",
    "fixture_bench.record": "fixture_bench.harness.record",
    "fixture_bench.bench": "fixture_bench.benchmarks.throughput",
    "fixture_bench.robustness": "fixture_bench.benchmarks.robustness",
    "fixture_bench.evidence": "fixture_bench.benchmarks.funnel",
    "fixture_bench.demo": "fixture_bench.benchmarks.demo",
    "fixture_bench.bandits.bench": "fixture_bench.benchmarks.bandit_regret",
}


@pytest.mark.parametrize("old, new", MOVED.items(), ids=list(MOVED))
def test_old_module_is_the_new_one_and_warns(old, new):
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=rf"{old} moved to {new}"):
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)


@pytest.mark.parametrize("old, names", [
    ("fixture_bench.leaderboard_io", ("atomic_write_json", "safe_name", "path_inside", "describe_machine", "git_state",
                                      "refuse_dirty", "validate_result", "load_results", "write_result", "markdown_table",
                                      "regenerate_leaderboard", "check_leaderboards_dir", "_json_default", "_version")),
    ("fixture_bench.harness.results", ("build_result", "result_path", "validate_result", "load_task_results", "SCHEMA",
                                       "RESULTS_DIR")),
], ids=["leaderboard_io", "harness.results"])
def test_split_module_keeps_its_names(old, names):
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match="docs/moves.md"):
        module = importlib.import_module(old)
    missing = [n for n in names if not hasattr(module, n)]
    assert missing == []


def test_old_scripted_and_card_names_still_import():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        from fixture_bench.cards import METRICS, end_of_episode_metrics  # noqa: F401
        from fixture_bench.scripted import PEG_POLICIES, WRENCH_POLICIES, PegWallProbe, scripted_policies
    assert PEG_POLICIES["wall_probe"] is PegWallProbe and set(WRENCH_POLICIES) <= set(scripted_policies())


def test_python_dash_m_of_an_old_name_runs_the_new_module():
    p = subprocess.run([sys.executable, "-m", "fixture_bench.leaderboard_io", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "throughput" in p.stdout and "robustness" in p.stdout, p.stdout + p.stderr
