"""Adding a task touches only its env file, its card (``tasks/*.toml``) and its scripted file (``scripted/``): a tiny
fourth task, written into a temporary package outside fixture-bench, gets registered, a card, a probe, a funnel plan
and a leaderboard row, with no edit of fixture-bench itself (docs/adding_a_task.md)."""

from __future__ import annotations

import importlib
import json
import sys
import textwrap
from pathlib import Path

import pytest

from fixture_bench.cards import fixture_task_ids, load_card
from fixture_bench.scripted import funnel_plan, registered_tasks, scripted_policies

PEG_CARD = Path(__file__).resolve().parents[1] / "tasks" / "peg_insertion.toml"
ENV_ID = "FixturePegInsertionWide-v0"

# The env file: the peg task with a 2 mm radial clearance (an easier hole), registered under its own ID.
ENV_FILE = f'''
from dataclasses import dataclass

from mani_skill.utils.registration import register_env

from fixture_bench.tasks.peg_insertion import FixturePegInsertionEnv, PegInsertionConfig


@dataclass(frozen=True)
class WideConfig(PegInsertionConfig):
    clearance_m: float = 0.002
    """Radial clearance between peg and hole, metres (the peg task's is 1 mm)."""


@register_env("{ENV_ID}", max_episode_steps=100)
class FixturePegInsertionWideEnv(FixturePegInsertionEnv):
    """The peg insertion with a 2 mm clearance: a tiny fourth task (tests/test_new_task.py)."""

    config_class = WideConfig
'''

# The scripted file: its probe and its no-fixture search, and its funnel plan, through the one registry.
SCRIPTED_FILE = f'''
from fixture_bench.scripted import FunnelPlan, PegDescendOnEstimate, PegWallProbe, noise_and_timing, register_task

POLICIES = {{"wide_wall_probe": PegWallProbe, "wide_descend": PegDescendOnEstimate}}
FUNNEL_PLAN = FunnelPlan(
    probe="wide_wall_probe", searches=("wide_descend",), extra_runs=(),
    targets={{"probe_optimal_min": 0.8, "best_search_none_max": 0.3}},
    parameters=lambda env: {{"radial_clearance_mm": env.unwrapped.cfg.clearance_m * 1000}} | noise_and_timing(env),
    results_subdir="funnel_peg_wide", table="funnel_peg_wide.md",
)
register_task("{ENV_ID}", POLICIES, FUNNEL_PLAN)
'''


@pytest.fixture(scope="module")
def wide_task(tmp_path_factory):
    """The temporary package ``wide_task`` (env file and scripted file) imported, and its card: name -> path."""
    root = tmp_path_factory.mktemp("outside")
    pkg = root / "wide_task"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "env.py").write_text(textwrap.dedent(ENV_FILE))
    (pkg / "scripted.py").write_text(textwrap.dedent(SCRIPTED_FILE))
    card = PEG_CARD.read_text()
    card = card.replace('env_id = "FixturePegInsertion-v2"', f'env_id = "{ENV_ID}"')
    card = card.replace('scripted_probe = "wall_probe"', 'scripted_probe = "wide_wall_probe"')
    card = card.replace('[carried_results]\n"FixturePegInsertion-v1" = ["sparse"]\n', "")
    card += "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"
    (root / "cards").mkdir()
    card_path = root / "cards" / "peg_wide.toml"
    card_path.write_text(card)
    sys.path.insert(0, str(root))
    try:
        importlib.import_module("wide_task.env")
        importlib.import_module("wide_task.scripted")
        yield card_path
    finally:
        sys.path.remove(str(root))


def test_registration_and_card(wide_task):
    assert ENV_ID in fixture_task_ids()
    card = load_card(wide_task)
    assert card.env_id == ENV_ID and card.name == "peg_wide" and card.scripted_probe == "wide_wall_probe"
    # the pose space comes from the env class: the peg's wall on the same box
    assert card.fixture_pose_space == load_card("peg_insertion").fixture_pose_space
    assert {"wide_wall_probe", "wide_descend"} <= set(scripted_policies())
    assert registered_tasks()[ENV_ID].funnel is funnel_plan(ENV_ID)


def test_funnel_plan_runs_into_its_own_table(wide_task, tmp_path):
    from fixture_bench.benchmarks.funnel import EvidenceConfig
    from fixture_bench.benchmarks.funnel import main as funnel_main

    lb = tmp_path / "leaderboards"
    funnel_main(EvidenceConfig(env_id=str(wide_task), seeds=2, leaderboards_dir=lb, accept_dirty=True))
    (result,) = sorted((lb / "results" / "funnel_peg_wide").glob("*.json"))
    obj = json.loads(result.read_text())
    assert obj["env_id"] == ENV_ID and obj["physics"]["radial_clearance_mm"] == pytest.approx(2.0)
    runs = {(r["policy"], r["fixture"]) for r in obj["conditions"]}
    assert ("wide_wall_probe", "optimal") in runs and ("wide_descend", "none") in runs
    assert all(r["episodes"] == 2 for r in obj["conditions"])
    assert f"# Funnel evidence of peg_wide ({ENV_ID})" in (lb / "funnel_peg_wide.md").read_text()


def test_probe_gets_a_leaderboard_row(wide_task, tmp_path):
    from fixture_bench.harness import leaderboard
    from fixture_bench.harness.train import EvaluateConfig, evaluate_main

    results = tmp_path / "results"
    evaluate_main(EvaluateConfig(task=str(wide_task), learner="probe", condition="optimal", profile="tiny",
                                 eval_num_envs=1, results_dir=results))
    (row,) = (results / "peg_wide").glob("*.json")
    assert row.name == "probe__optimal__tiny__seed0.json"
    out = tmp_path / "board"
    out.mkdir()
    leaderboard.regenerate(results, out, (load_card(wide_task),), accept_dirty=True)
    board = json.loads((out / "peg_wide.json").read_text())
    assert [(e["learner"], e["condition"]) for e in board["entries"]] == [("probe", "optimal")]
    assert board["entries"][0]["env_id"] == ENV_ID
