"""The impedance target box's floor (issue 32, docs/impedance.md *The impedance target box's floor*): the task-config
field ``impedance_target_floor`` lowers the impedance modes' floor by the lead bound; its default and every IK mode
keep the workspace box exactly as before."""

from __future__ import annotations

import dataclasses
import json
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.scene.agents import IMPEDANCE_TARGET_LEAD_M, PANDA_REST_TCP_OFFSET
from fixture_bench.tasks.peg_insertion import PegInsertionConfig
from fixture_bench.tasks.wrench import WrenchConfig

PEG, WRENCH = "FixturePegInsertion-v2", "FixtureWrench-v1"
PEG_IMP, WRENCH_IMP = "pd_ee_impedance_pos_held", "pd_ee_impedance_pose_held"
K_N_PER_M = 150.0  # libfranka's translational stiffness, the modes' default
NO_NOISE = {"uncertainty": {"motor_noise": 0.0}}  # the wrench refuses an impedance mode with its motor noise on


def _make(task, **kw):
    return gym.make(task, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu", **kw)


def _rest(offset):
    return [r + d for r, d in zip(PANDA_REST_TCP_OFFSET, offset)]


def test_the_ik_workspace_boxes_are_where_they_were():
    # the IK modes' clamp (tcp_workspace(), _clamp_to_workspace) reads these: a moved IK floor fails here
    assert PegInsertionConfig().tcp_workspace_low_m == (-0.12, -0.15, -0.13)
    assert PegInsertionConfig().tcp_workspace_high_m == (0.12, 0.15, 0.20)
    assert WrenchConfig().tcp_workspace_low_m == (-0.10, -0.10, -0.08)
    assert WrenchConfig().tcp_workspace_high_m == (0.10, 0.14, 0.12)
    assert PegInsertionConfig().impedance_target_floor == WrenchConfig().impedance_target_floor == "workspace"


@pytest.mark.parametrize("task, mode, ik_low_m", [
    (PEG, "pd_ee_delta_pos_held", (-0.12, -0.15, -0.13)),
    (WRENCH, "pd_ee_delta_pose_held", (-0.10, -0.10, -0.08)),
], ids=["peg-ik", "wrench-ik"])
def test_the_ik_clamp_is_unchanged(task, mode, ik_low_m):
    env = _make(task, control_mode=mode)
    try:
        u = env.unwrapped
        env.reset(seed=0)
        assert u.control_mode_record == {"control_mode": mode, "control_mode_supported": True}  # no floor recorded
        base = u.agent.robot.pose.p[0]
        low, _ = u.tcp_workspace()
        assert (low[0] - base).tolist() == pytest.approx(_rest(ik_low_m), abs=1e-6)
        # the clamp itself: a 20 cm step down from the rest TCP is cut at the IK floor, |z| below it in 2 cm units
        action = torch.zeros(1, env.action_space.shape[-1])
        action[0, 2] = -10.0
        out = u._clamp_to_workspace(action)
        assert float(out[0, 2]) == pytest.approx(ik_low_m[2] / 0.02, abs=1e-3)  # -6.5 (peg), -4.0 (wrench)
    finally:
        env.close()
    # the refusal: the field would do nothing under an IK mode
    with pytest.raises(ValueError, match=r"impedance_target_floor='workspace_minus_lead' applies to the impedance "
                                         rf"modes' target box .* not to control_mode '{mode}'"):
        _make(task, control_mode=mode, task_config={"impedance_target_floor": "workspace_minus_lead"})


@pytest.mark.parametrize("task, mode, rule, ik_low_m, ik_high_m, drop_m", [
    (PEG, PEG_IMP, "workspace", (-0.12, -0.15, -0.13), (0.12, 0.15, 0.20), 0.0),
    (PEG, PEG_IMP, "workspace_minus_lead", (-0.12, -0.15, -0.13), (0.12, 0.15, 0.20), IMPEDANCE_TARGET_LEAD_M),
    (WRENCH, WRENCH_IMP, "workspace", (-0.10, -0.10, -0.08), (0.10, 0.14, 0.12), 0.0),
    (WRENCH, WRENCH_IMP, "workspace_minus_lead", (-0.10, -0.10, -0.08), (0.10, 0.14, 0.12), IMPEDANCE_TARGET_LEAD_M),
], ids=["peg-default", "peg-lowered", "wrench-default", "wrench-lowered"])
def test_the_impedance_box_and_its_record(task, mode, rule, ik_low_m, ik_high_m, drop_m):
    env = _make(task, control_mode=mode, task_config={"impedance_target_floor": rule}, **NO_NOISE)
    try:
        u = env.unwrapped
        record = u.control_mode_record
        low, high = _rest(ik_low_m), _rest(ik_high_m)
        low[2] -= drop_m  # only the floor moves: x, y and the top stay the IK box's
        assert record["controller"]["target_low_m"] == pytest.approx(low, abs=1e-9)
        assert record["controller"]["target_high_m"] == pytest.approx(high, abs=1e-9)
        # the default's record is the one of before (no new key); the lowered floor names its rule
        assert record.get("impedance_target_floor") == (None if rule == "workspace" else rule)
        env.reset(seed=0)
        base = u.agent.robot.pose.p[0]
        ik_low, _ = u.tcp_workspace()  # the IK modes' box stays where it was under either rule
        assert (ik_low[0] - base).tolist() == pytest.approx(_rest(ik_low_m), abs=1e-6)
    finally:
        env.close()
    assert IMPEDANCE_TARGET_LEAD_M == pytest.approx(20.0 / 150.0)  # the peg's floor -0.2633 m, the wrench's -0.2133 m


@pytest.mark.parametrize("rule", ["workspace", "workspace_minus_lead"], ids=["workspace-floor", "lowered-floor"])
def test_the_push_onto_the_box_is_capped_by_the_floor_or_by_the_lead_bound(rule):
    # the peg pressed straight down onto the box's top (no hole under it): the spring pushes with K x lead, the lead
    # stopped by the floor (the workspace's, 0.13 m below the rest TCP) or by the lead bound (0.133 m, 20 N)
    env = _make(PEG, control_mode=PEG_IMP, fixture="none", task_config={"impedance_target_floor": rule})
    try:
        u = env.unwrapped
        arm = u.agent.controller.controllers["arm"]
        env.reset(seed=1000)
        for _ in range(30):
            env.step(np.array([0.0, 0.0, -1.0], np.float32))
        target, _ = arm.target_pose_at_base
        tcp, _ = arm.tcp_pose_at_base()
        lead = float(tcp[0, 2] - target[0, 2])
        force = float(u.scene.get_pairwise_contact_forces(u.peg, u.box)[0][2])
        workspace_floor = PANDA_REST_TCP_OFFSET[2] + PegInsertionConfig().tcp_workspace_low_m[2]
        if rule == "workspace":
            assert float(target[0, 2]) == pytest.approx(workspace_floor, abs=1e-6)
            assert lead < IMPEDANCE_TARGET_LEAD_M - 0.05  # the floor, not the bound, stops the target (39 mm measured)
        else:
            assert float(target[0, 2]) < workspace_floor - 0.05
            assert lead == pytest.approx(IMPEDANCE_TARGET_LEAD_M, abs=1e-3)
        assert force == pytest.approx(K_N_PER_M * lead, rel=0.15)  # 6.1 N and 20.5 N measured at seed 1000
    finally:
        env.close()


BAD_FLOORS = [("deep", "unknown-rule"), ("", "empty"), ("Workspace", "case"), (None, "none"), (0.133, "a-number"),
              (True, "a-bool"), (("workspace",), "a-tuple")]


@pytest.mark.parametrize("value", [v for v, _ in BAD_FLOORS], ids=[i for _, i in BAD_FLOORS])
@pytest.mark.parametrize("config", [PegInsertionConfig, WrenchConfig], ids=["peg", "wrench"])
def test_a_bad_floor_rule_is_refused_naming_it(config, value):
    with pytest.raises(ValueError, match=rf"{config.__name__}.impedance_target_floor must be one of 'workspace', "
                                         rf"'workspace_minus_lead', got {re.escape(repr(value))}"):
        dataclasses.replace(config(), impedance_target_floor=value)


def test_a_bad_floor_rule_is_refused_at_make():
    with pytest.raises(ValueError, match=r"impedance_target_floor must be one of .* got 'deep'"):
        _make(PEG, control_mode=PEG_IMP, task_config={"impedance_target_floor": "deep"})


@pytest.mark.parametrize("value, message", [
    ("not json", r"--env-kwargs-json is not JSON: 'not json'"),
    ("[1]", r"--env-kwargs-json must be a JSON object, got '\[1\]'"),
    ('{"control_mode": "pd_ee_delta_pos_held"}', r"sets \['control_mode'\], which the run sets itself"),
    ('{"fixture": "none"}', r"sets \['fixture'\], which the run sets itself"),
    ('{"task_config": {"impedance_target_floor": "deep"}}', None),  # checked by the task config at make time
], ids=["not-json", "not-an-object", "the-mode", "the-fixture", "a-bad-rule-at-make"])
def test_robustness_env_kwargs_json_bad_values(value, message):
    from fixture_bench.benchmarks.robustness import RobustnessConfig, make_envs

    if message is not None:
        with pytest.raises(ValueError, match=message):
            RobustnessConfig(env_kwargs_json=value)
    else:
        cfg = RobustnessConfig(env_kwargs_json=value, control_mode=PEG_IMP)
        with pytest.raises(ValueError, match=r"impedance_target_floor must be one of .* got 'deep'"):
            make_envs(cfg)


def test_the_funnel_and_robustness_tables_name_a_lowered_floor():
    from fixture_bench.results.tables import _floor_note

    assert _floor_note({"control_mode": "pd_ee_delta_pos_held"}) == ""  # every file before the field, and IK
    low = _rest((-0.12, -0.15, -0.13 - IMPEDANCE_TARGET_LEAD_M))
    note = _floor_note({"impedance_target_floor": "workspace_minus_lead", "controller": {"target_low_m": low}})
    assert note == "; target floor workspace_minus_lead (z = -0.0935 m, base frame)"
    assert json.loads(json.dumps(low)) == low


def test_a_funnel_run_with_the_lowered_floor_is_its_own_section(tmp_path, monkeypatch):
    import shutil

    from fixture_bench.benchmarks.funnel import EvidenceConfig, main
    from fixture_bench.results import provenance

    state = provenance.git_state
    monkeypatch.setattr(provenance, "git_state", lambda repo=provenance.SOURCE_ROOT: {**state(repo), "dirty": False,
                                                                                       "dirty_files": []})
    committed = sorted((provenance.SOURCE_ROOT / "leaderboards" / "results" / "funnel").glob("*.json"))
    accumulated = [p for p in committed if json.loads(p.read_text())["config"].get("accumulated_target_policies")
                   and "impedance_target_floor" not in json.loads(p.read_text())["physics"]][-1]
    shutil.copy(accumulated, tmp_path / accumulated.name)  # a committed run at the workspace floor
    ik = [p for p in committed if json.loads(p.read_text())["physics"].get("control_mode") in (None, "pd_ee_delta_pos_held")][-1]
    shutil.copy(ik, tmp_path / ik.name)  # the table's default section needs an IK run
    floor = '{"task_config": {"impedance_target_floor": "workspace_minus_lead"}}'
    result = main(EvidenceConfig(seeds=1, searches=("descend",), control_mode=PEG_IMP, accumulated_target_policies=True,
                                 env_kwargs_json=floor, results_dir=tmp_path, leaderboard=tmp_path / "funnel.md"))
    assert result["physics"]["impedance_target_floor"] == "workspace_minus_lead"
    assert result["physics"]["controller"]["target_low_m"][2] == pytest.approx(
        PANDA_REST_TCP_OFFSET[2] - 0.13 - IMPEDANCE_TARGET_LEAD_M)
    assert f"--env-kwargs-json '{floor}'" in result["command"]
    md = (tmp_path / "funnel.md").read_text()
    heading = "the impedance target's floor lowered by the lead bound (`impedance_target_floor = workspace_minus_lead`)"
    before, lowered = md.split(heading)
    (new,) = [p for p in tmp_path.glob("*.json") if p.name not in (accumulated.name, ik.name)]
    assert new.name in lowered and new.name not in before  # the two floors' runs never share a section
    assert accumulated.name in before and accumulated.name not in lowered
    assert "target box floor z = -0.0935 m (base frame)" in lowered
