"""The benchmarks' machinery at tiny budgets: result files (atomic, never overwritten), their schema, the generated
tables, the throughput bench (a few dozen steps) and the robustness run (3 episodes, checks that fire, resume)."""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import statistics
from pathlib import Path

import pytest

from fixture_bench.results import provenance
from fixture_bench.io import atomic_write_json
from fixture_bench.results.store import load_results, validate_result, write_result
from fixture_bench.results.tables import markdown_table, regenerate_leaderboard

NOW = dt.datetime(2025, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc)


# --------------------------------------------------------------------------------------------- #
# Result files
# --------------------------------------------------------------------------------------------- #
def test_atomic_write_refuses_to_overwrite(tmp_path):
    p = tmp_path / "r.json"
    atomic_write_json(p, {"a": 1})
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        atomic_write_json(p, {"a": 2})
    assert json.loads(p.read_text()) == {"a": 1}
    assert sorted(os.listdir(tmp_path)) == ["r.json"]  # no temporary file left behind


def test_atomic_write_overwrite_only_when_asked(tmp_path):
    p = tmp_path / "checkpoint.json"
    atomic_write_json(p, {"done": 1}, overwrite=True)
    atomic_write_json(p, {"done": 2}, overwrite=True)
    assert json.loads(p.read_text()) == {"done": 2}
    assert sorted(os.listdir(tmp_path)) == ["checkpoint.json"]


def test_atomic_write_failure_leaves_nothing(tmp_path):
    p = tmp_path / "bad.json"
    with pytest.raises(ValueError):
        atomic_write_json(p, {"x": float("nan")})  # NaN is not JSON: refused, not written as a half file
    assert os.listdir(tmp_path) == []


def test_write_result_takes_a_new_name_instead_of_overwriting(tmp_path):
    a = write_result(tmp_path, "cpu-2core", {"n": 1}, now=NOW)
    b = write_result(tmp_path, "cpu-2core", {"n": 2}, now=NOW)
    assert a.name == "20250102T030405Z_cpu-2core.json"
    assert b.name == "20250102T030405Z_cpu-2core-2.json"
    assert json.loads(a.read_text()) == {"n": 1} and json.loads(b.read_text()) == {"n": 2}


@pytest.mark.parametrize("bad", ["", "a/b", "../x", "has space"])
def test_write_result_rejects_unsafe_host_kind(tmp_path, bad):
    with pytest.raises(ValueError, match="host_kind"):
        write_result(tmp_path, bad, {}, now=NOW)


def test_describe_machine_names_code_and_hardware():
    m = provenance.describe_machine()
    assert m["cpu_count"] >= 1 and isinstance(m["cpu_model"], str) and m["cpu_model"]
    for dist in ("sapien", "mani-skill", "torch"):
        assert m["versions"][dist], dist
    g = m["git"]
    assert (g["commit"] is None and g["error"]) or (len(g["commit"]) == 40 and isinstance(g["dirty"], bool))
    if m["gpu"] is None:
        assert provenance.host_kind(m) == f"cpu-{m['cpu_affinity']}core"


def test_markdown_table_checks_row_width():
    assert markdown_table(["a", "b"], [[1, 2.34567]]) == "| a | b |\n|---|---|\n| 1 | 2.35 |\n"
    with pytest.raises(ValueError, match="2 columns"):
        markdown_table(["a", "b"], [[1]])


def test_load_results_rejects_malformed_files(tmp_path):
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ValueError, match="x.json: not valid JSON"):
        load_results(tmp_path, "throughput")
    (tmp_path / "x.json").write_text(json.dumps({"schema": "fixture_bench.throughput/1", "kind": "throughput"}))
    with pytest.raises(ValueError, match="missing key"):
        load_results(tmp_path, "throughput")
    with pytest.raises(ValueError, match="unknown result kind"):
        validate_result({}, "speed")


# --------------------------------------------------------------------------------------------- #
# Throughput bench, a few dozen steps
# --------------------------------------------------------------------------------------------- #
_GIT_STATE = provenance.git_state


def _clean_git_state(repo=provenance.SOURCE_ROOT) -> dict:
    # tables refuse a run from a dirty checkout (tests/test_published.py); these tests are about the tables, not the checkout
    return {**_GIT_STATE(repo), "dirty": False, "dirty_files": []}


