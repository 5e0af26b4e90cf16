"""Bad input that reaches files: names that become paths, results folders, result files, card files, output folders.

Each case asserts the exception type (or the command's exit status and stderr) and that the message names the bad
value; the path cases assert that nothing was written outside the folder the user chose, the leaderboard cases
that every existing table is byte-for-byte as it was. Nothing here starts a simulation: every refusal comes first.
"""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fixture_bench import io as fbio
from fixture_bench.results import store, tables

REPO = Path(__file__).resolve().parents[1]
BOARD = REPO / "leaderboards"
PEG_CARD = REPO / "tasks" / "peg_insertion.toml"
HARNESS_RESULT = BOARD / "results" / "peg_insertion" / "probe__optimal__quick__seed0.json"

pytestmark = pytest.mark.timeout(120)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` with its bytes (what "left untouched" is checked against)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def generated_tables(tmp_path: Path) -> Path:
    """A copy of the repository's generated tables and figures (not the results), to regenerate into."""
    lb = tmp_path / "lb"
    lb.mkdir()
    for p in BOARD.iterdir():
        if p.is_file():
            shutil.copy2(p, lb / p.name)
    return lb


# --------------------------------------------------------------------------------------------- #
# Names that become part of a path
# --------------------------------------------------------------------------------------------- #
BAD_NAMES = [
    pytest.param("../../escape", ValueError, "path separator", id="parent-traversal"),
    pytest.param("a/b", ValueError, "path separator", id="slash"),
    pytest.param("a\\b", ValueError, "path separator", id="backslash"),
    pytest.param("", ValueError, "empty", id="empty"),
    pytest.param(".", ValueError, "'..'", id="dot"),
    pytest.param("..", ValueError, "'..'", id="dot-dot"),
    pytest.param("x..y", ValueError, "'..'", id="holds-dot-dot"),
    pytest.param("a\x00b", ValueError, "NUL", id="nul"),
    pytest.param("a\nb", ValueError, "control", id="newline"),
    pytest.param(5, TypeError, "must be a string", id="int"),
    pytest.param(None, TypeError, "must be a string", id="none"),
]


@pytest.mark.parametrize("value, exc, why", BAD_NAMES)
def test_safe_name_refuses(value, exc, why):
    with pytest.raises(exc, match=re.escape(why)) as e:
        fbio.safe_name(value, "--trajectory-name")
    assert "--trajectory-name" in str(e.value) and repr(value) in str(e.value)


@pytest.mark.parametrize("value", ["probe", "sac+dense__optimal__quick__seed0.json", "FixturePegInsertion-v2", "a.b"],
                         ids=["word", "result-file", "env-id", "one-dot"])
def test_safe_name_keeps_plain_names(value):
    assert fbio.safe_name(value, "name") == value


def test_path_inside_refuses_a_symbolic_link_out_of_the_folder(tmp_path):
    (tmp_path / "chosen").mkdir()
    (tmp_path / "outside").mkdir()
    (tmp_path / "chosen" / "link").symlink_to(tmp_path / "outside")
    with pytest.raises(ValueError, match=r"'link/x\.json' resolves to .*outside/x\.json, outside the chosen folder"):
        fbio.path_inside(tmp_path / "chosen", "link", "x.json", what="task name")
    assert fbio.path_inside(tmp_path / "chosen", "task", "x.json") == tmp_path / "chosen" / "task" / "x.json"


# --------------------------------------------------------------------------------------------- #
# demos: trajectory names, --out-dir, --obs-mode (all refused before gym.make)
# --------------------------------------------------------------------------------------------- #
DEMOS_BAD = [
    pytest.param(dict(trajectory_name="../../escape"), "'../../escape'", id="trajectory-name-escape"),
    pytest.param(dict(trajectory_name=""), "--trajectory-name=''", id="trajectory-name-empty"),
    pytest.param(dict(trajectory_name=".."), "--trajectory-name='..'", id="trajectory-name-dot-dot"),
    pytest.param(dict(trajectory_name="a\x00"), "NUL", id="trajectory-name-nul"),
    pytest.param(dict(obs_mode="bogus"), "--obs-mode 'bogus' is not an observation mode; allowed: state", id="obs-mode-bogus"),
    pytest.param(dict(obs_mode="rgb+bogus"), "'rgb+bogus'", id="obs-mode-bad-texture"),
    pytest.param(dict(out_dir="FILE/demos"), "FILE is a file, not a folder", id="out-dir-under-a-file"),
    pytest.param(dict(out_dir="FILE"), "FILE is a file, not a folder", id="out-dir-is-a-file"),
]


@pytest.mark.parametrize("change, message", DEMOS_BAD)
def test_demos_refuses_before_any_simulation(tmp_path, capsys, change, message):
    from fixture_bench.harness.demos import DemosConfig, main

    chosen = tmp_path / "a" / "b" / "chosen"
    chosen.parent.mkdir(parents=True)
    (tmp_path / "a" / "b" / "FILE").write_text("a regular file\n")
    change = {k: (chosen.parent / v if k == "out_dir" else v) for k, v in change.items()}
    before = snapshot(tmp_path)
    assert main(DemosConfig(**{"out_dir": chosen, "episodes": 1, **change})) == 2
    err = capsys.readouterr().err
    assert err.startswith("fixture-bench demos: ") and message.replace("FILE", str(chosen.parent / "FILE")) in err
    assert snapshot(tmp_path) == before and not chosen.exists()  # nothing written, neither inside nor outside


# --------------------------------------------------------------------------------------------- #
# record and demo: render backend and output folder (validated first, folders created last)
# --------------------------------------------------------------------------------------------- #
RECORD_BAD = [
    pytest.param(["--render-backend", "bogus"], "render_backend 'bogus' is not a SAPIEN render backend; allowed: cpu",
                 id="render-backend-bogus"),
    pytest.param(["--render-backend", "cpu:0"], "render_backend 'cpu:0'", id="render-backend-cpu-index"),
    pytest.param(["--render-backend", "none"], "render_backend 'none'", id="render-backend-none"),
    pytest.param(["--out-dir", "FILE/rec"], "FILE/rec cannot be created: FILE is a file, not a folder",
                 id="out-dir-under-a-file"),
]


@pytest.mark.parametrize("args, message", RECORD_BAD)
def test_record_refuses_and_leaves_no_folder(tmp_path, capsys, args, message):
    from fixture_bench.harness.record import main

    (tmp_path / "FILE").write_text("a regular file\n")
    args = [str(tmp_path / a) if a.startswith("FILE") else a for a in args]
    out = ["--out-dir", str(tmp_path / "rec")] if "--out-dir" not in args else []
    before = snapshot(tmp_path)
    assert main([*args, *out, "--max-steps", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fixture-bench record: ") and message.replace("FILE", str(tmp_path / "FILE")) in err
    assert snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]


def test_record_episode_refuses_a_bad_render_backend_before_making_the_folder(tmp_path):
    from fixture_bench.harness.record import record_episode

    with pytest.raises(ValueError, match=r"render_backend 'vulkan' is not a SAPIEN render backend"):
        record_episode("FixturePegInsertion-v2", "wall_probe", "optimal", 0, tmp_path / "rec", render_backend="vulkan")
    assert not (tmp_path / "rec").exists()


@pytest.mark.parametrize("change, message", [
    pytest.param(dict(out_dir="FILE/demo"), "FILE/demo cannot be created: FILE is a file, not a folder", id="out-dir-under-a-file"),
    pytest.param(dict(render_backend="bogus"), "render_backend 'bogus'", id="render-backend-bogus"),
])
def test_demo_refuses_before_its_episodes(tmp_path, change, message):
    from fixture_bench.benchmarks.demo import DemoConfig, run_demo

    (tmp_path / "FILE").write_text("a regular file\n")
    change = {k: (tmp_path / v if k == "out_dir" else v) for k, v in change.items()}
    with pytest.raises(ValueError, match=re.escape(message.replace("FILE", str(tmp_path / "FILE")))):
        run_demo(DemoConfig(**{"out_dir": tmp_path / "demo", "episodes": 1, **change}))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]


# --------------------------------------------------------------------------------------------- #
# Card files: a binary file, a name that would lead out of the results folder
# --------------------------------------------------------------------------------------------- #
CARD_BAD = [
    pytest.param("binary.toml", b"\x89PNG\r\n\x1a\n\xff\xfe\x00", "not a UTF-8 text file", id="binary-card"),
    pytest.param("latin1.toml", PEG_CARD.read_text().replace("Peg", "P\xe9g").encode("latin-1"), "not a UTF-8 text file",
                 id="latin-1-card"),
    pytest.param("...toml", PEG_CARD.read_bytes(), "its name '..'", id="card-named-dot-dot"),
    pytest.param(".hidden.toml", PEG_CARD.read_bytes(), "its name '.hidden'", id="card-named-hidden"),
    pytest.param("a b.toml", PEG_CARD.read_bytes(), "its name 'a b'", id="card-name-with-space"),
]


@pytest.mark.parametrize("file_name, data, message", CARD_BAD)
def test_card_file_refused_naming_the_file(tmp_path, file_name, data, message):
    from fixture_bench.cards import load_card

    path = tmp_path / file_name
    path.write_bytes(data)
    with pytest.raises(ValueError, match=re.escape(message)) as e:
        load_card(str(path))
    assert f"task card {path}" in str(e.value)


def test_a_card_named_dot_dot_cannot_make_evaluate_write_above_the_results_folder(tmp_path, capsys):
    from fixture_bench.harness.evaluate_cli import main
    from fixture_bench.harness.train import EvaluateConfig

    (tmp_path / "cards").mkdir()
    shutil.copy(PEG_CARD, tmp_path / "cards" / "...toml")
    results = tmp_path / "out" / "results"
    results.mkdir(parents=True)
    before = snapshot(tmp_path)
    assert main(EvaluateConfig(task=str(tmp_path / "cards" / "...toml"), learner="probe", condition="optimal",
                               profile="quick", results_dir=results)) == 2
    assert "its name '..'" in capsys.readouterr().err
    assert snapshot(tmp_path) == before


def test_result_path_refuses_a_task_name_that_leaves_the_folder(tmp_path):
    """The second line of defence: a card built in memory with the name ``..`` (the loader refuses such files)."""
    import tomllib

    from fixture_bench.cards import parse_card
    from fixture_bench.results.store import result_path

    card = parse_card(tomllib.loads(PEG_CARD.read_text()), "..", "<memory>")
    with pytest.raises(ValueError, match=r"task card name='\.\.' cannot name a file or folder"):
        result_path(tmp_path / "results", card, "probe", "optimal", "quick", 0)


@pytest.mark.parametrize("run_name", ["..", "a..b"], ids=["dot-dot", "holds-dot-dot"])
def test_run_name_with_dot_dot_is_refused(run_name):
    from fixture_bench.learners.runlog import RunConfig

    with pytest.raises(ValueError, match=rf"run_name={re.escape(repr(run_name))} must be non-empty .* without '\.\.'"):
        RunConfig(run_name=run_name).check()


# --------------------------------------------------------------------------------------------- #
# Missing or empty results folders: an error, every existing table untouched
# --------------------------------------------------------------------------------------------- #
def test_cli_leaderboard_with_a_typo_in_results_dir_fails_and_leaves_every_table(tmp_path):
    lb = generated_tables(tmp_path)
    before = snapshot(lb)
    p = subprocess.run([sys.executable, "-m", "fixture_bench.cli", "leaderboard", "--results-dir", str(lb / "resultz"),
                        "--out-dir", str(lb)], cwd=REPO, capture_output=True, text=True, timeout=110)
    assert p.returncode == 2, p.stderr
    assert f"results folder {lb / 'resultz'} does not exist" in p.stderr and "Traceback" not in p.stderr
    assert snapshot(lb) == before


def _results_with(tmp_path: Path, files: dict[str, bytes]) -> Path:
    res = tmp_path / "results"
    res.mkdir()
    for rel, data in files.items():
        (res / rel).parent.mkdir(parents=True, exist_ok=True)
        (res / rel).write_bytes(data)
    return res


BAD_RESULT = json.loads(HARNESS_RESULT.read_text())
BAD_RESULT["seed"] = "0"

LEADERBOARD_BAD_FOLDERS = [
    pytest.param(None, "does not exist", id="missing"),
    pytest.param({}, "holds no result files", id="empty"),
    pytest.param({"peg_insertion/notes.txt": b"x"}, "holds no result files", id="no-json"),
    pytest.param({"throughput/20260101T000000Z_cpu-2core.json": b"{}"}, "holds no result of the task(s) peg_insertion",
                 id="only-other-kinds"),
    pytest.param({"peg_insertion/" + HARNESS_RESULT.name: HARNESS_RESULT.read_bytes(),
                  "wrench/probe__optimal__quick__seed0.json": json.dumps(BAD_RESULT).encode()},
                 "seed='0' must be an integer >= 0", id="one-bad-file-among-good"),
]


@pytest.mark.parametrize("files, message", LEADERBOARD_BAD_FOLDERS)
def test_leaderboard_refuses_and_leaves_every_table(tmp_path, capsys, files, message):
    from fixture_bench.harness.leaderboard import LeaderboardConfig, main

    lb = generated_tables(tmp_path)
    res = tmp_path / "results" if files is None else _results_with(tmp_path, files)
    before = snapshot(lb)
    cards = ("peg_insertion", "wrench") if "wrench/" in str(files) else ("peg_insertion",)
    assert main(LeaderboardConfig(results_dir=res, out_dir=lb, cards=cards)) == 2
    err = capsys.readouterr().err
    assert err.startswith("fixture-bench leaderboard: ") and message in err and str(res) in err
    assert snapshot(lb) == before


@pytest.mark.parametrize("kind", ["throughput", "robustness"])
@pytest.mark.parametrize("folder", ["missing", "empty"])
def test_throughput_and_robustness_tables_refuse_a_missing_or_empty_folder(tmp_path, kind, folder):
    lb = generated_tables(tmp_path)
    if folder == "empty":
        (lb / "results" / kind).mkdir(parents=True)
    before = snapshot(lb)
    with pytest.raises(ValueError, match=rf"{kind} results folder {re.escape(str(lb / 'results' / kind))} "
                                         rf"(does not exist|holds no result files)"):
        tables.main(tables.RenderConfig(kind, leaderboards_dir=lb))
    assert snapshot(lb) == before


def test_cli_leaderboard_io_missing_folder_is_one_line(tmp_path):
    lb = generated_tables(tmp_path)
    before = snapshot(lb)
    p = subprocess.run([sys.executable, "-m", "fixture_bench.results.tables", "throughput", "--leaderboards-dir", str(lb)],
                       cwd=REPO, capture_output=True, text=True, timeout=110)
    assert p.returncode == 2 and "throughput results folder" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert snapshot(lb) == before


@pytest.mark.parametrize("folder", ["missing", "empty"])
def test_bandits_render_only_refuses_a_missing_or_empty_folder(tmp_path, folder):
    from fixture_bench.benchmarks.bandit_regret import BanditBenchConfig, main

    lb = generated_tables(tmp_path)
    if folder == "empty":
        (lb / "results" / "bandits").mkdir(parents=True)
    before = snapshot(lb)
    with pytest.raises(ValueError, match=r"bandits results folder .*(does not exist|holds no result files)"):
        main(BanditBenchConfig(leaderboards_dir=lb, render_only=True))
    assert snapshot(lb) == before


@pytest.mark.parametrize("folder", ["missing", "empty"])
def test_funnel_evidence_render_only_refuses_a_missing_or_empty_folder(tmp_path, capsys, folder):
    from fixture_bench.benchmarks.funnel import EvidenceConfig, main

    lb = generated_tables(tmp_path)
    res = tmp_path / "funnel"
    if folder == "empty":
        res.mkdir()
    before = snapshot(lb)
    assert main(EvidenceConfig(results_dir=res, leaderboard=lb / "funnel.md", render_only=True)) == 2
    assert f"funnel results folder {res}" in capsys.readouterr().err
    assert snapshot(lb) == before


# --------------------------------------------------------------------------------------------- #
# Result files: validated by type and range when loaded, naming the file, the field and the value
# --------------------------------------------------------------------------------------------- #
def _set(obj: dict, field: str, value) -> dict:
    obj = copy.deepcopy(obj)
    *parents, last = field.split(".")
    cur = obj
    for part in parents:
        cur = cur[int(part)] if isinstance(cur, list) else cur[part]
    if isinstance(cur, list):
        cur[int(last)] = value
    else:
        cur[last] = value
    return obj


HARNESS_BAD = [
    pytest.param("seed", "0", "seed='0' must be an integer >= 0", id="seed-string"),
    pytest.param("seed", -1, "seed=-1 must be an integer >= 0", id="seed-negative"),
    pytest.param("seed", True, "seed=True must be an integer", id="seed-bool"),
    pytest.param("env_steps", -5, "env_steps=-5 must be an integer >= 0", id="env-steps-negative"),
    pytest.param("env_steps", 1.5, "env_steps=1.5 must be an integer", id="env-steps-float"),
    pytest.param("finished", "yes", "finished='yes' must be true/false", id="finished-string"),
    pytest.param("wall_time_s", -1.0, "wall_time_s=-1.0 must be a finite number >= 0.0", id="wall-time-negative"),
    pytest.param("wall_time_s", float("nan"), "wall_time_s=nan must be a finite number", id="wall-time-nan"),
    pytest.param("metric", "bogus", "metric='bogus' is not a harness metric", id="metric-unknown"),
    pytest.param("learner", 5, "learner=5 must be a string", id="learner-int"),
    pytest.param("curve", [], "empty curve", id="curve-empty"),
    pytest.param("curve", "x", "curve='x' must be a list", id="curve-string"),
    pytest.param("curve.0.success_once", 1.5, "curve[0].success_once=1.5 must be a finite number in [0.0, 1.0]",
                 id="curve-rate-above-one"),
    pytest.param("curve.0.success_once", "0.5", "curve[0].success_once='0.5' must be a finite number in [0.0, 1.0]",
                 id="curve-rate-string"),
    pytest.param("curve.0.step", -1, "curve[0].step=-1 must be an integer >= 0", id="curve-step-negative"),
    pytest.param("curve.0.episodes", 0, "curve[0].episodes=0 must be an integer >= 1", id="curve-episodes-zero"),
    pytest.param("cross_evaluation", "x", "cross_evaluation='x' must be an object", id="cross-evaluation-string"),
    pytest.param("final.success_at_end", 2, "final.success_at_end=2 must be a finite number in [0.0, 1.0]",
                 id="final-rate-two"),
    pytest.param("provenance", None, "provenance=None must be an object", id="provenance-null"),
]


@pytest.mark.parametrize("field, value, message", HARNESS_BAD)
def test_harness_result_fields_are_checked_on_load(tmp_path, field, value, message):
    from fixture_bench.results.store import load_task_results

    obj = _set(json.loads(HARNESS_RESULT.read_text()), field, value)
    res = _results_with(tmp_path, {f"peg_insertion/{HARNESS_RESULT.name}": json.dumps(obj).encode()})
    with pytest.raises(ValueError, match=re.escape(message)) as e:
        load_task_results(res, "peg_insertion")
    assert str(res / "peg_insertion" / HARNESS_RESULT.name) in str(e.value)


@pytest.mark.parametrize("data, message", [
    pytest.param(b"\x89PNG\r\n\x1a\n\xff", "not a UTF-8 text file", id="binary"),
    pytest.param(HARNESS_RESULT.read_bytes()[:200], "not valid JSON", id="truncated"),
    pytest.param(b"[1, 2]", "a result must be a JSON object, got list", id="not-an-object"),
])
def test_unreadable_harness_result_names_the_file(tmp_path, data, message):
    from fixture_bench.results.store import load_task_results

    res = _results_with(tmp_path, {f"peg_insertion/{HARNESS_RESULT.name}": data})
    with pytest.raises(ValueError, match=re.escape(message)) as e:
        load_task_results(res, "peg_insertion")
    assert str(res / "peg_insertion" / HARNESS_RESULT.name) in str(e.value)


def _newest(kind: str) -> Path:
    return sorted((BOARD / "results" / kind).glob("*.json"))[-1]


OTHER_KINDS_BAD = [
    pytest.param("throughput", "summary.0.num_envs", 0, "summary[0].num_envs=0 must be an integer >= 1", id="throughput-num-envs-zero"),
    pytest.param("throughput", "summary.0.ratios.reference_default", -1.0,
                 "summary[0].ratios.reference_default=-1.0 must be a finite number >= 0.0", id="throughput-ratio-negative"),
    pytest.param("throughput", "wall_time_s", "fast", "wall_time_s='fast' must be a finite number", id="throughput-wall-time-string"),
    pytest.param("throughput", "summary.0.resets", 1, "summary[0].resets=1 must be true/false", id="throughput-resets-int"),
    pytest.param("robustness", "episodes_done", -1, "episodes_done=-1 must be an integer >= 0", id="robustness-episodes-negative"),
    pytest.param("robustness", "checks.non_finite.count", "0", "checks.non_finite.count='0' must be an integer",
                 id="robustness-count-string"),
    pytest.param("robustness", "passed", "yes", "passed='yes' must be true/false", id="robustness-passed-string"),
    pytest.param("robustness", "memory.growth_fraction", "1%", "memory.growth_fraction='1%' must be a finite number",
                 id="robustness-growth-string"),
    pytest.param("bandits", "config.seeds", 0, "config.seeds=0 must be an integer >= 1", id="bandits-seeds-zero"),
    pytest.param("bandits", "final_regret.peg_wall.uniform.0", -3.0,
                 "final_regret.peg_wall.uniform[0]=-3.0 must be a finite number >= 0.0", id="bandits-regret-negative"),
    pytest.param("funnel", "conditions.0.success_rate", 1.5, "conditions[0].success_rate=1.5 must be a finite number in [0.0, 1.0]",
                 id="funnel-rate-above-one"),
    pytest.param("funnel", "conditions.0.successes", 41, "conditions[0].successes=41 must be an integer >= 0 and <= 40",
                 id="funnel-successes-above-episodes"),
    pytest.param("funnel", "summary.probe_optimal", "0.8", "summary.probe_optimal='0.8' must be a finite number in [0.0, 1.0] or null",
                 id="funnel-summary-string"),
    pytest.param("funnel", "config.first_seed", -1, "config.first_seed=-1 must be an integer >= 0", id="funnel-seed-negative"),
]


@pytest.mark.parametrize("kind, field, value, message", OTHER_KINDS_BAD)
def test_generator_result_fields_are_checked_on_load(tmp_path, kind, field, value, message):
    from fixture_bench.benchmarks.bandit_regret import load_bandit_results
    from fixture_bench.benchmarks.funnel import load_funnel_results

    src = _newest(kind)
    path = tmp_path / src.name
    path.write_text(json.dumps(_set(json.loads(src.read_text()), field, value)))
    load = {"bandits": load_bandit_results, "funnel": load_funnel_results}.get(kind, lambda d: store.load_results(d, kind))
    with pytest.raises(ValueError, match=re.escape(message)) as e:
        load(tmp_path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("kind", ["throughput", "robustness", "bandits", "funnel"])
def test_committed_results_of_every_kind_pass_the_checks(kind):
    from fixture_bench.benchmarks.bandit_regret import load_bandit_results
    from fixture_bench.benchmarks.funnel import load_funnel_results

    folder = BOARD / "results" / kind
    load = {"bandits": load_bandit_results, "funnel": load_funnel_results}.get(kind, lambda d: store.load_results(d, kind))
    assert len(load(folder)) == len(list(folder.glob("*.json"))) >= 1


def test_committed_harness_results_pass_the_checks():
    from fixture_bench.cards import list_cards
    from fixture_bench.results.store import load_task_results

    for card in list_cards():
        assert len(load_task_results(BOARD / "results", card.name)) == len(list((BOARD / "results" / card.name).glob("*.json")))


@pytest.mark.parametrize("path, message", [
    pytest.param("FILE", "FILE is a file, not a folder", id="is-a-file"),
    pytest.param("FILE/x/y", "FILE/x/y cannot be created: FILE is a file, not a folder", id="under-a-file"),
])
def test_check_out_dir_names_the_file_in_the_way(tmp_path, path, message):
    (tmp_path / "FILE").write_text("x")
    with pytest.raises(ValueError, match=re.escape(message.replace("FILE", str(tmp_path / "FILE")))):
        fbio.check_out_dir(tmp_path / path)
    assert fbio.check_out_dir(tmp_path / "new" / "folder") == tmp_path / "new" / "folder"
    assert not (tmp_path / "new").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="run as root (as CI is), permission bits do not stop writes, so no read-only folder can be made to test against")
def test_check_out_dir_refuses_a_read_only_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(ValueError, match=re.escape(f"{ro / 'out'} cannot be created: {ro} is not writable")):
            fbio.check_out_dir(ro / "out")
    finally:
        ro.chmod(0o700)


def test_outer_task_given_as_a_path_cannot_lead_its_default_run_folder_out(tmp_path):
    from fixture_bench.outer.driver import OuterConfig, main

    lb = tmp_path / "chosen" / "leaderboards"
    lb.mkdir(parents=True)
    with pytest.raises(ValueError, match=r"--task in the run folder's name .*'\d{8}T\d{6}Z_\.\./\.\./\.\./\.\./x\.toml_probe' "
                                         r"cannot name a file or folder"):
        main(OuterConfig(task="../../../../x.toml", leaderboards_dir=lb))
    assert snapshot(tmp_path) == {} and not any(lb.iterdir())
