"""The funnel effect of the peg task's wall, measured with the scripted probe and the no-fixture searches
over 20 seeded episodes at the default noise (the full 40-seed table: ``python -m fixture_bench.benchmarks.funnel``)."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import fixture_bench  # noqa: F401
from fixture_bench.benchmarks.funnel import TARGETS
from fixture_bench.scripted import PEG_POLICIES, observation_extras, run_scripted_episodes
from fixture_bench.tasks import UncertaintyConfig

SEEDS = list(range(2000, 2020))  # not the evidence run's seeds (1000-1039)
NO_FIXTURE_SEARCHES = ("press_line", "press_line_jiggle", "press_wiggle", "press_spiral")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def env():
    e = gym.make("FixturePegInsertion-v2", fixture="optimal", obs_mode="state_dict", sim_backend="physx_cpu",
                 render_backend="cpu")
    yield e
    e.close()


@pytest.fixture(scope="module")
def rates(env):
    """Success rates of the probe under each fixture mode and of each search without a fixture (run once)."""
    out = {}
    for mode in ("optimal", "none", "blocking"):
        r = run_scripted_episodes(env, PEG_POLICIES["wall_probe"](num_envs=1), SEEDS, fixture=mode)
        out[("wall_probe", mode)] = float(r["success_once"].mean())
    for name in NO_FIXTURE_SEARCHES:
        r = run_scripted_episodes(env, PEG_POLICIES[name](num_envs=1), SEEDS, fixture="none")
        out[(name, "none")] = float(r["success_once"].mean())
    return out


def test_probe_succeeds_with_the_optimal_wall(rates):
    assert rates[("wall_probe", "optimal")] >= TARGETS["probe_optimal_min"], rates


def test_probe_fails_without_a_wall(rates):
    assert rates[("wall_probe", "none")] <= TARGETS["probe_none_max"], rates


def test_blocking_wall_makes_insertion_impossible(rates):
    assert rates[("wall_probe", "blocking")] == 0.0, rates


def test_best_no_fixture_search_stays_under_its_bound(rates):
    """Issue 2's bar for the searches themselves: none of the no-fixture strategies inserts more than 0.30 of the
    time (a search that found the hole reliably would leave the wall nothing to funnel)."""
    best = max(NO_FIXTURE_SEARCHES, key=lambda n: rates[(n, "none")])
    assert rates[(best, "none")] <= TARGETS["best_search_none_max"], (best, rates)


def test_wall_beats_the_best_no_fixture_search(rates):
    """Issue 2's bar for the funnel effect: the probe with the optimal wall beats the best no-fixture search by
    at least 0.4 (the searches drag the peg over the box top, which tilts it in the grasp, and a tilted peg
    jams in the 0.3 mm bore; the probe hovers into the wall and arrives upright)."""
    best = max(rates[(n, "none")] for n in NO_FIXTURE_SEARCHES)
    assert rates[("wall_probe", "optimal")] - best >= TARGETS["probe_minus_best_search_min"], rates


def test_wall_leaves_the_hole_open_to_a_straight_descent():
    """With no noise (the oracle estimate), a straight descent onto the hole inserts every time, with the optimal
    wall as without: the wall covers none of the hole's mouth."""
    oracle = gym.make("FixturePegInsertion-v2", fixture="optimal", obs_mode="state_dict", sim_backend="physx_cpu",
                      render_backend="cpu", uncertainty=UncertaintyConfig.oracle())
    try:
        for mode in ("optimal", "none"):
            r = run_scripted_episodes(oracle, PEG_POLICIES["descend"](num_envs=1), SEEDS[:10], fixture=mode)
            assert r["success_once"].all(), (mode, r)
    finally:
        oracle.close()


def _descend_with_the_wall(env, seed: int) -> tuple[bool, float]:
    """The naive descent on one seed with the optimal wall: whether it inserted, and the peak peg-wall contact force (N)."""
    u = env.unwrapped
    policy = PEG_POLICIES["descend"](num_envs=1)
    env.reset(seed=seed, options={"fixture": "optimal"})
    policy.reset()
    peak, success = 0.0, False
    for _ in range(env.spec.max_episode_steps or 100):
        _, _, terminated, _, info = env.step(policy(observation_extras(u)))
        force = u.scene.get_pairwise_contact_forces(u.peg, u.fixture)
        peak = max(peak, float(torch.linalg.norm(force, dim=-1).max()))
        success = success or bool(info["success"][0])
        if bool(terminated[0]):
            break
    return success, peak


