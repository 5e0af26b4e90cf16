"""FixtureWrench-v1's ``off_head`` start (``WrenchConfig.start``; docs/tasks/wrench.md, "Engagement under
uncertainty"): the option builds, the wrench starts off the head by the configured amount at the configured height,
the estimate's noise is what the uncertainty says, the true pose stays out of the policy's state, the guide support
sits on the approach side, bad values are refused before any build, and the engage-then-turn policies run."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.scripted import scripted_policies
from fixture_bench.scripted.common import run_scripted_episodes
from fixture_bench.scripted.wrench import OFF_HEAD_POLICIES, WrenchEngageTurn
from fixture_bench.tasks.wrench import WrenchConfig

WRENCH_ID = "FixtureWrench-v1"
OFF_HEAD = {"start": "off_head"}
PRIMARY_NOISE = {"sigma_along_m": 0.001, "sigma_vertical_m": 0.0011}  # the pre-registered primary estimate noise


def make(task_config=OFF_HEAD, obs_mode="state_dict", **kw):
    return gym.make(WRENCH_ID, num_envs=1, obs_mode=obs_mode, sim_backend="physx_cpu", render_backend="cpu",
                    task_config=task_config, **kw)


@pytest.fixture(scope="module")
def off_head_env():
    env = make(uncertainty=PRIMARY_NOISE)
    yield env
    env.close()


def test_off_head_starts_off_the_head_by_the_configured_amount(off_head_env):
    """Over 12 seeds: the jaw's centre starts d in [25, 35] mm short of the estimate along x, at its y, its mid-plane
    at head_mid_height_m + bolt_height_range_m + off_head_lift_m (65 mm) every episode, level, and clear of the head
    (its underside above the head's top)."""
    env = off_head_env
    base = env.unwrapped
    c = base.cfg
    z0 = c.head_mid_height_m + c.bolt_height_range_m + c.off_head_lift_m
    ds = []
    for seed in range(12):
        env.reset(seed=seed, options={"fixture": "none"})
        jaw = base.wrench.pose.p[0]
        est = base._ref_estimate[0]
        true = base._ref_origin[0]
        d = float(est[0] - jaw[0])
        ds.append(d)
        assert c.off_head_distance_min_m - 1e-6 <= d <= c.off_head_distance_max_m + 1e-6, f"seed {seed}: d = {d}"
        assert abs(float(jaw[1] - est[1])) < 1e-6
        assert abs(float(jaw[2]) - z0) < 1e-6
        assert float(jaw[2]) - c.wrench_thickness_m / 2 > float(true[2]) + c.head_height_m / 2
        assert float(base.wrench_tilt_deg[0]) < 1e-3
    assert np.ptp(ds) > 0.004, f"the start distance does not vary: {ds}"


def test_off_head_estimate_noise_is_as_configured():
    """The estimate's per-episode error over 200 resets has the configured std per axis (within the sampling error
    of 200 draws: 25%) and no bias beyond 3 standard errors. The state carries the estimate, never the truth."""
    sig = {"sigma_along_m": 0.001, "sigma_across_m": 0.002, "sigma_vertical_m": 0.0055}
    env = make(uncertainty=sig, obs_mode="state")
    base = env.unwrapped
    errs = []
    for seed in range(200):
        env.reset(seed=seed, options={"fixture": "none"})
        errs.append((base._ref_estimate - base._ref_origin)[0].numpy())
    env.close()
    e = np.array(errs)
    want = np.array([sig["sigma_along_m"], sig["sigma_across_m"], sig["sigma_vertical_m"]])
    got = e.std(axis=0)
    assert np.all(np.abs(got / want - 1) < 0.25), f"std {got} against {want}"
    assert np.all(np.abs(e.mean(axis=0)) < 3 * want / np.sqrt(len(e))), f"mean {e.mean(axis=0)}"


def test_off_head_state_holds_the_estimate_not_the_truth():
    """The policy's state (obs_mode "state": the flat vector's named parts) has the noisy estimate and neither the
    bolt's truth nor the wrench's pose (which, engaged, gives the bolt away); the engage-then-turn policies read only
    ``tcp_pose`` and ``bolt_pos_estimate`` (checked by running one on exactly those)."""
    env = make(uncertainty=PRIMARY_NOISE, obs_mode="state")
    base = env.unwrapped
    env.reset(seed=5, options={"fixture": "none"})
    seen = base._get_obs_extra(base.get_info())
    assert not {"bolt_pos_true", "wrench_pose", "wrench_head_pos"} & set(seen), sorted(seen)
    assert not torch.allclose(seen["bolt_pos_estimate"], base._ref_origin)
    pol = scripted_policies()["engage_touch_turn"](num_envs=1)
    for _ in range(5):
        a = pol({k: seen[k] for k in ("tcp_pose", "bolt_pos_estimate")})
        env.step(a)
        seen = base._get_obs_extra(base.get_info())
    env.close()


def test_off_head_optimal_support_is_a_guide_on_the_approach_side(off_head_env):
    """Under off_head the optimal support sits on the -x side of the head (where the jaw comes from), its near face
    1.5 mm outside the head's corner circle, its top at the seated jaw's underside, and follows the true head; the
    engaged start keeps its optimal on the +x side (unchanged)."""
    env = off_head_env
    base = env.unwrapped
    c = base.cfg
    env.reset(seed=2, options={"fixture": "optimal"})
    x, y, z = base._fx_current[0].tolist()
    hx = c.support_half_size_m[0]
    assert x + hx == pytest.approx(-(base.head_geometry.circumradius_m + 0.0015), abs=1e-6)
    assert y == pytest.approx(0.0, abs=1e-9) and z == pytest.approx(-c.wrench_thickness_m / 2, abs=1e-9)
    assert bool(base._fx_present[0])
    engaged = make(task_config=None)
    engaged.reset(seed=2, options={"fixture": "optimal"})
    assert float(engaged.unwrapped._fx_current[0, 0]) > 0
    engaged.close()


@pytest.mark.parametrize("control_mode", ["pd_ee_delta_pose_held", "pd_ee_impedance_pose_held"], ids=["ik", "impedance"])
def test_engage_then_turn_policies_run_under_both_modes(control_mode):
    """The guide probe and a no-support engagement run an episode each under the IK default and the impedance mode
    (the action rebased on the TCP there, as the funnel's --tcp-relative-actions does) and leave the approach phases."""
    from fixture_bench.scripted.common import TcpRelativeActions

    env = make(uncertainty=PRIMARY_NOISE, control_mode=control_mode)
    for name in ("engage_guide_turn", "engage_estimate_turn"):
        pol = scripted_policies()[name](num_envs=1)
        wrapped = TcpRelativeActions(pol, env) if control_mode != "pd_ee_delta_pose_held" else pol
        r = run_scripted_episodes(env, wrapped, [1000], fixture="optimal" if "guide" in name else "none",
                                  info_keys=("bolt_angle_deg",))
        assert np.isfinite(r["final_bolt_angle_deg"]).all()
        assert int(pol.phase[0]) >= 5, f"{name} under {control_mode} never reached its slide (phase {int(pol.phase[0])})"
    env.close()


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("start", "seated", "WrenchConfig.start must be one of ('engaged', 'off_head'), got 'seated'"),
        ("start", None, "WrenchConfig.start must be one of ('engaged', 'off_head'), got None"),
        ("off_head_distance_min_m", 0.0, "WrenchConfig.off_head_distance_min_m must be a positive finite number, got 0.0"),
        ("off_head_distance_min_m", -0.01, "WrenchConfig.off_head_distance_min_m must be a positive finite number, got -0.01"),
        ("off_head_distance_max_m", float("nan"), "WrenchConfig.off_head_distance_max_m must be a positive finite number, got nan"),
        ("off_head_distance_max_m", float("inf"), "WrenchConfig.off_head_distance_max_m must be a positive finite number, got inf"),
        ("off_head_distance_max_m", 0.02,
         "WrenchConfig.off_head_distance_max_m=0.02 must be >= off_head_distance_min_m=0.025"),
        ("off_head_lift_m", True, "WrenchConfig.off_head_lift_m must be a positive finite number, got True"),
        ("off_head_lift_m", "0.01", "WrenchConfig.off_head_lift_m must be a positive finite number, got '0.01'"),
        ("off_head_lift_m", 0.004, "WrenchConfig.off_head_lift_m=0.004 must exceed half the head's height plus half the "
                                   "wrench's thickness (0.00515 m)"),
    ],
    ids=["unknown-start", "none-start", "zero-min", "negative-min", "nan-max", "inf-max", "max-below-min", "bool-lift",
         "string-lift", "lift-into-head"],
)
def test_bad_off_head_values_are_refused_before_any_build(field, value, message):
    """One validation of the off_head fields (WrenchConfig.__post_init__): the message names the field, the value and
    what is allowed, from the config and from gym.make alike."""
    with pytest.raises(ValueError, match=re.escape(message)):
        WrenchConfig(**{field: value})
    with pytest.raises(ValueError, match=re.escape(message)):
        make(task_config={"start": "off_head", field: value})


