"""The ``fixture-bench`` command: every subcommand's help, a clear error for an unknown one, ``cards``, and the
demo end to end on two seeds."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fixture_bench import cli

FORWARDED = ("bench", "evidence", "robustness")
"""Subcommands whose modules other parts of the project provide."""


def test_console_script_help_lists_every_subcommand():
    exe = Path(sys.executable).with_name("fixture-bench")
    assert exe.exists(), "the fixture-bench console script is not installed (pip install -e .)"
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for name in cli.SUBCOMMANDS:
        assert f"  {name} " in out.stdout
    assert f"usage: fixture-bench {{{','.join(cli.SUBCOMMANDS)}}}" in out.stdout


def test_no_subcommand_prints_usage_and_fails(capsys):
    assert cli.main([]) == 2
    assert "usage: fixture-bench" in capsys.readouterr().out


def test_unknown_subcommand_names_the_allowed_ones(capsys):
    assert cli.main(["trian", "--steps", "5"]) == 2
    err = capsys.readouterr().err
    assert f"unknown subcommand 'trian'; allowed: {', '.join(cli.SUBCOMMANDS)}" in err


@pytest.mark.parametrize("name", [n for n in cli.SUBCOMMANDS if n not in FORWARDED])
def test_own_subcommand_help(name, capsys):
    with pytest.raises(SystemExit) as ex:
        cli.main([name, "--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: fixture-bench {name}" in out


@pytest.mark.parametrize("condition", cli.BASELINE_CONDITIONS)
def test_baseline_condition_help(condition, capsys):
    with pytest.raises(SystemExit) as ex:
        cli.main(["baseline", condition, "--help"])
    assert ex.value.code == 0
    assert f"usage: fixture-bench baseline {condition}" in capsys.readouterr().out


def test_baseline_unknown_condition_names_the_allowed_ones(capsys):
    assert cli.main(["baseline", "optimum"]) == 2
    assert "unknown condition 'optimum'; allowed: none, suboptimal, optimal, learned" in capsys.readouterr().err


@pytest.mark.parametrize("name", FORWARDED)
def test_forwarded_subcommand_help(name, capsys):
    module = cli.SUBCOMMANDS[name][0]
    if importlib.util.find_spec(module) is None:
        # not written yet in this checkout: the command must say so in one line, not with a traceback
        assert cli.main([name, "--help"]) == 2
        assert f"fixture-bench {name}: the module {module} is not part of this installation" in capsys.readouterr().err
        return
    with pytest.raises(SystemExit) as ex:
        cli.main([name, "--help"])
    assert ex.value.code == 0
    assert f"usage: fixture-bench {name}" in capsys.readouterr().out


def test_subcommand_rejects_an_unknown_option(capsys):
    with pytest.raises(SystemExit) as ex:
        cli.main(["demo", "--episods", "3"])
    assert ex.value.code == 2
    assert "--episods" in capsys.readouterr().err


def test_cards_lists_peg_insertion(capsys):
    assert cli.main(["cards"]) == 0
    out = capsys.readouterr().out
    assert "peg_insertion" in out and "FixturePegInsertion-v2" in out and "wall_probe" in out


def test_cards_show_and_unknown(capsys):
    assert cli.main(["cards", "show", "FixturePegInsertion-v2"]) == 0
    out = capsys.readouterr().out
    assert "protocol: 40000 training steps, a checkpoint every 500, 5000 evaluation steps per checkpoint" in out
    assert "optimal: fixture='optimal'" in out
    assert cli.main(["cards", "show", "wrench"]) == 0
    assert "metric: turning_rate" in capsys.readouterr().out
    assert cli.main(["cards", "show", "spanner"]) == 2
    assert "card='spanner' names no task card; allowed: a card name or env ID, peg_insertion" in capsys.readouterr().err


def test_demo_end_to_end(tmp_path, capsys):
    """Two seeds per condition: what the demo prints is what results.json holds (counts, rates, Wilson intervals
    computed here by scipy), the fixture's effect shows (optimal above none), and the recorded episode is the first
    optimal success, its video real frames."""
    import imageio.v2 as imageio
    from scipy.stats import binomtest

    out_dir = tmp_path / "demo"
    assert cli.main(["demo", "--episodes", "2", "--out-dir", str(out_dir)]) == 0
    printed = capsys.readouterr().out
    results = json.loads((out_dir / "results.json").read_text())
    assert results["env_id"] == "FixturePegInsertion-v2"
    conds = results["conditions"]
    assert set(conds) == {"none", "suboptimal", "optimal"}
    max_steps = results["max_episode_steps"]
    for cond, r in conds.items():
        assert r["episodes"] == 2 and r["seeds"] == [10000, 10001] and r["kwargs"] == {"fixture": cond}
        k = sum(r["success"])
        assert r["successes"] == k and r["success_rate"] == k / 2 and len(r["steps"]) == 2
        # steps to the first success, the full episode where there was none
        assert all((0 < st <= max_steps) if ok else st == max_steps for st, ok in zip(r["steps"], r["success"])), r
        ci = binomtest(k, 2).proportion_ci(confidence_level=0.95, method="wilson")
        assert r["wilson_95"] == pytest.approx([ci.low, ci.high], abs=1e-3)  # scipy's z is 1.95996, the demo's 1.96
        assert f"  {cond:<11} {k:>3}/2 successes" in printed  # the progress line
        row = f"\n{cond:<12} {cond:<11} {k:>3}/2   {100 * k / 2:5.1f}%  [{100 * ci.low:5.1f}%, {100 * ci.high:5.1f}%]"
        assert row in printed, f"no table row {row!r} in:\n{printed}"
    assert conds["optimal"]["success_rate"] > conds["none"]["success_rate"], conds
    rec = results["recording"]
    first_success = next(s for s, ok in zip(conds["optimal"]["seeds"], conds["optimal"]["success"]) if ok)
    assert rec["seed"] == first_success and rec["success_once"] is True
    assert f"seed {first_success} (the first optimal-fixture seed that succeeded)" in printed
    assert "success within" in printed and "(as in the evaluation;" in printed
    assert Path(rec["rrd"]).is_file() and Path(rec["mp4"]).is_file()
    assert f"rerun {rec['rrd']}" in printed
    reader = imageio.get_reader(rec["mp4"])
    try:
        frames = [reader.get_data(0), reader.get_data(rec["steps"])]
        assert reader.count_frames() == rec["steps"] + 1
    finally:
        reader.close()
    for f in frames:
        assert f.shape == (512, 512, 3) and f.dtype == np.uint8
        assert f.std() > 5, "a constant frame: nothing was rendered"
    assert np.abs(frames[1].astype(int) - frames[0].astype(int)).mean() > 0.5, "the scene did not change over the episode"
    # a second run into the same folder refuses instead of overwriting
    assert cli.main(["demo", "--episodes", "1", "--out-dir", str(out_dir), "--no-record"]) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["learned", "--qnet", "/nonexistent/qnet.pt"], "Q-network file '/nonexistent/qnet.pt' does not exist"),
    (["outer", "--leaderboards-dir", "{file}/leaderboards"], "--leaderboards-dir {file}/leaderboards cannot be created: {file} is a file"),
], ids=["learned-missing-qnet", "outer-folder-under-a-file"])
def test_a_bad_value_is_one_line_naming_it(argv, needle, capsys, tmp_path):
    (tmp_path / "f").write_text("")
    argv, needle = [a.replace("{file}", str(tmp_path / "f")) for a in argv], needle.replace("{file}", str(tmp_path / "f"))
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


# --------------------------------------------------------------------------------------------- #
# One task option: --task takes a card name, a card path or an env ID on every subcommand
# --------------------------------------------------------------------------------------------- #
TASK_CONFIGS = {
    "demo": ("fixture_bench.benchmarks.demo", "DemoConfig", ()),
    "bench": ("fixture_bench.benchmarks.throughput", "BenchConfig", ()),
    "record": ("fixture_bench.harness.record", "RecordConfig", ()),
    "evidence": ("fixture_bench.benchmarks.funnel", "EvidenceConfig", ()),
    "robustness": ("fixture_bench.benchmarks.robustness", "RobustnessConfig", ()),
    "train": ("fixture_bench.harness.train", "TrainConfig", ()),
    "evaluate": ("fixture_bench.harness.train", "EvaluateConfig", ()),
    "demos": ("fixture_bench.harness.demos", "DemosConfig", ("--out-dir", "demos_out")),
    "removal": ("fixture_bench.harness.removal", "RemovalConfig", ("--from-run", "run")),
    "outer": ("fixture_bench.outer.driver", "OuterConfig", ()),
    "learned": ("fixture_bench.outer.placement", "LearnedConfig", ("--qnet", "qnet.pt")),
    "baseline": ("fixture_bench.harness.baseline", "BaselineConfig", ()),
}
"""Each subcommand that takes a task: its config's module, class, and the other options it requires."""

