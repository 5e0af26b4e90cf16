"""What is published is rebuilt from the committed result files: every generated file under ``leaderboards/``
(the leaderboard README, ``<task>.json`` and figures, the funnel, bandit, throughput and robustness tables) is
regenerated into a temporary folder and compared byte for byte with the committed one (the funnel tables live in
``leaderboards/funnel*.md`` only: no generator writes README.md). A table whose committed header says
``--accept-dirty`` is rebuilt with it; any other dirty result must make its generator refuse."""

from __future__ import annotations

import difflib
import json
import shutil
from pathlib import Path

import pytest

from fixture_bench.benchmarks import funnel as evidence
from fixture_bench.results import provenance, tables
from fixture_bench.benchmarks import bandit_regret as bench
from fixture_bench.cards import load_card
from fixture_bench.harness import leaderboard
from fixture_bench.scripted import funnel_plan, funnel_plans

LB = Path(__file__).resolve().parents[1] / "leaderboards"
GENERATED_SUFFIXES = (".md", ".json", ".png")


def _accepts_dirty(committed: Path) -> bool:
    """Whether the committed table was generated with ``--accept-dirty`` (its first line names the command)."""
    return "--accept-dirty" in committed.read_text(encoding="utf-8").splitlines()[0]


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory) -> dict[str, Path]:
    """Every generated top-level file of leaderboards/, rebuilt by the project's generators into a temporary folder:
    name -> rebuilt path."""
    out = tmp_path_factory.mktemp("rebuilt")
    files: dict[str, Path] = {}
    for p in leaderboard.regenerate(LB / "results", out, accept_dirty=_accepts_dirty(LB / "README.md")):
        files[p.name] = p
    for env_id, plan in funnel_plans().items():
        md = out / plan.table
        evidence.regenerate(evidence.EvidenceConfig(env_id=env_id, leaderboards_dir=LB, leaderboard=md, render_only=True,
                                                    accept_dirty=_accepts_dirty(LB / plan.table)))
        files[md.name] = md
    # the bandit renderer reads results/bandits/ below the folder it writes to
    bandits = out / "bandits"
    shutil.copytree(LB / "results" / bench.KIND, bandits / "results" / bench.KIND)
    for p in bench.render(bandits, accept_dirty=_accepts_dirty(LB / "bandits.md")):
        files[p.name] = p
    for kind in tables.RENDERERS:
        files[f"{kind}.md"] = tables.regenerate_leaderboard(kind, LB / "results" / kind, out / f"{kind}.md",
                                                         accept_dirty=_accepts_dirty(LB / f"{kind}.md"))
    return files


def _committed_generated() -> list[str]:
    return sorted(p.name for p in LB.iterdir() if p.is_file() and p.suffix in GENERATED_SUFFIXES)


def test_every_committed_file_has_a_generator(rebuilt):
    # a committed table no generator makes would be a hand-edited number; one not committed, a stale folder
    assert sorted(rebuilt) == _committed_generated()


@pytest.mark.parametrize("name", _committed_generated())
def test_rebuilt_file_equals_committed(rebuilt, name):
    # Byte for byte, PNGs too: matplotlib's Agg backend writes the same bytes for the same figure and version
    # (no timestamp in its PNG metadata), so a differing figure means differing data or library.
    committed, new = (LB / name).read_bytes(), rebuilt[name].read_bytes()
    if committed != new and name.endswith((".md", ".json")):
        diff = "".join(difflib.unified_diff(committed.decode().splitlines(True), new.decode().splitlines(True),
                                            f"committed {name}", f"rebuilt {name}", n=1))
        pytest.fail(f"leaderboards/{name} differs from its rebuild (regenerate it with the command in its header):\n"
                    + diff[:4000])
    assert committed == new, f"leaderboards/{name} differs from its rebuild"


def test_leaderboard_readme_sections_follow_the_cards_sorted_by_name():
    from fixture_bench.cards import list_cards

    text = (LB / "README.md").read_text(encoding="utf-8")
    sections = [line.split(" ", 2)[1] for line in text.splitlines() if line.startswith("## ")]
    assert sections == [c.name for c in list_cards()]


# --------------------------------------------------------------------------------------------- #
# The dirty rule
# --------------------------------------------------------------------------------------------- #
def _harness_result(dirty) -> dict:
    return {"provenance": {"commit": "a" * 40, "dirty": dirty, "machine": {"git": {"dirty_files": ["x.py"] if dirty else []}}}}


def _bench_result(dirty) -> dict:
    return {"machine": {"git": {"commit": "b" * 40, "dirty": dirty, "dirty_files": ["y.py"] if dirty else []}}}


@pytest.mark.parametrize("result, label", [
    (_harness_result(False), "a" * 8),
    (_harness_result(True), "a" * 8 + " (dirty, accepted)"),
    (_bench_result(False), "b" * 8),
    (_bench_result(True), "b" * 8 + " (dirty, accepted)"),
    ({"machine": {"git": {"commit": None, "dirty": None}}}, "unknown"),
    ({}, "unknown"),
], ids=["harness-clean", "harness-dirty", "bench-clean", "bench-dirty", "no-commit", "no-git-recorded"])
def test_commit_label(result, label):
    assert provenance.commit_label(provenance.result_git(result)) == label