# What reset + 3 fixed actions gave before the off_head start placed its wrench once instead of twice (commit 3366299,
# this machine's physx_cpu): per seed the state vector's sum after the reset and after the actions, and the wrench's
# position after the actions (engaged); the wrench's, the TCP's and the robot base's position at the start and the
# state's sums (off_head, fixture none). The change touched the off_head placement only: every number must hold.
FIXED_ACTIONS = ([0.1, -0.2, 0.05, 0.0, 0.0, -0.5], [0.0, 0.0, -0.1, 0.0, 0.0, -1.0], [-0.05, 0.1, 0.0, 0.02, -0.02, -1.0])
BEFORE_ENGAGED = {
    "pd_ee_delta_pose_held": {
        0: (3.617521476299249, 4.515116248629056, [0.0038953, 0.0170758, 0.0471959]),
        7: (3.5264538427076566, 4.402223291574046, [-0.0345806, 0.0222856, 0.0447383]),
        1003: (3.540117650125854, 4.413856606581248, [0.0076281, -0.0052614, 0.036106]),
    },
    "pd_ee_impedance_pose_held": {
        0: (6.973113764269971, 5.690705008455552, [0.0036447, 0.0170408, 0.0477797]),
        7: (6.882046130678379, 5.70222837314941, [-0.0344369, 0.0222362, 0.044461]),
        1003: (6.8957099380965765, 5.805806496762671, [0.0072398, -0.0052881, 0.0359784]),
    },
}
BEFORE_OFF_HEAD = {  # seed: wrench, TCP, base at the start; state sums at the start and after the actions
    0: ([-0.0337587, 0.0191851, 0.065], [-0.1641942, 0.0191851, 0.0649819], [-0.7792076, 0.0191851, -0.1048],
        2.5657527812949645, 3.3635198308347753),
    5: ([-0.0384488, 0.0302333, 0.065], [-0.1726215, 0.0302333, 0.0649819], [-0.7876349, 0.0302333, -0.1048],
        2.564306588210844, 3.0996119127376005),
    1001: ([-0.0461843, -0.0199217, 0.065], [-0.1754761, -0.0199216, 0.0649819], [-0.7904895, -0.0199217, -0.1048],
           2.4509702672443616, 3.163692236674251),
}