TASK_FORMS = {"card-name": "wrench", "env-id": "FixtureWrench-v1", "card-path": "tasks/wrench.toml"}


def test_every_task_subcommand_is_in_the_table():
    assert set(TASK_CONFIGS) == set(cli.TASK_SUBCOMMANDS)


def _task_card(cfg):
    """The card a parsed config names (bench, evidence and robustness keep the resolved env ID as ``env_id``)."""
    from fixture_bench.cards import resolve_task

    return resolve_task(cfg.task if hasattr(cfg, "task") else cfg.env_id)


@pytest.mark.parametrize("form", TASK_FORMS)
@pytest.mark.parametrize("name", TASK_CONFIGS)
def test_task_takes_a_card_name_a_card_path_or_an_env_id(name, form):
    import tyro

    module, cls, extra = TASK_CONFIGS[name]
    config_type = getattr(importlib.import_module(module), cls)
    value = TASK_FORMS[form]
    if form == "card-path":
        value = str(Path(__file__).resolve().parents[1] / value)
    card = _task_card(tyro.cli(config_type, args=["--task", value, *extra]))
    assert (card.name, card.env_id) == ("wrench", "FixtureWrench-v1")
    assert card.protocol == _task_card(tyro.cli(config_type, args=["--task", "wrench", *extra])).protocol


