"""FixtureWrench-v1's ``off_head`` engage-then-turn written for the impedance mode's accumulated target
(``WrenchEngageTurnAccumulated``, the ``engage_*_accum`` policies; docs/tasks/wrench.md, "Under the compliant mode,
policies written for the accumulated target"): registered and wired into the wrench's funnel plan, the evidence CLI's
probe/searches/flag combinations accepted or refused as designed before any env is made, the policies refuse to run
without the commanded target, and a short rollout in which the accumulated probe lands on the support and seats the
jaw at the head's height."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.benchmarks import funnel
from fixture_bench.scripted import WithCommandedTarget, funnel_plan, observation_extras, scripted_policies
from fixture_bench.scripted.wrench import OFF_HEAD_ACCUM_POLICIES, OFF_HEAD_POLICIES, WrenchEngageTurnAccumulated

WRENCH_ID = "FixtureWrench-v1"
MODE = "pd_ee_impedance_pose_held"
PRIMARY_NOISE = {"sigma_along_m": 0.001, "sigma_vertical_m": 0.0011}
SEARCHES = ("engage_estimate_turn", "engage_estimate_fast_turn", "engage_estimate_push_turn", "engage_estimate_lift_turn",
            "engage_search_turn", "engage_touch_turn", "engage_touch_fast_turn")


def test_every_off_head_policy_has_a_registered_accumulated_version_in_the_plan():
    plan = funnel_plan(WRENCH_ID)
    assert plan.accumulated == {name: f"{name}_accum" for name in OFF_HEAD_POLICIES}
    assert set(OFF_HEAD_ACCUM_POLICIES) == set(plan.accumulated.values()) <= set(scripted_policies())
    assert scripted_policies()["engage_estimate_fast_turn_accum"].keywords["rate_deg"] >= 5.0  # the fast turn


@pytest.mark.parametrize("kwargs, want", [
    (dict(probe="engage_guide_turn", searches=SEARCHES, accumulated_target_policies=True, control_mode=MODE),
     ("engage_guide_turn_accum", tuple(f"{s}_accum" for s in SEARCHES), ())),
    (dict(probe="engage_guide_turn_accum", searches=("engage_estimate_turn_accum", "engage_touch_turn"),
          accumulated_target_policies=True, control_mode=MODE),
     ("engage_guide_turn_accum", ("engage_estimate_turn_accum", "engage_touch_turn_accum"), ())),
    (dict(probe="engage_guide_turn", searches=("engage_estimate_turn",)), ("engage_guide_turn", ("engage_estimate_turn",), ())),
], ids=["ik-names-map-to-their-versions", "a-version-named-directly-runs-as-it-is", "without-the-flag-the-ik-policies"])
def test_evidence_runs_the_accumulated_versions_as_designed(kwargs, want):
    cfg = funnel.EvidenceConfig(env_id=WRENCH_ID, **kwargs)
    assert funnel.policy_set(cfg, funnel_plan(WRENCH_ID), tuple(cfg.searches)) == want


def test_the_pegs_accumulated_set_is_unchanged():
    cfg = funnel.EvidenceConfig(accumulated_target_policies=True, control_mode="pd_ee_impedance_pos_held")
    plan = funnel_plan(cfg.env_id)
    assert funnel.policy_set(cfg, plan, plan.searches) == (
        "wall_probe_accum", ("press_line_accum", "press_line_jiggle_accum", "press_wiggle_accum", "press_spiral_accum",
                             "descend_accum", "press_line_firm_accum"), (("descend_accum", "optimal"),))


@pytest.mark.parametrize("kwargs, match", [
    (dict(probe="engage_guide_turn_accum", control_mode=MODE),
     "--probe 'engage_guide_turn_accum' is written for an impedance mode's accumulated target: run it with --accumulated-target-policies"),
    (dict(probe="engage_guide_turn", searches=("engage_estimate_turn_accum",), control_mode=MODE),
     "--searches entry 'engage_estimate_turn_accum' is written for an impedance mode's accumulated target"),
    (dict(accumulated_target_policies=True, control_mode=MODE),
     "no accumulated-target version of its probe 'turn_about_estimate'; with --accumulated-target-policies give --probe"),
    (dict(probe="turn_about_estimate", searches=("engage_estimate_turn",), accumulated_target_policies=True, control_mode=MODE),
     "--probe 'turn_about_estimate' has no version written for the accumulated target"),
    (dict(probe="engage_guide_turn", searches=("turn_about_grasp",), accumulated_target_policies=True, control_mode=MODE),
     "--searches entry 'turn_about_grasp' has no version written for the accumulated target"),
    (dict(probe="engage_guide_turn", accumulated_target_policies=True, control_mode=MODE),
     "the plan's search 'turn_about_grasp' has no version written for the accumulated target"),
    (dict(probe="engage_guide_turn", searches=SEARCHES, accumulated_target_policies=True),
     "--accumulated-target-policies .* needs --control-mode one of"),
    (dict(probe="engage_guide_turn", searches=SEARCHES, accumulated_target_policies=True, control_mode=MODE,
          tcp_relative_actions=True), "two ways to run the policies"),
    (dict(probe="no_such_probe_accum", accumulated_target_policies=True, control_mode=MODE), "unknown --probe 'no_such_probe_accum'"),
    (dict(probe="engage_guide_turn", searches=("engage_estimate_turn", "engage_guide_turn_accum"),
          accumulated_target_policies=True, control_mode=MODE), "--searches runs 'engage_guide_turn_accum', the probe that runs"),
], ids=["version-as-probe-without-the-flag", "version-as-search-without-the-flag", "flag-alone-the-plans-probe-has-none",
        "probe-without-a-version", "search-without-a-version", "probe-without-searches", "flag-under-the-ik-mode",
        "flag-with-tcp-relative", "unknown-probe", "the-probe-as-a-search"])
def test_evidence_refuses_a_bad_combination_before_any_env(kwargs, match, monkeypatch):
    monkeypatch.setattr(funnel.gym, "make", lambda *a, **k: pytest.fail("an env was made"))
    with pytest.raises(ValueError, match=match):
        funnel.EvidenceConfig(env_id=WRENCH_ID, **kwargs)


def test_a_results_folder_of_opt_in_runs_only_gets_its_table(tmp_path):
    """The experiment's own folder holds runs under the impedance mode only: its table is their section (before, the
    table generator refused a folder without a default-mode run, and the run's table was not written)."""
    import shutil
    from pathlib import Path

    src = sorted(Path("leaderboards/experiments/wrench_off_head_impedance/results").glob("*.json"))
    assert src, "the committed funnel result files of this experiment are missing"
    results = tmp_path / "results"
    results.mkdir()
    shutil.copy(src[0], results / src[0].name)
    md = funnel.regenerate(funnel.EvidenceConfig(env_id=WRENCH_ID, render_only=True, results_dir=results,
                                                 leaderboard=tmp_path / "table.md"))
    assert "holds no run under the task's default control mode" in md
    assert f"## Under the opt-in control mode `{MODE}`, policies written for the accumulated target" in md
    assert "`engage_guide_turn_accum` | optimal" in md and src[0].name in md