def _steps(env):
    for a in FIXED_ACTIONS:
        obs, *_ = env.step(torch.tensor(a))
    return obs


@pytest.mark.parametrize("control_mode", list(BEFORE_ENGAGED), ids=["ik", "impedance"])
def test_engaged_episodes_are_as_before(control_mode):
    env = make(task_config=None, obs_mode="state", control_mode=control_mode)
    u = env.unwrapped
    for seed, (at_reset, after, wrench) in BEFORE_ENGAGED[control_mode].items():
        obs, _ = env.reset(seed=seed)
        assert float(obs[0].double().sum()) == pytest.approx(at_reset, abs=1e-5), f"seed {seed}"
        obs = _steps(env)
        assert float(obs[0].double().sum()) == pytest.approx(after, abs=1e-5), f"seed {seed}"
        assert u.wrench.pose.p[0].tolist() == pytest.approx(wrench, abs=1e-6), f"seed {seed}"
    env.close()


def test_off_head_starts_are_as_before():
    env = make(obs_mode="state")
    u = env.unwrapped
    for seed, (wrench, tcp, base, at_reset, after) in BEFORE_OFF_HEAD.items():
        obs, _ = env.reset(seed=seed, options={"fixture": "none"})
        assert u.wrench.pose.p[0].tolist() == pytest.approx(wrench, abs=1e-6), f"seed {seed}"
        assert u.agent.tcp.pose.p[0].tolist() == pytest.approx(tcp, abs=1e-6), f"seed {seed}"
        assert u.agent.robot.pose.p[0].tolist() == pytest.approx(base, abs=1e-6), f"seed {seed}"
        assert float(obs[0].double().sum()) == pytest.approx(at_reset, abs=1e-5), f"seed {seed}"
        assert float(_steps(env)[0].double().sum()) == pytest.approx(after, abs=1e-5), f"seed {seed}"
    env.close()


