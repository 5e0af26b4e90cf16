"""A result names the code that ran: the git state noted when its run began, not a commit made while it ran
(``provenance.note_run_start`` / ``run_git``)."""

from __future__ import annotations

import pytest

from fixture_bench.results import provenance

A, B = "a" * 40, "b" * 40


def _states(monkeypatch, *states):
    seq = iter(states)
    monkeypatch.setattr(provenance, "git_state", lambda repo=provenance.SOURCE_ROOT: next(seq))


@pytest.mark.parametrize("start, write, expected", [
    pytest.param({"commit": A, "dirty": False, "dirty_files": []}, {"commit": A, "dirty": False, "dirty_files": []},
                 {"commit": A, "dirty": False}, id="unchanged"),
    pytest.param({"commit": A, "dirty": False, "dirty_files": []}, {"commit": B, "dirty": False, "dirty_files": []},
                 {"commit": A, "dirty": False, "commit_at_write": B}, id="committed-while-running"),
    pytest.param({"commit": A, "dirty": True, "dirty_files": ["x.py"]}, {"commit": B, "dirty": False, "dirty_files": []},
                 {"commit": A, "dirty": True, "commit_at_write": B, "dirty_files_at_start": ["x.py"]},
                 id="began-dirty-committed-later"),
    pytest.param({"commit": A, "dirty": False, "dirty_files": []}, {"commit": A, "dirty": True, "dirty_files": ["y.py"]},
                 {"commit": A, "dirty": True}, id="dirty-at-write"),
])
def test_run_git_is_the_state_at_the_start(monkeypatch, start, write, expected):
    _states(monkeypatch, start)
    provenance.note_run_start()
    assert provenance.run_git(write) == expected


def test_without_a_noted_start_the_write_time_state_and_the_note_is_used_once(monkeypatch):
    write = {"commit": B, "dirty": False, "dirty_files": []}
    monkeypatch.setattr(provenance, "_RUN_START_GIT", None)
    assert provenance.run_git(write) == {"commit": B, "dirty": False}
    _states(monkeypatch, {"commit": A, "dirty": False, "dirty_files": []})
    provenance.note_run_start()
    assert provenance.run_git(write)["commit"] == A
    assert provenance.run_git(write) == {"commit": B, "dirty": False}  # a later result never takes that start


def test_a_result_that_began_dirty_is_refused_by_the_tables(monkeypatch, tmp_path):
    _states(monkeypatch, {"commit": A, "dirty": True, "dirty_files": ["x.py"]})
    provenance.note_run_start()
    prov = {**provenance.run_git({"commit": B, "dirty": False, "dirty_files": []}),
            "machine": {"git": {"commit": B, "dirty": False, "dirty_files": []}}}
    obj = {"provenance": prov}
    assert provenance.result_git(obj) == {"commit": A, "dirty": True, "dirty_files": ["x.py"]}
    with pytest.raises(ValueError, match=r"uncommitted: x\.py"):
        provenance.refuse_dirty([(tmp_path / "r.json", obj)], False, "fixture-bench leaderboard")