@pytest.fixture(scope="module")
def bench_result(tmp_path_factory):
    from fixture_bench.benchmarks.throughput import BenchConfig, run

    lb = tmp_path_factory.mktemp("leaderboards")
    # with the opt-in impedance variant, so one tiny run covers every variant a CPU run can have
    cfg = BenchConfig(steps=30, repeats=1, episode_steps=10, warmup_steps=0, leaderboards_dir=lb, impedance=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(provenance, "git_state", _clean_git_state)
        return lb, run(cfg)


def test_a_dirty_run_keeps_its_file_and_leaves_the_table_until_accepted(tmp_path, monkeypatch):
    """From a checkout with uncommitted code the run's file is written, and the table is refused in one sentence
    naming the file (not a traceback after the run); with accept_dirty the table is rebuilt, the row marked."""
    from fixture_bench.benchmarks.throughput import BenchConfig, run

    monkeypatch.setattr(provenance, "git_state", lambda repo=provenance.SOURCE_ROOT: {**_GIT_STATE(repo), "dirty": True,
                                                                      "dirty_files": ["fixture_bench/bench.py"]})
    cfg = dict(steps=10, repeats=1, episode_steps=5, warmup_steps=0, leaderboards_dir=tmp_path)
    with pytest.raises(ValueError, match=r"the run's result .*\.json is written; its table .*throughput\.md was not "
                                         r"regenerated: .*uncommitted code") as e:
        run(BenchConfig(**cfg))
    assert "\n" not in str(e.value)
    (written,) = (tmp_path / "results" / "throughput").glob("*.json")
    assert json.loads(written.read_text())["machine"]["git"]["dirty"] is True
    assert not (tmp_path / "throughput.md").exists()
    run(BenchConfig(**cfg, accept_dirty=True))
    assert "dirty, accepted" in (tmp_path / "throughput.md").read_text()


def test_bench_result_file_schema(bench_result):
    lb, r = bench_result
    files = load_results(lb / "results" / "throughput", "throughput")
    assert [p.name for p, _ in files] == [Path(r["_path"]).name]
    saved = files[0][1]
    assert saved["reference_for_ratio"] == "reference_default" and saved["target_ratio"] == 0.9
    assert set(saved["variants"]) == {"ours", "ours_impedance", "reference_default", "reference_no_reconfig"}
    assert saved["variants"]["reference_no_reconfig"]["kwargs"]["reconfiguration_freq"] == 0
    assert saved["variants"]["ours"]["kwargs"]["fixture"] == "optimal"
    ours, imp = saved["variants"]["ours"], saved["variants"]["ours_impedance"]
    assert (ours["control_mode"], ours["control_mode_supported"], ours["sim_freq_hz"]) == ("pd_ee_delta_pos_held", True, 100)
    # the opt-in is recorded: the peg offers the mode (opt-in); physx_cpu keeps the task's rate (implicit damping)
    assert (imp["control_mode"], imp["control_mode_supported"], imp["sim_freq_hz"]) == ("pd_ee_impedance_pos_held", True, 100)
    assert imp["kwargs"]["allow_unsupported_control_mode"] is True and "sim_config" not in imp["kwargs"]
    assert len(saved["runs"]) == 4 * 2  # 4 variants x (resets, no resets) x 1 repeat
    for run_ in saved["runs"]:
        assert run_["steps"] == 30 and run_["seconds"] > 0 and math.isfinite(run_["steps_per_s"])
        assert run_["reset_count"] == (3 if run_["resets"] else 0)  # one reset per 10 steps, the first included
    m = saved["machine"]
    assert m["versions"]["sapien"] and m["cpu_model"] and "git" in m
    assert saved["wall_time_s"] > 0 and saved["date_utc"].endswith("Z")


def test_bench_ratios_follow_from_the_runs(bench_result):
    _, r = bench_result
    for s in r["summary"]:
        sel = [x for x in r["runs"] if x["resets"] == s["resets"]]
        med = {v: statistics.median([x["steps_per_s"] for x in sel if x["variant"] == v]) for v in s["median_steps_per_s"]}
        assert s["median_steps_per_s"] == pytest.approx(med)
        for ref in ("reference_default", "reference_no_reconfig"):
            assert s["ratios"][ref] == pytest.approx(med["ours"] / med[ref])
        for den in ("ours", "reference_default", "reference_no_reconfig"):
            assert s["impedance_ratios"][den] == pytest.approx(med["ours_impedance"] / med[den])
    with_resets = [s for s in r["summary"] if s["resets"]]
    assert r["meets_target"] == all(s["ratios"]["reference_default"] >= 0.9 for s in with_resets)


def test_throughput_table_is_generated_from_the_results(bench_result):
    lb, r = bench_result
    md = (lb / "throughput.md").read_text()
    first = md.splitlines()[0]
    assert first.startswith("<!-- GENERATED by `fixture-bench tables throughput`")
    name = Path(r["_path"]).name
    rows = [ln for ln in md.splitlines() if name in ln]
    assert len(rows) == 4  # one row with resets, one without, and the impedance table's two
    with_resets = next(s for s in r["summary"] if s["resets"])
    assert f"{with_resets['ratios']['reference_default']:.3g}" in rows[0]
    impedance = md.split("## Impedance control mode (opt-in)")[1]
    assert rows[2] in impedance and rows[3] in impedance and "pd_ee_impedance_pos_held" in rows[2]
    assert f"{with_resets['impedance_ratios']['ours']:.3g}" in rows[2]
    # Regenerating from the same files gives the same table: it is derived data only.
    before = md
    regenerate_leaderboard("throughput", lb / "results" / "throughput", lb / "throughput.md")
    assert (lb / "throughput.md").read_text() == before


def test_the_impedance_variant_is_opt_in():
    from fixture_bench.benchmarks.throughput import BenchConfig, variant_kwargs, variants_for

    assert variants_for(BenchConfig(), 1) == ("ours", "reference_default", "reference_no_reconfig")
    assert variants_for(BenchConfig(impedance=True), 1) == ("ours", "ours_impedance", "reference_default", "reference_no_reconfig")
    gpu = BenchConfig(impedance=True, sim_backend="physx_cuda", num_envs=(256,))
    assert variants_for(gpu, 256) == ("ours", "ours_impedance", "reference_default")
    # physx_cuda's explicit damping needs 1 kHz physics; the wrench's 6-D IK mode maps to the 6-D impedance mode
    assert variant_kwargs(gpu, "ours_impedance")[1]["sim_config"] == {"sim_freq": 1000}
    wrench = variant_kwargs(BenchConfig(env_id="FixtureWrench-v1", episode_steps=50, impedance=True), "ours_impedance")
    assert wrench[1]["control_mode"] == "pd_ee_impedance_pose_held"
    # the wrench's motor noise acts on its IK mode only, and the task refuses another mode with it on
    assert wrench[1]["uncertainty"] == {"motor_noise": 0.0} and "uncertainty" not in variant_kwargs(gpu, "ours_impedance")[1]


def test_the_wrenchs_impedance_variant_builds_and_steps():
    from fixture_bench.benchmarks.throughput import BenchConfig, Runner, action_sequence

    cfg = BenchConfig(env_id="FixtureWrench-v1", episode_steps=50, impedance=True)
    r = Runner(cfg, "ours_impedance", 1)
    try:
        record = r.env.unwrapped.control_mode_record  # the wrench offers the mode opt-in; the record has its config
        assert r.action_dim == 6 and (record["control_mode"], record["control_mode_supported"]) == ("pd_ee_impedance_pose_held", True)
        assert record["controller"]["rotation_action"] is True and record["controller"]["sim_freq_hz"] == 100
        m = r.measure(action_sequence(cfg, 0, 3, 1, "cpu"), resets=False)
        assert m["steps"] == 3 and math.isfinite(m["steps_per_s"])
    finally:
        r.close()


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(impedance=1), TypeError, "impedance must be a bool"),
    (dict(env_id="FixtureShallowInsertion-v1", impedance=True), ValueError, "pd_ee_planar_pitch_gripper"),
], ids=["impedance-not-bool", "impedance-on-a-task-without-an-ik-mode"])
def test_bench_config_rejects_bad_impedance_settings(kwargs, error, message):
    from fixture_bench.benchmarks.throughput import BenchConfig

    with pytest.raises(error, match=message):
        BenchConfig(**kwargs)


