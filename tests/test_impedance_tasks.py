"""The impedance control modes as the tasks' opt-in modes (issue 32): made on request only, recorded in the result
files, the physics rate checked at make time, tiny robustness and funnel runs under the mode, and leaderboard rows
kept apart from the IK rows."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.results import provenance

PEG, WRENCH = "FixturePegInsertion-v2", "FixtureWrench-v1"
PEG_IMP, WRENCH_IMP = "pd_ee_impedance_pos_held", "pd_ee_impedance_pose_held"
_GIT_STATE = provenance.git_state


def _clean_git_state(repo=provenance.SOURCE_ROOT) -> dict:
    # the tables refuse a dirty checkout's runs; these tests are about the runs and tables, not the checkout
    return {**_GIT_STATE(repo), "dirty": False, "dirty_files": []}


def _make(task, **kw):
    return gym.make(task, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu", **kw)


@pytest.mark.parametrize("task, mode, default, action", [
    (PEG, PEG_IMP, "pd_ee_delta_pos_held", [1.0, 1.0, 1.0]),
    (WRENCH, WRENCH_IMP, "pd_ee_delta_pose_held", [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]),
], ids=["peg", "wrench"])
def test_the_impedance_mode_is_opt_in_recorded_and_boxed(task, mode, default, action):
    env = _make(task)
    try:  # the default is unchanged: the IK mode, and its record as before
        assert env.unwrapped.control_mode == default
        assert env.unwrapped.control_mode_record == {"control_mode": default, "control_mode_supported": True}
    finally:
        env.close()
    env = _make(task, control_mode=mode)
    try:
        u = env.unwrapped
        record = u.control_mode_record
        assert (record["control_mode"], record["control_mode_supported"]) == (mode, True)
        c = record["controller"]  # libfranka's example gains, the rate it runs at, its damping law
        assert c["translational_stiffness"] == [150.0] * 3 and c["rotational_stiffness"] == [10.0] * 3
        assert c["translational_damping"] == pytest.approx([2 * 150 ** 0.5] * 3)
        assert (c["sim_freq_hz"], c["damping"], c["operational_space"]) == (100, "implicit", False)
        # the bound on the target's lead over the TCP, so a file shows whether its run had it (older files lack it)
        assert (c["target_lead_limit_m"], c["target_lead_limit_rad"]) == pytest.approx((20.0 / 150.0, 0.75))
        env.reset(seed=0)
        # the task's workspace box, in the base frame, clamps the accumulated target as it clamps the IK target
        base = u.agent.robot.pose.p[0]
        low, high = (b[0] - base for b in u.tcp_workspace())
        assert c["target_low_m"] == pytest.approx(low.tolist(), abs=1e-6)
        assert c["target_high_m"] == pytest.approx(high.tolist(), abs=1e-6)
        for _ in range(30):  # 30 x 2 cm along +x, +y, +z: beyond the box on every axis
            env.step(np.array(action, np.float32))
        target, _ = u.agent.controller.controllers["arm"].target_pose_at_base
        assert torch.allclose(target[0], high, atol=1e-6)
    finally:
        env.close()


@pytest.mark.parametrize("kwargs, message", [
    (dict(task_config={"sim_freq": 40}), r"at least 100 Hz with implicit damping on physx_cpu .*got sim_freq 40 Hz "
                                         r"\(the task config's sim_freq\); pass sim_config=dict\(sim_freq=100\)"),
    (dict(sim_config={"sim_freq": 60}), r"at least 100 Hz .*got sim_freq 60 Hz \(sim_config's sim_freq\)"),
    (dict(sim_backend="physx_cuda"), r"at least 1000 Hz with explicit damping on physx_cuda .*got sim_freq 100 Hz "
                                     r"\(the task config's sim_freq\); pass sim_config=dict\(sim_freq=1000\)"),
    (dict(sim_backend="physx_cuda", num_envs=4, sim_config={"sim_freq": 500}), r"at least 1000 Hz .*got sim_freq 500 Hz"),
    (dict(sim_backend="auto", num_envs=4), r"at least 1000 Hz with explicit damping on physx_cuda"),
], ids=["task-config-40Hz", "sim-config-60Hz", "cuda-at-the-task-rate", "cuda-500Hz", "auto-is-cuda-for-many-envs"])
def test_a_physics_rate_too_slow_for_the_controller_is_refused_at_make(kwargs, message):
    """Checked before anything is built (so also where no GPU is), naming the rate, where it came from and the fix."""
    kw = dict(obs_mode="state", render_backend="cpu") | kwargs
    kw.setdefault("sim_backend", "physx_cpu")
    with pytest.raises(ValueError, match=r"control_mode 'pd_ee_impedance_pos_held' needs a physics rate of " + message):
        gym.make(PEG, control_mode=PEG_IMP, **kw)


def test_a_mode_a_task_does_not_offer_is_still_refused():
    with pytest.raises(ValueError, match="not one FixtureWrenchEnv is defined for; allowed: pd_ee_delta_pose_held, "
                                         "pd_ee_impedance_pose_held"):
        gym.make(WRENCH, control_mode=PEG_IMP, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu")


def test_tcp_relative_actions_put_the_target_at_the_tcp_plus_the_delta():
    """The adapter of the IK modes' scripted policies: each action puts the accumulated target at TCP + delta."""
    from fixture_bench.scripted import ACTION_SCALE_M, TcpRelativeActions

    class Constant:
        def reset(self, mask=None):
            pass

        def __call__(self, extra):
            return torch.tensor([[0.25, -0.5, 0.1]])

    env = _make(PEG, control_mode=PEG_IMP)
    try:
        env.reset(seed=3)
        arm = env.unwrapped.agent.controller.controllers["arm"]
        policy = TcpRelativeActions(Constant(), env)
        for _ in range(5):
            tcp, _ = arm.tcp_pose_at_base()
            env.step(policy({}))
            target, _ = arm.target_pose_at_base
            assert torch.allclose(target, tcp + torch.tensor([[0.25, -0.5, 0.1]]) * ACTION_SCALE_M, atol=1e-6)
    finally:
        env.close()