@pytest.fixture(scope="module")
def impedance_env():
    env = gym.make(WRENCH_ID, num_envs=1, obs_mode="state_dict", sim_backend="physx_cpu", render_backend="cpu",
                   control_mode=MODE, task_config={"start": "off_head"}, uncertainty=PRIMARY_NOISE)
    yield env
    env.close()


def test_the_policy_refuses_to_run_without_the_commanded_target(impedance_env):
    impedance_env.reset(seed=0)
    with pytest.raises(ValueError, match="WithCommandedTarget"):
        WrenchEngageTurnAccumulated(num_envs=1, engage="guide")(observation_extras(impedance_env.unwrapped))


# calibration seeds (0-15, never the funnel's 1000-1039) on which the probe seated the jaw within 30 steps there
ROLLOUT_SEEDS = (6, 14)


@pytest.mark.parametrize("seed", ROLLOUT_SEEDS)
def test_the_accumulated_probe_lands_on_the_support_and_seats_the_jaw_at_the_heads_height(impedance_env, seed):
    """The guide probe under the compliant mode: it lowers the jaw onto the support, slides along it and begins its turn
    within 35 steps with the jaw on the head: its centre within 3 mm of the head's axis, its mid-plane within 4 mm of the
    head's (the flats end 5.15 mm off; measured +2.8 and +2.9 mm on these seeds: the seated jaw rides 2.5 mm above the
    support's top, docs/tasks/wrench.md); the same seed without the support has begun no turn by then."""
    u = impedance_env.unwrapped
    out = {}
    for fixture in ("optimal", "none"):
        policy = scripted_policies()["engage_guide_turn_accum"](num_envs=1)
        wrapped = WithCommandedTarget(policy, impedance_env)
        impedance_env.reset(seed=seed, options={"fixture": fixture})
        wrapped.reset()
        head = u.reference_pos_true()[0]
        at_turn = None
        for _ in range(35):
            impedance_env.step(wrapped(observation_extras(u)))
            if at_turn is None and int(policy.phase[0]) == 6:  # _TURN
                at_turn = (u.wrench.pose.p[0] - head).clone()
        out[fixture] = at_turn
    jaw = out["optimal"]
    assert jaw is not None, f"seed {seed}: the probe did not start its turn within 35 steps"
    assert float(torch.linalg.norm(jaw[:2])) < 0.003, f"seed {seed}: jaw {jaw.tolist()} m from the head's axis at the turn"
    assert abs(float(jaw[2])) < 0.004, f"seed {seed}: jaw mid-plane {float(jaw[2]) * 1e3:+.1f} mm from the head's at the turn"
    assert out["none"] is None, f"seed {seed}: without the support the probe began a turn too, the jaw at {out['none'].tolist()}"