def test_bench_config_rejects_bad_values(tmp_path):
    from fixture_bench.benchmarks.throughput import BenchConfig

    with pytest.raises(ValueError, match="physx_cpu runs one env"):
        BenchConfig(num_envs=(1024,))
    with pytest.raises(ValueError, match="steps"):
        BenchConfig(steps=0)
    with pytest.raises(ValueError, match="episode_steps"):
        BenchConfig(steps=50, episode_steps=100)


# --------------------------------------------------------------------------------------------- #
# Robustness run, 3 episodes
# --------------------------------------------------------------------------------------------- #
def test_robustness_three_episodes(tmp_path, monkeypatch):
    from fixture_bench.benchmarks.robustness import RobustnessConfig, conditions, run

    monkeypatch.setattr(provenance, "git_state", _clean_git_state)
    cfg = RobustnessConfig(episodes=3, memory_baseline_episodes=1, checkpoint_every=1, leaderboards_dir=tmp_path)
    r = run(cfg)
    rdir = tmp_path / "results" / "robustness"
    files = load_results(rdir, "robustness")
    assert len(files) == 1 and files[0][1]["episodes_done"] == 3 and files[0][1]["complete"]
    assert not list((rdir / "partial").glob("*.json"))  # the checkpoint is folded into the result
    names = [c["name"] for c in r["conditions"]]
    assert names == [c.name for c in conditions()] and len(names) == 14
    assert sum(c["episodes"] for c in r["per_condition"].values()) == 3
    assert set(r["per_condition"]) == set(names[:3])  # episode i runs condition i mod 14
    assert r["per_condition"]["none"]["steps"] > 0
    for k in ("non_finite", "out_of_workspace", "too_fast", "physics_step_too_fast", "velocity_spike", "hand_too_fast",
              "hand_turns_too_fast", "joint_too_fast", "blocked_success", "exceptions"):
        assert 0 <= r["checks"][k]["count"] <= 3 and r["checks"][k]["steps"] >= r["checks"][k]["count"]
    assert r["checks"]["exceptions"]["count"] == 0, r["violations"]
    seg = r["memory"]["segments"][0]
    assert seg["baseline_episode"] == 1 and seg["end_episode"] == 3 and r["memory"]["growth_fraction"] is not None
    diagnostics = ["velocity_spike", "hand_turns_too_fast", "joint_too_fast"]
    assert r["passed"] == (all(v["count"] == 0 for k, v in r["checks"].items() if k not in diagnostics)
                           and r["memory"]["passed"] is True)
    assert r["diagnostic_checks"] == diagnostics
    # the fastest physics step is at least the mean over its control step
    assert (r["checks"]["physics_step_too_fast"]["max_displacement_speed_m_s"]
            >= r["checks"]["too_fast"]["max_displacement_speed_m_s"] - 1e-9 > 0)
    # the displacement's ratio to the bound (which is at least the hand's bound): no more than speed / hand's bound
    for k in ("too_fast", "physics_step_too_fast"):
        ratio = r["checks"][k]["max_displacement_speed_over_bound"]
        assert 0 < ratio <= r["checks"][k]["max_displacement_speed_m_s"] / cfg.hand_speed_bound_m_s + 1e-9
    assert r["checks"]["too_fast"]["max_displacement_speed_over_bound"] <= r["checks"]["too_fast"]["max_speed_over_bound"]
    md = (tmp_path / "robustness.md").read_text()
    assert md.splitlines()[0].startswith("<!-- GENERATED by `fixture-bench tables robustness`")
    assert files[0][0].name in md


