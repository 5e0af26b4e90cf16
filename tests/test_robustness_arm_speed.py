"""The robustness run's arm-speed diagnostics: the TCP's rotation (``hand_turns_too_fast``) and the arm joints' speeds
(``joint_too_fast``) per physics step from poses, against libfranka's limits; their bounds' checks; a checkpoint and
a result from before them still resume and render."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

import fixture_bench.benchmarks.robustness as rob
from fixture_bench.benchmarks.robustness import RobustnessConfig, rotation_angles_rad
from fixture_bench.results import provenance
from fixture_bench.results.store import load_results
from fixture_bench.results.tables import regenerate_leaderboard

_GIT_STATE = provenance.git_state
ARM_COLUMN = "arm over a real Panda's limits: TCP turn / joint, episodes, max rad/s"
TINY = dict(episodes=2, max_episode_steps=10, memory_baseline_episodes=1)


def _clean_git_state(repo=provenance.SOURCE_ROOT) -> dict:
    # the tables refuse a dirty checkout's results; these tests are about the tables, not the checkout
    return {**_GIT_STATE(repo), "dirty": False, "dirty_files": []}


def _quat(angle: float, axis) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _mul(a, b):
    w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


@pytest.mark.parametrize("path, angles", [
    ([_quat(0.0, [0, 0, 1]), _quat(0.1, [0, 0, 1]), _quat(0.3, [0, 0, 1])], [0.1, 0.2]),
    ([_quat(0.4, [1, 2, 3]), _quat(3.0, [1, 2, 3])], [2.6]),
    # 2.5 rad about x, then 2.5 rad more: 5.0 rad is 2*pi - 5.0 the other way
    ([_quat(0.0, [1, 0, 0]), _quat(2.5, [1, 0, 0]), _quat(5.0, [1, 0, 0])], [2.5, 2.5]),
    ([_quat(0.7, [0, 1, 0]), -_quat(0.7, [0, 1, 0])], [0.0]),  # q and -q: one orientation
    ([_quat(1.2, [1, 0, 0]), _mul(_quat(1.2, [1, 0, 0]), _quat(1e-6, [0, 1, 1]))], [1e-6]),  # tiny, about another axis
    ([_quat(0.3, [0, 0, 1]), _mul(_quat(0.8, [1, -1, 0]), _quat(0.3, [0, 0, 1]))], [0.8]),  # a turn applied in world
], ids=["about-z", "about-an-oblique-axis", "past-pi", "sign-flip", "tiny-turn", "world-frame-turn"])
def test_rotation_angles_rad_of_known_rotations(path, angles):
    assert rotation_angles_rad(np.stack(path)) == pytest.approx(angles, abs=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    (dict(hand_rotation_bound_rad_s=0.0), r"hand_rotation_bound_rad_s must be a positive number, got 0.0"),
    (dict(hand_rotation_bound_rad_s=-2.5), r"hand_rotation_bound_rad_s must be a positive number, got -2.5"),
    (dict(hand_rotation_bound_rad_s=float("nan")), r"hand_rotation_bound_rad_s must be a positive number, got nan"),
    (dict(hand_rotation_bound_rad_s=float("inf")), r"hand_rotation_bound_rad_s must be a positive number, got inf"),
    (dict(hand_rotation_bound_rad_s="2.5"), r"hand_rotation_bound_rad_s must be a positive number, got '2.5'"),
    (dict(joint_speed_bounds_rad_s=(2.175,) * 6), r"must be 7 positive finite numbers.*got \(2.175, 2.175"),
    (dict(joint_speed_bounds_rad_s=(2.61,) * 8), r"must be 7 positive finite numbers.*got \(2.61"),
    (dict(joint_speed_bounds_rad_s=2.5), r"must be 7 positive finite numbers.*got 2.5"),
    (dict(joint_speed_bounds_rad_s=(2.175, 2.175, 2.175, 0.0, 2.61, 2.61, 2.61)), r"got 0.0 in \[2.175"),
    (dict(joint_speed_bounds_rad_s=(2.175, 2.175, 2.175, 2.175, -2.61, 2.61, 2.61)), r"got -2.61 in"),
    (dict(joint_speed_bounds_rad_s=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, float("nan"))), r"got nan in"),
    (dict(joint_speed_bounds_rad_s=(True, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)), r"got True in"),
    (dict(joint_speed_bounds_rad_s=("2.175", 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)), r"got '2.175' in"),
], ids=["rotation-zero", "rotation-negative", "rotation-nan", "rotation-inf", "rotation-string", "joints-six",
        "joints-eight", "joints-scalar", "joint-zero", "joint-negative", "joint-nan", "joint-bool", "joint-string"])
def test_the_arm_speed_bounds_refuse_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RobustnessConfig(write=False, **kwargs)


def test_the_defaults_are_libfrankas_limits():
    cfg = RobustnessConfig(write=False)
    assert cfg.hand_rotation_bound_rad_s == 2.5  # kMaxRotationalVelocity before its margin
    assert cfg.joint_speed_bounds_rad_s == (2.175,) * 4 + (2.61,) * 3  # kMaxJointVelocity before its margins


@pytest.fixture(scope="module")
def tiny_runs():
    """Two episodes of the peg (10 steps each) under the default bounds and under bounds no motion satisfies."""
    default = rob.run(RobustnessConfig(write=False, **TINY))
    tight = rob.run(RobustnessConfig(write=False, hand_rotation_bound_rad_s=1e-6, joint_speed_bounds_rad_s=(1e-6,) * 7,
                                     **TINY))
    return default, tight


def test_the_arm_speed_diagnostics_fire_and_record_their_maxima(tiny_runs):
    default, tight = tiny_runs
    assert tight["diagnostic_checks"] == ["velocity_spike", "hand_turns_too_fast", "joint_too_fast"]
    ht, jt = tight["checks"]["hand_turns_too_fast"], tight["checks"]["joint_too_fast"]
    for c in (ht, jt):
        assert c["count"] == 2 and c["steps"] > 2 and c["physics_steps"] >= c["steps"]  # steps: control steps
        assert c["checked_from_episode"] == 0
    assert jt["episodes_per_joint"] == [2] * 7  # every joint moves at some point
    per_cond = tight["per_condition"].values()
    assert ht["max_tcp_angular_speed_rad_s"] == max(c["max_tcp_angular_speed_rad_s"] for c in per_cond) > 0
    assert jt["max_joint_speed_rad_s"] == np.max([c["max_joint_speed_rad_s"] for c in per_cond], axis=0).tolist()
    turns = [v for v in tight["violations"] if v["check"] == "hand_turns_too_fast"]
    joints = [v for v in tight["violations"] if v["check"] == "joint_too_fast"]
    assert [v["episode"] for v in turns] == [0, 1] and [v["episode"] for v in joints] == [0, 1]  # the first of each
    for v in turns:
        assert v["angular_speed_rad_s"] > v["bound_rad_s"] == 1e-6 and 0 <= v["physics_step"] < 10
        assert v["angular_speed_rad_s"] <= ht["max_tcp_angular_speed_rad_s"] + 1e-4
    for v in joints:
        assert 1 <= v["joint"] <= 7 and v["speed_rad_s"] > v["bound_rad_s"] and v["joint"] in v["joints_over"]
        assert v["speed_rad_s"] <= jt["max_joint_speed_rad_s"][v["joint"] - 1] + 1e-4
    # the bounds only judge: the measured maxima and every other check are as under the default bounds
    assert default["checks"]["hand_turns_too_fast"]["max_tcp_angular_speed_rad_s"] == ht["max_tcp_angular_speed_rad_s"]
    assert default["checks"]["joint_too_fast"]["max_joint_speed_rad_s"] == jt["max_joint_speed_rad_s"]
    others = [k for k in rob.CHECKS if k not in rob.ARM_SPEED_CHECKS]
    assert {k: default["checks"][k] for k in others} == {k: tight["checks"][k] for k in others}
    assert default["passed"] == tight["passed"]  # diagnostics: no failure
    # the peg's random IK actions stay within a real Panda's limits in these 20 steps (measured: below 1 rad/s)
    assert default["checks"]["hand_turns_too_fast"]["count"] == default["checks"]["joint_too_fast"]["count"] == 0


def _cells(md: str, name: str) -> dict:
    lines = md.splitlines()
    header = [c.strip() for c in next(ln for ln in lines if ln.startswith("| date")).split("|")]
    return dict(zip(header, [c.strip() for c in next(ln for ln in lines if name in ln).split("|")]))


def test_the_table_renders_files_from_before_and_after_the_diagnostics(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "git_state", _clean_git_state)
    new = rob.run(RobustnessConfig(leaderboards_dir=tmp_path, hand_rotation_bound_rad_s=1e-6, **TINY))
    old_file = Path(__file__).resolve().parents[1] / "leaderboards/results/robustness/20261224T220642Z_cpu-2core.json"
    assert "hand_turns_too_fast" not in json.loads(old_file.read_text())["checks"]  # a file from before them
    shutil.copy(old_file, tmp_path / "results" / "robustness" / old_file.name)
    assert len(load_results(tmp_path / "results" / "robustness", "robustness")) == 2
    md = regenerate_leaderboard("robustness", tmp_path / "results" / "robustness", tmp_path / "robustness.md").read_text()
    assert _cells(md, old_file.name)[ARM_COLUMN] == "–"
    jt = new["checks"]["joint_too_fast"]
    j = int(np.argmax(jt["max_joint_speed_rad_s"]))
    turn = new["checks"]["hand_turns_too_fast"]["max_tcp_angular_speed_rad_s"]
    assert _cells(md, Path(new["_path"]).name)[ARM_COLUMN] == (
        f"turn 2 (diagnostic), max {turn:.3g}; joint 0 (diagnostic), max {jt['max_joint_speed_rad_s'][j]:.3g} "
        f"(joint {j + 1})")


def test_a_checkpoint_from_before_the_diagnostics_resumes(tmp_path, monkeypatch):
    """A checkpoint without the new checks, per-condition maxima or config fields resumes: the diagnostics check the
    episodes from the checkpoint on, and the result and its row say from which."""
    monkeypatch.setattr(provenance, "git_state", _clean_git_state)
    cfg = dict(episodes=3, max_episode_steps=10, memory_baseline_episodes=1, checkpoint_every=1,
               leaderboards_dir=tmp_path)
    real = rob.run_episode

    def interrupted(cfg_, env, cond, episode, tally):
        if episode == 2:
            raise KeyboardInterrupt
        real(cfg_, env, cond, episode, tally)

    monkeypatch.setattr(rob, "run_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rob.run(RobustnessConfig(**cfg))
    (partial,) = (tmp_path / "results" / "robustness" / "partial").glob("*.json")
    saved = json.loads(partial.read_text())
    for k in rob.ARM_SPEED_CHECKS:  # as a checkpoint written before them
        del saved["tally"]["checks"][k]
    for c in saved["tally"]["per_condition"].values():
        del c["max_tcp_angular_speed_rad_s"], c["max_joint_speed_rad_s"]
    del saved["config"]["hand_rotation_bound_rad_s"], saved["config"]["joint_speed_bounds_rad_s"]
    partial.write_text(json.dumps(saved))
    monkeypatch.setattr(rob, "run_episode", real)
    r = rob.run(RobustnessConfig(**cfg, resume=partial, hand_rotation_bound_rad_s=1e-6))
    assert r["complete"] and r["episodes_done"] == 3
    ht = r["checks"]["hand_turns_too_fast"]
    assert ht["checked_from_episode"] == 2 and ht["count"] == 1  # episode 2 alone was checked
    assert r["checks"]["joint_too_fast"]["checked_from_episode"] == 2
    assert [v["episode"] for v in r["violations"] if v["check"] == "hand_turns_too_fast"] == [2]
    md = (tmp_path / "robustness.md").read_text()
    assert _cells(md, Path(r["_path"]).name)[ARM_COLUMN].endswith("; from episode 2")