@pytest.mark.parametrize("name", TASK_CONFIGS)
def test_an_unknown_task_is_one_line_listing_the_cards_before_any_work(name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # anything a subcommand wrote by default would land here
    condition = ["none"] if name == "baseline" else []  # baseline's first argument is the condition it runs
    assert cli.main([name, *condition, "--task", "spanner", *TASK_CONFIGS[name][2]]) == 2
    err = capsys.readouterr().err
    assert "'spanner' names no task card; allowed: a card name or env ID, peg_insertion (FixturePegInsertion-v2)" in err
    assert "or the path of a .toml card" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value, error, needle", [
    ("", ValueError, "--task is empty; allowed:"),
    ("tasks/wrench", ValueError, "--task='tasks/wrench' looks like a path but a task card is a .toml file"),
    ("/nonexistent/wrench.toml", ValueError, "task card file '/nonexistent/wrench.toml' does not exist"),
    (3, TypeError, "--task takes a card name, an env ID or a .toml card path (a string), got 3"),
    (None, TypeError, "got None"),
], ids=["empty", "path-without-toml", "missing-file", "int", "none"])
def test_resolve_task_refuses(value, error, needle):
    from fixture_bench.cards import resolve_task

    with pytest.raises(error) as e:
        resolve_task(value)
    assert needle in str(e.value)


@pytest.mark.parametrize("argv", [
    ["demo", "--card", "spanner"],
    ["record", "--card=spanner"],
    ["bench", "--env-id", "spanner"],
    ["evidence", "--env-id", "spanner"],
    ["robustness", "--env_id", "spanner"],
], ids=["demo-card", "record-card-equals", "bench-env-id", "evidence-env-id", "robustness-env_id"])
def test_an_old_task_flag_still_works_with_a_deprecation_note(argv, capsys):
    """The old name reaches --task (the unknown card's error is --task's) after one line saying it is deprecated."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    old = argv[1].partition("=")[0]
    assert f"fixture-bench {argv[0]}: {old} is deprecated and goes in the next release; use --task" in err
    assert "'spanner' names no task card" in err and "Traceback" not in err


def test_renamed_task_flags_leaves_other_arguments_alone(capsys):
    from fixture_bench.cards import renamed_task_flags

    args = ["--episodes", "2", "--card", "wrench", "--learner-args", "--card x", "--env-id=FixtureWrench-v1"]
    assert renamed_task_flags(args, "p") == ["--episodes", "2", "--task", "wrench", "--learner-args", "--card x",
                                                  "--task=FixtureWrench-v1"]
    assert capsys.readouterr().err.count("is deprecated") == 2


# --------------------------------------------------------------------------------------------- #
# cards (tyro) and leaderboard --out-dir
# --------------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("argv", [["list"], ["check", "--bogus"], ["show"], ["frobnicate"]],
                         ids=["list", "check-unknown-flag", "show-without-card", "unknown-action"])
def test_cards_actions_parse(argv, capsys):
    if argv == ["list"]:
        assert cli.main(["cards", *argv]) == 0
        assert "wrench " in capsys.readouterr().out
        return
    with pytest.raises(SystemExit) as ex:
        cli.main(["cards", *argv])
    assert ex.value.code == 2


def _wrench_results(tmp_path: Path) -> Path:
    import shutil

    res = tmp_path / "results"
    shutil.copytree(Path(__file__).resolve().parents[1] / "leaderboards" / "results" / "wrench", res / "wrench")
    return res


def test_leaderboard_creates_a_missing_out_dir_and_says_so(tmp_path, capsys):
    out = tmp_path / "new"
    assert cli.main(["leaderboard", "--results-dir", str(_wrench_results(tmp_path)), "--out-dir", str(out),
                     "--cards", "wrench", "--accept-dirty"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"created {out}\n")
    assert (out / "wrench.json").is_file() and (out / "README.md").is_file()


@pytest.mark.parametrize("case, needle", [
    ("missing-parent", "its parent folder"),
    ("file", "is a file, not a folder"),
    ("no-results-of-the-task", "holds no result of the task(s) peg_insertion"),
], ids=["missing-parent", "file", "no-results-of-the-task"])
def test_leaderboard_out_dir_refused_leaves_nothing(case, needle, tmp_path, capsys):
    res = _wrench_results(tmp_path)
    out = {"missing-parent": tmp_path / "a" / "b", "file": tmp_path / "f", "no-results-of-the-task": tmp_path / "new"}[case]
    if case == "file":
        out.write_text("x")
    assert cli.main(["leaderboard", "--results-dir", str(res), "--out-dir", str(out), "--cards", "peg_insertion"]) == 2
    assert needle in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["results"] + (["f"] if case == "file" else []))