def test_robustness_under_the_impedance_mode(tmp_path, monkeypatch):
    from fixture_bench.benchmarks.robustness import RobustnessConfig, run

    monkeypatch.setattr(provenance, "git_state", _clean_git_state)
    r = run(RobustnessConfig(episodes=2, control_mode=PEG_IMP, memory_baseline_episodes=1, checkpoint_every=1,
                             leaderboards_dir=tmp_path))
    assert (r["control_mode"], r["control_mode_supported"], r["config"]["control_mode"]) == (PEG_IMP, True, PEG_IMP)
    assert r["controller"]["sim_freq_hz"] == 100 and r["controller"]["translational_stiffness"] == [150.0] * 3
    assert sum(c["steps"] for c in r["per_condition"].values()) == 200  # both episodes ran to their end
    assert r["checks"]["non_finite"]["count"] == 0 and r["checks"]["exceptions"]["count"] == 0, r["violations"]
    row = next(ln for ln in (tmp_path / "robustness.md").read_text().splitlines() if Path(r["_path"]).name in ln)
    assert f"| {PEG_IMP} | 0.133 m, 0.75 rad |" in row
    assert r["controller"]["target_lead_limit_m"] == pytest.approx(20.0 / 150.0)


@pytest.mark.parametrize("controller, cell", [
    (None, "–"),  # an IK mode records no controller
    ({"translational_stiffness": [150.0] * 3}, "unbounded"),  # a file from before the bound
    ({"target_lead_limit_m": None, "target_lead_limit_rad": None}, "unbounded"),
    ({"target_lead_limit_m": 20.0 / 150.0, "target_lead_limit_rad": 0.75}, "0.133 m, 0.75 rad"),
    ({"target_lead_limit_m": 0.05, "target_lead_limit_rad": None}, "0.050 m, rotation unbounded"),
], ids=["ik-mode", "before-the-bound", "none", "the-default", "position-only"])
def test_the_robustness_table_tells_bounded_from_unbounded_runs(controller, cell):
    from fixture_bench.results.tables import _lead_bound_cell

    assert _lead_bound_cell(controller) == cell


@pytest.mark.parametrize("kwargs, message", [
    (dict(control_mode="pd_joint_pos"), "--control-mode 'pd_joint_pos' is not a mode FixturePegInsertion-v2 offers; "
                                        "allowed: pd_ee_delta_pos_held, pd_ee_impedance_pos_held"),
    (dict(control_mode=WRENCH_IMP), "is not a mode FixturePegInsertion-v2 offers"),
], ids=["joint-mode", "the-wrench's-mode"])
def test_robustness_and_funnel_refuse_a_mode_the_task_does_not_offer(kwargs, message):
    from fixture_bench.benchmarks.funnel import EvidenceConfig
    from fixture_bench.benchmarks.robustness import RobustnessConfig

    with pytest.raises(ValueError, match=message):
        RobustnessConfig(**kwargs)
    with pytest.raises(ValueError, match=message):
        EvidenceConfig(**kwargs)