def test_wall_does_not_obstruct_a_descent_onto_the_estimate(env):
    """Wherever the naive descent onto the noisy estimate inserts without the wall, the same seed's descent with
    the optimal wall inserts too, or fails without ever touching the wall: the wall takes nothing from that
    descent. (Rates alone cannot show this: one more body in the scene changes PhysX's solver order at float
    precision, and in the 0.3 mm bore that flips single outcomes either way.)"""
    without = run_scripted_episodes(env, PEG_POLICIES["descend"](num_envs=1), SEEDS, fixture="none")
    inserted = [s for s, ok in zip(SEEDS, without["success_once"]) if ok]
    assert inserted, "the noisy descent never inserted: pick other seeds"
    for seed in inserted:
        success, peak = _descend_with_the_wall(env, seed)
        assert success or peak == 0.0, f"seed {seed}: inserted without the wall, failed with it after pressing on it with up to {peak:.3f} N"


DESCENT_BOUND_SEEDS = list(range(2020, 2060))  # 40 seeds, as in each funnel evidence run, none of them SEEDS
# each of the funnel evidence's 40-seed runs lost at most 1 seed whose descent had inserted without the wall
DESCENT_SEEDS_LOST_TO_THE_WALL_MAX = 1


def test_wall_costs_the_descent_at_most_one_seed_in_forty():
    """The bound on how many seeds may fail with the wall: of 40 seeds, at most ``DESCENT_SEEDS_LOST_TO_THE_WALL_MAX``
    whose naive descent inserts without the wall fail with it, contact or not (the per-seed check above lets any
    number fail that never touch the wall); so the rate with the wall is at most that many seeds below the rate
    without. A fresh env: an outcome in the 0.3 mm bore depends on the episodes the env ran
    before, and this test must not depend on which tests ran first."""
    e = gym.make("FixturePegInsertion-v2", fixture="optimal", obs_mode="state_dict", sim_backend="physx_cpu",
                 render_backend="cpu")
    try:
        runs = {mode: run_scripted_episodes(e, PEG_POLICIES["descend"](num_envs=1), DESCENT_BOUND_SEEDS, fixture=mode)
                for mode in ("none", "optimal")}
    finally:
        e.close()
    ok = {mode: {s for s, won in zip(DESCENT_BOUND_SEEDS, r["success_once"]) if won} for mode, r in runs.items()}
    lost = sorted(ok["none"] - ok["optimal"])
    assert len(lost) <= DESCENT_SEEDS_LOST_TO_THE_WALL_MAX, (
        f"{len(lost)} of the {len(ok['none'])} seeds whose descent inserted without the wall failed with it: {lost}")


@pytest.mark.parametrize("fields,match", [
    (dict(probe="no_such_probe"), "unknown --probe 'no_such_probe'; allowed: .*face_stop_probe"),
    (dict(probe="face_stop_probe", accumulated_target_policies=True), "needs --control-mode one of"),
    (dict(env_id="FixtureWrench-v1", probe="turn_about_estimate", searches=("engage_estimate_turn",),
          accumulated_target_policies=True, control_mode="pd_ee_impedance_pose_held"),
     "--probe 'turn_about_estimate' has no version written for the accumulated target"),
], ids=["unknown-probe", "probe-and-accumulated-without-an-impedance-mode", "probe-without-a-version-and-accumulated"])
def test_a_bad_probe_is_refused_before_any_episode(fields, match):
    from fixture_bench.benchmarks.funnel import EvidenceConfig

    with pytest.raises(ValueError, match=match):
        EvidenceConfig(**{"env_id": "FixtureShallowInsertion-v1", **fields})


def test_the_probe_flag_replaces_the_plans_probe_and_drops_its_extra_runs():
    from fixture_bench.benchmarks.funnel import EvidenceConfig, policy_set
    from fixture_bench.scripted import funnel_plan

    cfg = EvidenceConfig(env_id="FixtureShallowInsertion-v1", probe="face_stop_probe", searches=("face_wall_search",))
    assert policy_set(cfg, funnel_plan(cfg.env_id), cfg.searches) == ("face_stop_probe", ("face_wall_search",), ())