@pytest.mark.parametrize("results, accept, error, match", [
    ([(Path("d.json"), _harness_result(True))], False, ValueError, r"d\.json \(uncommitted: x\.py\).*--accept-dirty"),
    ([(Path("c.json"), _bench_result(False)), (Path("e.json"), _bench_result(True))], False, ValueError,
     r"1 result file\(s\).*e\.json \(uncommitted: y\.py\)"),
    ([(Path("d.json"), _harness_result(True))], 1, TypeError, r"accept_dirty must be a bool, got 1"),
    ([], "yes", TypeError, r"accept_dirty must be a bool, got 'yes'"),
], ids=["harness-dirty-refused", "bench-dirty-among-clean-refused", "accept-int", "accept-str"])
def test_refuse_dirty_bad_input(results, accept, error, match):
    with pytest.raises(error, match=match):
        provenance.refuse_dirty(results, accept, "cmd")


@pytest.mark.parametrize("accept", [False, True], ids=["refuse", "accept"])
def test_refuse_dirty_passes_clean_results_and_accepted_dirty_ones(accept):
    results = [(Path("c.json"), _bench_result(False))] + ([(Path("d.json"), _harness_result(True))] if accept else [])
    assert provenance.refuse_dirty(results, accept, "cmd") == results


def _dirty_copy(src: Path, dst: Path) -> Path:
    obj = json.loads(src.read_text())
    git = provenance.result_git(obj)
    if "provenance" in obj:
        obj["provenance"]["dirty"] = True
        obj["provenance"].setdefault("machine", {}).setdefault("git", {})["dirty_files"] = ["changed.py"]
    else:
        obj["machine"]["git"] = {**git, "dirty": True, "dirty_files": ["changed.py"]}
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(json.dumps(obj))
    return dst


def test_leaderboard_refuses_a_dirty_result_before_writing(tmp_path):
    src = sorted((LB / "results" / "wrench").glob("*.json"))[0]
    _dirty_copy(src, tmp_path / "results" / "wrench" / src.name)
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(ValueError, match=rf"{src.name} \(uncommitted: changed\.py\).*--accept-dirty"):
        leaderboard.regenerate(tmp_path / "results", out, (load_card("wrench"),))
    assert list(out.iterdir()) == []


def test_leaderboard_marks_an_accepted_dirty_row(tmp_path):
    src = sorted((LB / "results" / "wrench").glob("probe__*.json"))[0]
    _dirty_copy(src, tmp_path / "results" / "wrench" / src.name)
    leaderboard.regenerate(tmp_path / "results", tmp_path, (load_card("wrench"),), accept_dirty=True)
    board = json.loads((tmp_path / "wrench.json").read_text())
    assert [e["commit"].endswith(" (dirty, accepted)") for e in board["entries"]] == [True]
    text = (tmp_path / "README.md").read_text()
    assert "fixture-bench leaderboard --accept-dirty" in text.splitlines()[0]
    assert "(dirty, accepted)" in text


@pytest.mark.parametrize("kind", ["funnel", "bandits", "throughput"], ids=["funnel", "bandits", "throughput"])
def test_table_generators_refuse_a_dirty_result(tmp_path, kind):
    if kind == "funnel":
        src = sorted((LB / "results" / funnel_plan("FixtureWrench-v1").results_subdir).glob("*.json"))[-1]
        d = _dirty_copy(src, tmp_path / "funnel" / src.name).parent
        cfg = evidence.EvidenceConfig(env_id="FixtureWrench-v1", results_dir=d, leaderboard=tmp_path / "f.md",
                                      render_only=True)
        call = lambda: evidence.regenerate(cfg)  # noqa: E731
    elif kind == "bandits":
        src = sorted((LB / "results" / bench.KIND).glob("*.json"))[-1]
        _dirty_copy(src, tmp_path / "results" / bench.KIND / src.name)
        call = lambda: bench.render(tmp_path)  # noqa: E731
    else:
        src = sorted((LB / "results" / kind).glob("*.json"))[-1]
        d = _dirty_copy(src, tmp_path / kind / src.name).parent
        call = lambda: tables.regenerate_leaderboard(kind, d, tmp_path / "t.md")  # noqa: E731
    with pytest.raises(ValueError, match=rf"{src.name} \(uncommitted: changed\.py\).*--accept-dirty"):
        call()
    assert not any(p.suffix in (".md", ".png") for p in tmp_path.iterdir())


def test_a_dirty_bandit_run_is_saved_and_its_table_refused(tmp_path, monkeypatch):
    real = provenance.git_state
    monkeypatch.setattr(provenance, "git_state", lambda repo=provenance.SOURCE_ROOT: {**real(repo), "dirty": True, "dirty_files": ["x.py"]})
    cfg = bench.BanditBenchConfig(seeds=1, horizon=5, landscapes=("peg_wall",), algos=("uniform",), leaderboards_dir=tmp_path)
    with pytest.raises(ValueError, match=r"wrote .*\.json, but did not regenerate the table: 1 result file\(s\).*x\.py"):
        bench.run(cfg, "test")
    assert len(list((tmp_path / "results" / bench.KIND).glob("*.json"))) == 1
    assert not (tmp_path / "bandits.md").exists()
    bench.render(tmp_path, accept_dirty=True)
    assert "(dirty, accepted)" in (tmp_path / "bandits.md").read_text()
