"""A negative-control task (its card's ``[negative_control]``) is labelled in the leaderboard's README section (heading,
a line under the metric line, a cell on every row), in its ``<task>.json`` and in its funnel table; a card without
the table renders exactly as the generator rendered it before. Rendered from the committed result files of the
shallow insertion (a negative control) and the peg (not one), without figures."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.benchmarks import funnel
from fixture_bench.cards import load_card, load_card_file
from fixture_bench.harness.leaderboard import (NEGATIVE_CONTROL, _groups, render_task, standing_results,
                                               task_leaderboard)
from fixture_bench.results.store import load_task_results

REPO = Path(__file__).resolve().parents[1]
LB = REPO / "leaderboards"
SHALLOW = "shallow_insertion"
LINK = "../docs/tasks/shallow_insertion.md#no-funnel-under-compliant-control-explained"


def _unmarked_card(tmp_path: Path):
    """The shallow card without its [negative_control] table (same name, so it reads the same result files)."""
    text, n = re.subn(r"\n\[negative_control\]\n(?:[^\[\n].*\n?)*", "\n", (REPO / "tasks" / f"{SHALLOW}.toml").read_text())
    assert n == 1, "the shallow card has no [negative_control] table; update this test"
    path = tmp_path / f"{SHALLOW}.toml"
    path.write_text(text)
    card = load_card_file(path)
    assert card.negative_control is None
    return card


def _render(card) -> tuple[str, dict]:
    results = standing_results(card, load_task_results(LB / "results", card.name))
    board = task_leaderboard(card, results)
    return render_task(card, board, _groups(results), f"{card.name}_curves.png"), board


@pytest.fixture(scope="module")
def shallow(tmp_path_factory):
    marked = load_card(SHALLOW)
    assert marked.negative_control is not None
    return {"marked": _render(marked), "plain": _render(_unmarked_card(tmp_path_factory.mktemp("card"))),
            "card": marked}


def _table_rows(md: str) -> list[str]:
    return [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("|---")]


def test_a_negative_control_is_labelled_in_the_markdown(shallow):
    md, _ = shallow["marked"]
    nc = shallow["card"].negative_control
    lines = md.splitlines()
    assert lines[0] == "## shallow_insertion (FixtureShallowInsertion-v1) — negative control"
    # the line right under the metric paragraph gives the reason and links the page, from leaderboards/README.md
    metric = next(i for i, ln in enumerate(lines) if ln.startswith("Metric: "))
    assert lines[metric + 2] == f"Negative control: {nc.reason} ([why]({LINK}))"
    rows = _table_rows(md)
    assert len(rows) > 20  # the main table, the fixture's effect, the learned placement, cross-evaluation, trials, removal
    header_rows = [r for r in rows if r.startswith("| learner |")]
    assert len(header_rows) == 6 and all(r.endswith(f"| {NEGATIVE_CONTROL} |") for r in rows)


def test_a_negative_control_is_labelled_in_the_json(shallow):
    _, board = shallow["marked"]
    assert list(board)[:4] == ["task", "env_id", "negative_control", "entries"]
    assert board["negative_control"] == shallow["card"].negative_control.as_dict()
    assert board["entries"] and all(e["negative_control"] is True for e in board["entries"])
    json.dumps(board)  # the field is plain JSON


def test_the_label_is_all_that_differs(shallow):
    # removing the heading suffix, the line and the last cell of each row from the marked render gives the unmarked one
    (marked, marked_board), (plain, plain_board) = shallow["marked"], shallow["plain"]
    stripped = (marked.replace(" — negative control\n", "\n", 1)
                .replace(shallow["card"].negative_control.markdown_line("leaderboards") + "\n", "", 1))
    stripped = "\n".join(ln.removesuffix(f" {NEGATIVE_CONTROL} |") if ln.startswith("| ") else
                         ln.removesuffix("---|") if ln.startswith("|---") else ln for ln in stripped.splitlines())
    assert stripped + "\n" * marked.endswith("\n") == plain
    assert plain_board == {k: v for k, v in marked_board.items() if k != "negative_control"} | {
        "entries": [{k: v for k, v in e.items() if k != "negative_control"} for e in marked_board["entries"]]}


def test_a_card_without_the_table_renders_as_the_committed_generator_output():
    # the peg card has no [negative_control]: its section and JSON are the committed leaderboard's, byte for byte
    # (test_published rebuilds every file; this one needs no figures)
    md, board = _render(load_card("peg_insertion"))
    readme = (LB / "README.md").read_text(encoding="utf-8")
    assert md.startswith("## peg_insertion (FixturePegInsertion-v2)\n") and md in readme
    assert "negative" not in md.lower()
    assert board == json.loads((LB / "peg_insertion.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("marked", [True, False], ids=["negative-control", "no-table"])
def test_the_funnel_table_carries_the_line_under_its_heading(tmp_path, marked):
    card = str(REPO / "tasks" / f"{SHALLOW}.toml") if marked else str(tmp_path / "card" / f"{SHALLOW}.toml")
    if not marked:
        (tmp_path / "card").mkdir()
        _unmarked_card(tmp_path / "card")
    md = funnel.regenerate(funnel.EvidenceConfig(env_id=card, results_dir=LB / "results" / "funnel_shallow_insertion",
                                                 leaderboard=tmp_path / "f.md", render_only=True,
                                                 accept_dirty=True))  # as the committed table is (an early run's)
    lines = md.splitlines()
    assert lines[1].startswith("# Funnel evidence of shallow_insertion")
    line = load_card(SHALLOW).negative_control.markdown_line("leaderboards").rstrip("\n")
    if marked:  # a table outside the checkout links as if it lay in leaderboards/, where the task's own table does
        assert lines[2:5] == ["", line, ""] and line.endswith(f"([why]({LINK}))")
    else:
        assert line not in md and "Negative control" not in md


def test_a_funnel_table_inside_the_checkout_links_from_its_own_folder():
    from fixture_bench.results.provenance import SOURCE_ROOT

    assert funnel._page_dir(SOURCE_ROOT / "leaderboards" / "funnel_shallow_insertion.md") == "leaderboards"
    assert funnel._page_dir(SOURCE_ROOT / "leaderboards" / "experiments" / "x" / "f.md") == "leaderboards/experiments/x"
    assert funnel._page_dir(Path("/nowhere/else/f.md")) == "leaderboards"