def test_robustness_checks_fire(tmp_path):
    """The checks are not vacuous: a bound no motion satisfies and a workspace the peg is never in are flagged."""
    from fixture_bench.benchmarks.robustness import RobustnessConfig, run

    cfg = RobustnessConfig(episodes=1, memory_baseline_episodes=1, hand_speed_bound_m_s=1e-6, reach_radius_m=1e-3,
                           table_x_range_m=(5.0, 6.0), write=False, leaderboards_dir=tmp_path)
    r = run(cfg)
    for k in ("too_fast", "physics_step_too_fast", "velocity_spike", "hand_too_fast", "out_of_workspace"):
        assert r["checks"][k]["count"] == 1, k  # one episode, counted once
        assert r["checks"][k]["steps"] > 1, k  # but every violating step is counted
    assert [v["check"] for v in r["violations"]].count("out_of_workspace") == 1  # its first step is listed
    assert r["passed"] is False
    v = next(x for x in r["violations"] if x["check"] == "out_of_workspace")
    assert v["episode"] == 0 and v["condition"] == "none" and len(v["position_m"]) == 3
    assert v["reason"] == "beyond the arm's reach and off the table"


def test_workspace_rules():
    import numpy as np

    from fixture_bench.benchmarks.robustness import RobustnessConfig, workspace_violation

    cfg = RobustnessConfig()
    shoulder = np.array([-0.66, 0.0, 0.36])
    assert workspace_violation(cfg, np.array([0.0, 0.0, 0.1]), shoulder) is None  # held over the box
    assert workspace_violation(cfg, np.array([-1.36, 0.37, 0.02]), shoulder) is None  # held behind the table
    assert workspace_violation(cfg, np.array([0.3, 1.15, 0.01]), shoulder) is None  # dropped, rolled far on the table
    assert workspace_violation(cfg, np.array([0.0, 0.0, -0.01]), shoulder) == "below the table's top"
    assert workspace_violation(cfg, np.array([1.0, 0.0, -0.5]), shoulder).startswith("off the table, below its top")
    assert workspace_violation(cfg, np.array([1.2, 0.0, 0.3]), shoulder) == "beyond the arm's reach and off the table"
    assert workspace_violation(cfg, np.array([0.0, 0.0, 2.0]), shoulder) == "above max_height_m"