def test_funnel_mode_given_twice_is_refused():
    from fixture_bench.benchmarks.funnel import EvidenceConfig, run_conditions

    cfg = EvidenceConfig(seeds=1, control_mode=PEG_IMP, env_kwargs_json='{"control_mode": "pd_ee_delta_pos_held"}')
    with pytest.raises(ValueError, match="give the control mode once"):
        run_conditions(cfg)


@pytest.mark.parametrize("policies", ["unchanged", "tcp-relative", "accumulated"],
                         ids=["unchanged-policies", "tcp-relative-actions", "accumulated-target-policies"])
def test_the_funnel_under_the_impedance_mode_is_its_own_section(tmp_path, monkeypatch, policies):
    from fixture_bench.benchmarks.funnel import EvidenceConfig, main

    monkeypatch.setattr(provenance, "git_state", _clean_git_state)
    committed = sorted((provenance.SOURCE_ROOT / "leaderboards" / "results" / "funnel").glob("*.json"))
    src = [p for p in committed  # a committed IK run
           if json.loads(p.read_text())["physics"].get("control_mode") in (None, "pd_ee_delta_pos_held")][-1]
    shutil.copy(src, tmp_path / src.name)
    adapter, accumulated = policies == "tcp-relative", policies == "accumulated"
    result = main(EvidenceConfig(seeds=1, searches=("descend",), control_mode=PEG_IMP, tcp_relative_actions=adapter,
                                 accumulated_target_policies=accumulated, results_dir=tmp_path,
                                 leaderboard=tmp_path / "funnel.md"))
    assert result["physics"]["control_mode"] == PEG_IMP and result["physics"]["controller"]["sim_freq_hz"] == 100
    assert result["config"]["tcp_relative_actions"] is adapter
    assert result["config"]["accumulated_target_policies"] is accumulated
    assert ("--tcp-relative-actions" in result["command"]) is adapter and f"--control-mode {PEG_IMP}" in result["command"]
    assert ("--accumulated-target-policies" in result["command"]) is accumulated
    probe, descend = ("wall_probe_accum", "descend_accum") if accumulated else ("wall_probe", "descend")
    assert [(r["policy"], r["fixture"]) for r in result["conditions"]] == [
        (probe, m) for m in ("none", "suboptimal", "optimal", "blocking")] + [(descend, "none"), (descend, "optimal")]
    assert result["summary"]["probe"] == probe and result["summary"]["best_search"] in (probe, descend)
    md = (tmp_path / "funnel.md").read_text()
    default_part, opt_in = md.split(f"## Under the opt-in control mode `{PEG_IMP}`")
    (new,) = [p for p in tmp_path.glob("*.json") if p.name != src.name]
    assert src.name in default_part and src.name not in opt_in  # the IK rows and the impedance rows never mix
    assert new.name in opt_in and new.name not in default_part
    assert "translational_stiffness = 150.0" in opt_in and "target_lead_limit_m = 0.13" in opt_in
    assert ("actions rebased on the TCP" in opt_in) is adapter
    assert ("policies written for the accumulated target" in opt_in) is accumulated


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(accumulated_target_policies=True), ValueError, "--accumulated-target-policies .* needs --control-mode one of "
                                                         "pd_ee_impedance_pos_held, pd_ee_impedance_pose_held, "
                                                         "pd_ee_impedance_planar_pitch_gripper, got None"),
    (dict(accumulated_target_policies=True, control_mode=PEG_IMP, tcp_relative_actions=True), ValueError, "give one"),
    (dict(accumulated_target_policies="yes", control_mode=PEG_IMP), TypeError, "accumulated_target_policies must be True or False"),
], ids=["ik-mode", "both-adapters", "not-a-bool"])
def test_accumulated_target_policies_bad_config(kwargs, error, message):
    from fixture_bench.benchmarks.funnel import EvidenceConfig

    with pytest.raises(error, match=message):
        EvidenceConfig(**kwargs)