@pytest.mark.parametrize("start", ["engaged", "off_head"])
def test_each_reset_places_the_wrench_once(start, monkeypatch):
    env = make(task_config={"start": start}, obs_mode="state")
    u = env.unwrapped
    calls = []
    real = u._place_held_wrench
    monkeypatch.setattr(u, "_place_held_wrench", lambda jaw, grasp: (calls.append(jaw.clone()), real(jaw, grasp)))
    for seed in (0, 1):
        calls.clear()
        env.reset(seed=seed)
        assert len(calls) == 1, f"seed {seed}: the wrench was placed {len(calls)} times"
        assert u.wrench.pose.p[0].tolist() == pytest.approx(calls[0][0].tolist(), abs=1e-7)
    env.close()


@pytest.mark.parametrize("engage", ["tap", "", None], ids=["unknown", "empty", "none"])
def test_bad_engagement_is_refused(engage):
    with pytest.raises(ValueError, match="engage must be one of"):
        WrenchEngageTurn(num_envs=1, engage=engage)


def test_off_head_policies_are_registered():
    policies = scripted_policies()
    assert set(OFF_HEAD_POLICIES) <= set(policies)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(probe="no_such_probe"), "unknown --probe 'no_such_probe'; allowed: .*engage_guide_turn"),
        (dict(probe="engage_guide_turn_accum", control_mode="pd_ee_impedance_pose_held"),
         "--probe 'engage_guide_turn_accum' is written for an impedance mode's accumulated target"),
    ],
    ids=["unknown-probe", "accumulated-version-without-the-flag"],
)
def test_evidence_refuses_a_bad_probe_before_any_env(kwargs, match, monkeypatch):
    """``fixture-bench evidence --probe``: a probe the task does not register, or an accumulated-target version without
    ``--accumulated-target-policies``, is refused before any env is made (tests/test_wrench_off_head_accum.py has the
    whole table of the accumulated set)."""
    from fixture_bench.benchmarks import funnel

    monkeypatch.setattr(funnel.gym, "make", lambda *a, **k: pytest.fail("an env was made"))
    with pytest.raises(ValueError, match=match):
        cfg = funnel.EvidenceConfig(env_id=WRENCH_ID, seeds=1, **kwargs)
        funnel.run_conditions(cfg)


@pytest.mark.parametrize("override, want", [({}, 50), ({"max_episode_steps": 100}, 100)], ids=["registered", "override"])
def test_funnel_records_the_episode_length_as_run(override, want):
    """The funnel's recorded ``max_episode_steps`` is the time limit the episodes ran under (a gym.make override, as
    the 100-step off_head run passes through --env-kwargs-json), not the registry's."""
    from fixture_bench.scripted.common import episode_limit, noise_and_timing

    env = make(**override)
    assert noise_and_timing(env)["max_episode_steps"] == want == episode_limit(env)
    env.close()
