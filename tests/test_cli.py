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
    (["outer", "--leaderboards-dir", "/nonexistent"], "leaderboards folder /nonexistent does not exist"),
], ids=["learned-missing-qnet", "outer-missing-folder"])
def test_a_bad_value_is_one_line_naming_it(argv, needle, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