@pytest.mark.parametrize("searches, message", [
    (("press_line", "wall_probe_accum"), "--searches runs 'wall_probe_accum', the probe that runs"),
    (("press_line", "no_such_search"), "--searches entry 'no_such_search' has no version written for the accumulated "
                                       "target in FixturePegInsertion-v2's funnel plan; .* give one of wall_probe, "),
], ids=["the-probes-version", "no-version"])
def test_a_search_without_an_accumulated_version_is_refused(searches, message):
    """Refused when the config is made (before any env): a search naming the probe's own version, or one with no version
    (a version named directly, e.g. press_line_firm_accum, runs as it is: tests/test_wrench_off_head_accum.py)."""
    from fixture_bench.benchmarks.funnel import EvidenceConfig

    with pytest.raises(ValueError, match=message):
        EvidenceConfig(seeds=1, searches=searches, control_mode=PEG_IMP, accumulated_target_policies=True)


def test_the_accumulated_policies_need_the_commanded_target():
    """Run outside WithCommandedTarget (or under an IK mode) they refuse, naming what is missing."""
    from fixture_bench.scripted import WithCommandedTarget, observation_extras, scripted_policies

    env = _make(PEG)  # the IK mode
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="extras lack 'tcp_target_pos'"):
            scripted_policies()["wall_probe_accum"](num_envs=1)(observation_extras(env.unwrapped))
        with pytest.raises(ValueError, match="WithCommandedTarget needs an impedance control mode; .* 'pd_ee_delta_pos_held'"):
            WithCommandedTarget(scripted_policies()["wall_probe_accum"](num_envs=1), env)
    finally:
        env.close()


def test_a_go_to_from_the_commanded_target_does_not_wind_up():
    """The accumulated probe's first move: the target goes to the start point and stays there (no integral of the
    hand's lag), and the hand comes to rest on it; the IK-mode probe, unchanged, keeps moving the target."""
    from fixture_bench.scripted import WithCommandedTarget, observation_extras, scripted_policies

    env = gym.make(PEG, control_mode=PEG_IMP, obs_mode="state_dict", sim_backend="physx_cpu", render_backend="cpu")
    try:
        u = env.unwrapped
        arm = u.agent.controller.controllers["arm"]
        spreads = {}
        for name in ("wall_probe_accum", "wall_probe"):
            policy = scripted_policies()[name](num_envs=1)
            if name.endswith("_accum"):
                policy = WithCommandedTarget(policy, env)
            env.reset(seed=1000, options={"fixture": "optimal"})
            policy.reset()
            targets, arrived = [], None
            for t in range(45):
                env.step(policy(observation_extras(u)))
                targets.append(arm.target_pose_at_base[0][0].clone())
                inner = getattr(policy, "policy", policy)
                if arrived is None and int(inner.phase[0]) >= 1:
                    arrived = t
            # how far the target travels over steps 10-20, after the 10 cm go-to's first five 2 cm steps
            spreads[name] = max(float(torch.linalg.norm(x - targets[10])) for x in targets[10:21])
            if name.endswith("_accum"):
                assert arrived is not None and arrived > 20, arrived  # came to rest at the start point, after step 20
        # (the accumulated go-to follows the tip-to-TCP offset of a peg swinging in the grasp: millimetres)
        assert spreads["wall_probe_accum"] < 0.005 and spreads["wall_probe"] > 0.03, spreads
    finally:
        env.close()


@pytest.mark.parametrize("record, label", [
    ({"control_mode": "pd_ee_delta_pos_held", "control_mode_supported": True}, "sac"),
    ({}, "sac"),  # a result from before control modes were recorded ran the default
    ({"control_mode": PEG_IMP, "control_mode_supported": True}, f"sac @ {PEG_IMP}"),
    ({"control_mode": "pd_joint_pos", "control_mode_supported": False}, "sac @ pd_joint_pos"),
], ids=["default-mode", "not-recorded", "impedance-opt-in", "unsupported-mode"])
def test_the_leaderboard_keys_control_modes_apart(record, label):
    from fixture_bench.harness.leaderboard import _groups, learner_label

    r = {"learner": "sac", "env_id": PEG, "condition": "optimal", "profile": "quick", "seed": 0} | record
    assert learner_label(r) == label
    ik = {"learner": "sac", "env_id": PEG, "condition": "optimal", "profile": "quick", "seed": 1,
          "control_mode": "pd_ee_delta_pos_held", "control_mode_supported": True}
    groups = _groups([(Path("a.json"), r), (Path("b.json"), ik)])
    assert len(groups) == (1 if label == "sac" else 2)