def test_non_finite_keys_names_the_bad_entries():
    import torch

    from fixture_bench.benchmarks.robustness import non_finite_keys

    obs = torch.tensor([[0.0, float("nan")]])
    info = {"success": torch.tensor([True]), "fixture_mode": "optimal", "d": torch.tensor([float("inf")]), "ok": 1.0}
    assert non_finite_keys(obs, torch.tensor([0.0]), info) == ["obs", "info.d"]
    assert non_finite_keys(torch.zeros(1, 2), torch.zeros(1), {"success": torch.tensor([False])}) == []


def test_robustness_resumes_from_a_checkpoint(tmp_path, monkeypatch):
    import fixture_bench.benchmarks.robustness as rob

    monkeypatch.setattr(provenance, "git_state", _clean_git_state)
    cfg = rob.RobustnessConfig(episodes=3, memory_baseline_episodes=1, checkpoint_every=1, leaderboards_dir=tmp_path)
    real = rob.run_episode

    def interrupted(cfg_, env, cond, episode, tally):
        if episode == 2:
            raise KeyboardInterrupt  # the machine went away
        real(cfg_, env, cond, episode, tally)

    monkeypatch.setattr(rob, "run_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rob.run(cfg)
    partial = list((tmp_path / "results" / "robustness" / "partial").glob("*.json"))
    assert len(partial) == 1
    saved = json.loads(partial[0].read_text())
    assert saved["episodes_done"] == 2 and saved["schema"].endswith("+partial")
    assert not list((tmp_path / "results" / "robustness").glob("*.json"))  # no final result yet

    with pytest.raises(ValueError, match="seed=1"):
        rob.run(rob.RobustnessConfig(episodes=3, seed=1, resume=partial[0], leaderboards_dir=tmp_path))

    monkeypatch.setattr(rob, "run_episode", real)
    seen = []
    monkeypatch.setattr(rob, "run_episode", lambda c, e, cond, ep, t: (seen.append(ep), real(c, e, cond, ep, t)))
    r = rob.run(rob.RobustnessConfig(episodes=3, memory_baseline_episodes=1, checkpoint_every=1, resume=partial[0],
                                     leaderboards_dir=tmp_path))
    assert seen == [2]  # only the episode the first process did not finish
    assert r["episodes_done"] == 3 and r["complete"] and r["run_id"] == saved["run_id"]
    assert sum(c["episodes"] for c in r["per_condition"].values()) == 3
    assert len(r["memory"]["segments"]) == 2
    assert not partial[0].exists()
