"""The harness: statistics against hand-computed values, card protocol fields and their errors, evaluate_policy on
a trivial policy, the scripted probe through the harness, and tiny SAC / PPO runs through train -> evaluate ->
leaderboard as subprocesses, asserting on the files they produce."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fixture_bench.cards import Profile, load_card, load_card_file
from fixture_bench.harness import stats
from fixture_bench.results.store import card_sha256, validate_harness_result as validate_result

pytestmark = pytest.mark.timeout(300)
REPO = Path(__file__).resolve().parents[1]
PEG_CARD = REPO / "tasks" / "peg_insertion.toml"
TINY = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"


def _tiny_card(tmp_path: Path) -> Path:
    """The peg card plus a ``tiny`` profile (2 episodes per checkpoint), under the card's own name."""
    d = tmp_path / "cards"
    d.mkdir()
    p = d / "peg_insertion.toml"
    p.write_text(PEG_CARD.read_text() + TINY)
    return p


# --------------------------------------------------------------------------------------------- #
# Statistics (no simulator)
# --------------------------------------------------------------------------------------------- #
def test_bootstrap_cis_do_not_depend_on_the_global_rng():
    """rliable's bootstrap also draws from numpy's global RNG: each statistic seeds it for itself and restores it, so a
    table is the same whatever ran before it (these scores gave a lower bound of 0.11 or 0.22 before)."""
    import numpy as np

    x, y = [0.8, 0.7, 0.45], [0.65, 0.2, 0.75]
    got = set()
    for s in range(6):
        np.random.seed(s)
        got.add((stats.probability_of_improvement(x, y), stats.mean_ci(x), stats.iqm_ci(x + y)))
    assert len(got) == 1, got
    np.random.seed(7)
    before = np.random.get_state()[1].copy()
    stats.mean_ci(x)
    assert (np.random.get_state()[1] == before).all(), "the global RNG must be restored"


def test_stats_against_hand_computed_values():
    # mean of three seeds; the percentile bootstrap's extremes: all three draws the lowest (or highest) seed has
    # probability 1/27 = 3.7% > 2.5%, so the 95% CI is exactly [min, max]
    m, ci = stats.mean_ci([0.2, 0.4, 0.6])
    assert m == pytest.approx(0.4) and ci == pytest.approx((0.2, 0.6))
    # two seeds: the bootstrap mean is 0 (p 1/4), 0.5 (1/2) or 1 (1/4): CI [0, 1]
    m, ci = stats.mean_ci([0.0, 1.0])
    assert m == pytest.approx(0.5) and ci == pytest.approx((0.0, 1.0))
    # one seed: no spread to resample
    m, ci = stats.mean_ci([0.7])
    assert m == pytest.approx(0.7) and ci == pytest.approx((0.7, 0.7))
    # IQM of 0..7: the middle half 2, 3, 4, 5
    assert stats.iqm_ci([0, 1, 2, 3, 4, 5, 6, 7])[0] == pytest.approx(3.5)
    assert stats.iqm_ci([0.1, 0.2, 0.3, 0.4]) is None  # fewer than 5 seeds
    # P(X > Y): of the 9 pairs, 1>0; 2>0 and two ties (1/2 each); 3 beats all three: (1 + 2 + 3) / 9
    p, pci = stats.probability_of_improvement([1, 2, 3], [0, 2, 2])
    assert p == pytest.approx(6 / 9) and pci[0] <= p <= pci[1]
    assert stats.probability_of_improvement([1.0, 1.0], [0.0, 0.0])[0] == 1.0
    # learning speed
    curve = [(2000, 0.0), (4000, 0.15), (6000, 0.2), (8000, 0.6)]
    assert stats.steps_to_threshold(curve) == 6000
    assert stats.steps_to_threshold([(2000, 0.1)]) is None
    assert stats.mean_curve([[(1, 0.0), (2, 0.5)], [(1, 0.2), (2, 1.0), (3, 1.0)]]) == [(1, 0.1, 0.0, 0.2), (2, 0.75, 0.5, 1.0)]
    assert stats.speedup(5000, 40000, 40000) == (8.0, "8")
    assert stats.speedup(5000, None, 40000) == (8.0, ">= 8")
    with pytest.raises(ValueError, match="finite"):
        stats.mean_ci([float("nan")])


def _curve_result(seed: int, condition: str, values: list[float], step: int = 2000, **over) -> dict:
    return {"task": "peg_insertion", "env_id": "FixturePegInsertion-v2", "learner": "sac", "profile": "quick",
            "metric": "success_once", "reward_mode": "sparse", "seed": seed, "condition": condition,
            "curve": [{"step": step * (i + 1), "success_once": v} for i, v in enumerate(values)], **over}


SYNTHETIC_FINALS = {"optimal": [0.95, 0.15, 0.8, 0.3, 0.45], "none": [0.1, 0.0, 0.2, 0.05, 0.1]}
"""Final success rates of seeds 0-4 per condition (the seeds out of order, as a results folder lists them)."""


def _synthetic_result(seed: int, condition: str, final: float) -> dict:
    """A complete harness result whose curve rises linearly to ``final`` at 6k steps (20 episodes per checkpoint)."""
    rows = []
    for step, frac in ((2000, 0.0), (4000, 0.5), (6000, 1.0)):
        rate = frac * final
        k = round(rate * 20)
        rows.append({"step": step, "episodes": 20, "success_once": rate, "success_at_end": rate / 2,
                     "episode_success_once": [True] * k + [False] * (20 - k)})
    last = rows[-1]
    return {"schema": "fixture_bench.harness_result/1", "task": "peg_insertion", "env_id": "FixturePegInsertion-v2",
            "learner": "sac", "condition": condition, "profile": "quick", "seed": seed, "metric": "success_once",
            "reward_mode": "sparse", "env_steps": 6000, "finished": False, "curve": rows, "cross_evaluation": {},
            "final": {"step": 6000, "success_once": last["success_once"], "success_at_end": last["success_at_end"],
                      "episodes": 20},
            "wall_time_s": 100.0 + seed, "training": None,
            "provenance": {"commit": "0123456789abcdef0123456789abcdef01234567", "dirty": False, "hardware": "test-cpu"}}


def _percentile_bootstrap_of_the_mean(scores: list[float]) -> tuple[float, float]:
    """rliable's stratified bootstrap of a (seeds, 1) score matrix, written out: each replication draws the seeds
    with replacement (``np.random.choice`` on the global RNG, seeded as ``stats`` seeds it); the 2.5 and 97.5
    percentiles of the replications' means."""
    a = np.asarray(scores)
    state = np.random.get_state()
    np.random.seed(0)
    try:
        means = [a[np.random.choice(len(a), (len(a), 1), replace=True)].mean() for _ in range(stats.BOOTSTRAP_REPS)]
    finally:
        np.random.set_state(state)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def test_leaderboard_mean_and_ci_over_several_seeds_against_a_hand_computation(tmp_path):
    """Five seeds per condition with known final rates, through the generator: the table's mean, bootstrap CI, IQM,
    P(optimal > none), steps to 20%, speed-up and k/5 trials are the ones computed here without the generator."""
    from fixture_bench.harness.leaderboard import regenerate
    from fixture_bench.io import atomic_write_json

    card = load_card("peg_insertion")
    res, out = tmp_path / "results", tmp_path / "board"
    for cond, finals in SYNTHETIC_FINALS.items():
        for seed, v in enumerate(finals):
            atomic_write_json(res / "peg_insertion" / f"sac__{cond}__quick__seed{seed}.json", _synthetic_result(seed, cond, v))
    regenerate(res, out, (card,))
    board = json.loads((out / "peg_insertion.json").read_text())
    entries = {e["condition"]: e for e in board["entries"]}
    assert [e["condition"] for e in board["entries"]] == ["none", "optimal"]  # the card's condition order
    readme = (out / "README.md").read_text()

    hand = {}
    for cond, finals in SYNTHETIC_FINALS.items():
        e = entries[cond]
        mean = sum(finals) / len(finals)
        lo, hi = _percentile_bootstrap_of_the_mean(finals)
        assert e["mean"] == pytest.approx(mean, abs=1e-12)
        assert e["ci95"] == pytest.approx([lo, hi], abs=1e-12)
        assert lo <= mean <= hi and min(finals) <= lo < hi <= max(finals)
        assert (e["seeds"], e["finished"], e["env_steps"], e["wall_time_s"]) == (5, False, 6000, 510.0)
        assert (e["commit"], e["hardware"], e["learner_settings"]) == ("0123456789ab", "test-cpu", "-")
        middle = sorted(finals)[1:4]  # the interquartile mean of 5 drops one seed at each end
        iqm = sum(middle) / 3
        ks = ", ".join(f"{min(round(v * 20), 5)}/5" for v in finals)  # the first 5 episodes: the successes come first
        row = (f"| sac | {cond} | quick | {mean:.2f} [{lo:.2f}, {hi:.2f}] | {iqm:.2f} [")
        assert row in readme, f"no row starting {row!r} in the README"
        assert f"| sac | {cond} | quick | {ks} |" in readme
        hand[cond] = (mean, lo, hi)
    # the seed-mean curve is 0, mean / 2, mean: optimal reaches 0.2 at 4k, none (0.09 at most) never
    assert (entries["optimal"]["steps_to_20pct"], entries["none"]["steps_to_20pct"]) == (4000, None)
    # P(optimal > none) over the 25 pairs of seeds, ties counting one half
    opt, no = SYNTHETIC_FINALS["optimal"], SYNTHETIC_FINALS["none"]
    p = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a in opt for b in no) / 25
    assert p == pytest.approx(24 / 25)
    (m_o, lo_o, hi_o), (m_n, lo_n, hi_n) = hand["optimal"], hand["none"]
    effect = (f"| sac | quick | {m_o:.2f} [{lo_o:.2f}, {hi_o:.2f}] | {m_n:.2f} [{lo_n:.2f}, {hi_n:.2f}] | {p:.2f} [")
    assert effect in readme, f"no effect row starting {effect!r}"
    assert f"| 4000 | – | >= {40000 / 4000:.3g} |" in readme  # no fixture never reached 20% in the 40k budget


@pytest.mark.parametrize("finals", [[0.1, 0.4, 0.35], [0.0, 0.05, 0.9, 0.5, 0.5], [0.3, 0.3]],
                         ids=["three-seeds", "five-seeds", "two-equal-seeds"])
def test_curve_band_is_the_bootstrap_ci_of_each_step(finals):
    """The figures' band at each step agrees with rliable's CI of that step's seed values (``stats.mean_ci``) to
    within the bootstraps' Monte-Carlo error, and is the same on every call (a fixed generator)."""
    curves = [[(1000, v / 2), (2000, v)] for v in finals]
    band = stats.mean_curve_ci(curves)
    assert band == stats.mean_curve_ci(curves)
    for step, mean, lo, hi in band:
        vals = [dict(c)[step] for c in curves]
        m, (rlo, rhi) = stats.mean_ci(vals)
        assert mean == pytest.approx(m, abs=1e-12) and lo <= mean <= hi
        assert (lo, hi) == pytest.approx((rlo, rhi), abs=0.02)
    assert stats.mean_curve_ci([[(0, 0.4), (500, 0.6)]]) == [(0, 0.4, 0.4, 0.4), (500, 0.6, 0.6, 0.6)]
    with pytest.raises(ValueError, match="finite"):
        stats.mean_curve_ci([[(0, float("nan"))]])


def test_one_seed_rows_show_a_wilson_interval_and_the_tables_leave_provenance_to_the_json(tmp_path):
    """A one-seed row's interval is the Wilson interval over its episodes, marked, in the table and the JSON; a
    several-seed row keeps its bootstrap CI (no Wilson field); commit and hardware are in the JSON, not the table."""
    from fixture_bench.harness.stats import wilson_interval
    from fixture_bench.harness.leaderboard import regenerate
    from fixture_bench.io import atomic_write_json

    res, out = tmp_path / "results", tmp_path / "board"
    atomic_write_json(res / "peg_insertion" / "sac__optimal__quick__seed0.json", _synthetic_result(0, "optimal", 0.8))
    for seed, v in enumerate(SYNTHETIC_FINALS["none"]):
        atomic_write_json(res / "peg_insertion" / f"sac__none__quick__seed{seed}.json", _synthetic_result(seed, "none", v))
    regenerate(res, out, (load_card("peg_insertion"),))
    entries = {e["condition"]: e for e in json.loads((out / "peg_insertion.json").read_text())["entries"]}
    lo, hi = wilson_interval(16, 20)
    assert entries["optimal"]["wilson95_over_episodes"] == pytest.approx([lo, hi])
    assert entries["optimal"]["ci95"] == pytest.approx([0.8, 0.8])  # the seeds' CI is kept as it is
    assert entries["none"]["wilson95_over_episodes"] is None
    assert (entries["optimal"]["commit"], entries["optimal"]["hardware"]) == ("0123456789ab", "test-cpu")
    readme = (out / "README.md").read_text()
    assert f"| sac | optimal | quick | 0.80 [{lo:.2f}, {hi:.2f}] (Wilson, 1 seed) |" in readme
    header = next(line for line in readme.splitlines() if line.startswith("| learner | condition | profile |"))
    assert "commit" not in header and "hardware" not in header and "env ID" in header
    assert "0123456789ab" not in readme and "peg_insertion.json" in readme
    assert (out / "peg_insertion_curves.png").stat().st_size > 5000


@pytest.mark.parametrize("entry, cell", [
    ({"mean": 0.5, "ci95": [0.4, 0.6], "seeds": 3, "wilson95_over_episodes": None}, "0.50 [0.40, 0.60]"),
    ({"mean": 0.8, "ci95": [0.8, 0.8], "seeds": 1, "wilson95_over_episodes": [0.58, 0.92]},
     "0.80 [0.58, 0.92] (Wilson, 1 seed)"),
    ({"mean": 1.0, "ci95": [1.0, 1.0], "seeds": 1, "wilson95_over_episodes": None}, "1.00 (1 seed, no interval)"),
], ids=["seeds-bootstrap", "one-seed-wilson", "one-seed-continuous-metric"])
def test_interval_cell(entry, cell):
    from fixture_bench.harness.leaderboard import _ci_cell

    assert _ci_cell(entry) == cell


def test_fixture_speedup_over_longer_runs_without_the_fixture(load_script):
    mod = load_script("fixture_speedup")
    # with the fixture the seed mean first reaches 0.2 at 6k; without, the seeds ran to 10k and 8k: the bound is
    # over the steps both evaluated (8k), not over the longer one
    fx = [_curve_result(0, "optimal", [0.0, 0.1, 0.3, 0.5]), _curve_result(1, "optimal", [0.0, 0.2, 0.1, 0.6])]
    no = [_curve_result(0, "none", [0.0, 0.1, 0.0, 0.15, 0.1]), _curve_result(1, "none", [0.0, 0.2, 0.0, 0.2])]
    out = mod.fixture_speedup(fx, no)
    assert (out["steps_with"], out["steps_without"], out["horizon_without"]) == (6000, None, 8000)
    assert out["max_mean_without"] == pytest.approx(0.175) and out["text"] == f">= {8000 / 6000:.3g}"
    # without the fixture reaching it too: a plain ratio
    no[1]["curve"][3]["success_once"] = 0.3
    assert mod.fixture_speedup(fx, no)["text"] == f"{8000 / 6000:.3g}"
    with pytest.raises(ValueError, match="learner"):
        mod.fixture_speedup(fx, [_curve_result(0, "none", [0.0], learner="ppo")])
    with pytest.raises(ValueError, match=r"seed\(s\) \[0\] more than once"):
        mod.fixture_speedup(fx, [no[0], no[0]])
    with pytest.raises(ValueError, match="mixes conditions"):
        mod.fixture_speedup(fx, [no[0], _curve_result(1, "suboptimal", [0.0])])
    # on the committed 40k peg runs it gives the leaderboard's bound
    res = Path(__file__).resolve().parents[1] / "leaderboards" / "results" / "peg_insertion"
    load = lambda cond: [json.loads((res / f"sac__{cond}__quick__seed{k}.json").read_text()) for k in (0, 1, 2)]  # noqa: E731
    board = json.loads((res.parents[1] / "peg_insertion.json").read_text())
    entry = {e["condition"]: e for e in board["entries"] if (e["learner"], e["profile"]) == ("sac", "quick")}
    out = mod.fixture_speedup(load("optimal"), load("none"))
    assert (out["steps_with"], out["steps_without"]) == (entry["optimal"]["steps_to_20pct"], entry["none"]["steps_to_20pct"])
    assert out["horizon_without"] == 40000


def test_profiles_pick_checkpoints():
    steps = tuple(range(500, 40001, 500))
    quick = load_card("peg_insertion").profile("quick")
    assert quick.evaluated_steps(steps) == tuple(range(2000, 40001, 2000))
    assert quick.cross_steps(quick.evaluated_steps(steps)) == (40000,)
    paper = load_card("peg_insertion").profile("paper")
    assert paper.evaluated_steps(steps) == steps and paper.evaluation_episodes == 50
    # the last checkpoint is always evaluated, also off the stride
    assert Profile("p", 3, 5, "all").evaluated_steps((1, 2, 3, 4)) == (3, 4)
    with pytest.raises(ValueError, match=r"no profile 'fast'; allowed: paper, quick"):
        load_card("peg_insertion").profile("fast")


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('metric = "success_once"', 'metric = "success"'),
     r"metric='success' is not a harness metric; allowed: success_once"),
    (lambda t: t.replace("training_seeds = [0, 1, 2]", "training_seeds = [0, 10001]"),
     r"training_seeds and evaluation_seeds must be disjoint; both hold \[10001\]"),
    (lambda t: t.replace("training_seeds = [0, 1, 2]\n", ""), r"missing key\(s\) \['training_seeds'\]"),
    (lambda t: t.replace("evaluation_episodes = 20", "evaluation_episodes = 0"),
     r"\[profiles.quick\] evaluation_episodes must be positive, got 0"),
    (lambda t: t.replace("evaluation_episodes = 20", "evaluation_episodes = 900"),
     r"\[profiles.quick\] evaluation_episodes=900 exceeds the 500 evaluation seeds"),
    (lambda t: t.replace('cross_evaluation = "final"', 'cross_evaluation = "last"'),
     r"\[profiles.quick\] cross_evaluation='last'; allowed: all, final"),
    (lambda t: t.replace("checkpoint_stride = 4", "checkpoint_stride = 4\nseeds = 3"),
     r"\[profiles.quick\]: unknown key\(s\) \['seeds'\]"),
    (lambda t: t + "\n[profiles.paper]\ncheckpoint_stride = 1\nevaluation_episodes = 5\ncross_evaluation = 'all'\n",
     r"\[profiles.paper\]: the 'paper' profile is derived from \[protocol\]"),
    (lambda t: t.replace("start = 10000", f"start = {2**30}"), r"evaluation_seeds must be below 1073741824"),
])
def test_malformed_protocol_fields_name_the_card_and_field(tmp_path, edit, message):
    text = PEG_CARD.read_text()
    bad = edit(text)
    assert bad != text, "the peg card no longer holds the edited text; update this test"
    path = tmp_path / "bad_card.toml"
    path.write_text(bad)
    with pytest.raises(ValueError, match=message) as err:
        load_card_file(path)
    assert str(path) in str(err.value)


def test_card_learner_settings_reach_the_learner_config_and_learner_args_go_over_them():
    from fixture_bench.harness.train import TrainConfig, learner_config
    from fixture_bench.learners import card_settings

    peg, wrench = load_card("peg_insertion"), load_card("wrench")
    assert card_settings(peg, "sac") == {"utd_ratio": 2.0} and card_settings(peg, "ppo") == {}
    assert learner_config(TrainConfig(task="peg_insertion"), peg).utd_ratio == 2.0
    over = learner_config(TrainConfig(task="peg_insertion", learner_args="--utd-ratio 1.0 --batch-size 128"), peg)
    assert (over.utd_ratio, over.batch_size) == (1.0, 128)
    assert learner_config(TrainConfig(task="wrench"), wrench).utd_ratio == 0.5  # no [learners.sac]: the default


@pytest.mark.parametrize("settings, message", [
    ("[learners.sac]\nutd_ratioo = 2.0\n", r"\[learners.sac\] utd_ratioo is not a setting of SACConfig"),
    ("[learners.sac]\nutd_ratio = \"fast\"\n", r"\[learners.sac\] utd_ratio='fast': expected a value like the default 0.5"),
    ("[learners.sac]\nutd_ratio = -1.0\n", r"\[learners.sac\]: utd_ratio must be > 0, got -1.0"),
    ("[learners.sac]\ntotal_timesteps = 10\n", r"\[learners.sac\] total_timesteps is not a setting of SACConfig"),
    ("[learners.dqn]\nlr = 1.0\n", r"\[learners\] names unknown learner\(s\) \['dqn'\]"),
])
def test_malformed_learner_settings_name_the_card_and_field(tmp_path, settings, message):
    from fixture_bench.learners import card_settings

    text = PEG_CARD.read_text()
    assert "[learners.sac]\nutd_ratio = 2.0\n" in text, "the peg card no longer sets SAC's utd_ratio; update this test"
    path = tmp_path / "bad_card.toml"
    path.write_text(text.replace("[learners.sac]\nutd_ratio = 2.0\n", settings))
    card = load_card_file(path)  # the card layer checks structure only; the learner's fields are checked here:
    with pytest.raises(ValueError, match=message) as err:
        card_settings(card, "sac")
    assert str(path) in str(err.value)


def test_learner_settings_must_be_tables_of_values(tmp_path):
    path = tmp_path / "bad_card.toml"
    path.write_text(PEG_CARD.read_text().replace("[learners.sac]\nutd_ratio = 2.0\n", "[learners]\nsac = 2.0\n"))
    with pytest.raises(ValueError, match=r"learners.sac must be a table of the learner's config fields, got 2.0"):
        load_card_file(path)


# --------------------------------------------------------------------------------------------- #
# evaluate_policy and the probe (simulator, CPU)
# --------------------------------------------------------------------------------------------- #
def test_evaluate_policy_on_a_trivial_policy_writes_a_valid_result(tmp_path):
    from fixture_bench.harness import evaluate_policy

    card = load_card_file(_tiny_card(tmp_path))

    def still(obs):  # batched obs -> batched zero actions: the hand holds the peg above the box
        return torch.zeros(obs.shape[0], 3)

    res_dir = tmp_path / "results"
    result, path = evaluate_policy(still, card, "suboptimal", learner="still", seed=0, profile="tiny",
                                   num_envs=1, results_dir=res_dir)
    assert path == res_dir / "peg_insertion" / "still__suboptimal__tiny__seed0.json"
    on_disk = json.loads(path.read_text())
    assert on_disk == json.loads(json.dumps(result))
    validate_result(on_disk, str(path))
    assert (on_disk["learner"], on_disk["condition"], on_disk["profile"], on_disk["seed"]) == ("still", "suboptimal", "tiny", 0)
    assert on_disk["metric"] == "success_once" and on_disk["env_steps"] == 0 and on_disk["cross_evaluation"] == {}
    (row,) = on_disk["curve"]
    assert row["episodes"] == 2 and row["success_once"] == 0.0 and row["episode_success_once"] == [0, 0]
    assert row["return_mean"] <= 0.0  # sparse reward: nothing above 0 without a success
    assert on_disk["final"]["success_once"] == 0.0
    prov = on_disk["provenance"]
    assert prov["card_sha256"] == card_sha256(card) and prov["hardware"].startswith("cpu-")
    assert prov["packages"]["mani-skill"] == "3.0.1" and prov["machine"]["cpu_count"] >= 1
    assert on_disk["evaluation"]["ignore_terminations"] is True and on_disk["evaluation"]["first_evaluation_seed"] == 10000
    # an existing result is not overwritten (the refusal comes before any simulation)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        evaluate_policy(still, card, "suboptimal", learner="still", seed=0, profile="tiny", num_envs=1, results_dir=res_dir)
    assert path.read_bytes() == before
    with pytest.raises(ValueError, match="no condition 'optimum'"):
        evaluate_policy(still, card, "optimum", learner="still", seed=0, profile="tiny", num_envs=1)


@pytest.mark.parametrize("card_name", ["peg_insertion", "wrench"])
def test_probe_through_the_harness_matches_its_own_episode_runner(card_name, tmp_path):
    """The probe reading the flat state vector acts as it does reading the env's named extras; a card whose metric
    needs an info entry (the wrench's turning rate: the bolt's angle at the end) gets it from the last step."""
    import gymnasium as gym

    from fixture_bench.harness import Evaluator, ProbePolicy
    from fixture_bench.scripted import scripted_policies
    from fixture_bench.scripted import run_scripted_episodes
    from fixture_bench.tasks.wrench import SUCCESS_ANGLE_DEG, turning_rate

    card = load_card(card_name)
    with Evaluator(card, "optimal", num_envs=2) as ev:
        got = ev.run(ProbePolicy(card, "optimal", 2), 2)
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   max_episode_steps=card.max_episode_steps, **card.condition_kwargs("optimal"))
    try:
        ref = run_scripted_episodes(env, scripted_policies()[card.scripted_probe](num_envs=1), card.evaluation_seeds[:2])
    finally:
        env.close()
    assert got.seeds == card.evaluation_seeds[:2]
    assert list(got.success_once) == ref["success_once"].tolist()
    assert list(got.success_at_end) == ref["success_at_end"].tolist()
    row = got.summary(0)
    assert 0.0 <= row[card.metric] <= 1.0
    if card.metric == "turning_rate":
        angles = got.final_info["bolt_angle_deg"]
        assert len(angles) == 2 and row["episode_final_bolt_angle_deg"] == [round(a, 4) for a in angles]
        assert row["turning_rate"] == turning_rate(angles)
        # the last step's angle is the one its success was judged on
        assert [a >= SUCCESS_ANGLE_DEG for a in angles] == list(got.success_at_end)
    else:
        assert got.final_info == {} and "turning_rate" not in row


# --------------------------------------------------------------------------------------------- #
# train -> evaluate -> leaderboard, as a user runs them
# --------------------------------------------------------------------------------------------- #
LEARNER_ARGS = {"sac": "--learning-starts 100 --batch-size 64", "ppo": "--num-steps 100 --num-minibatches 2 --update-epochs 2"}


def _fb(*args: str, timeout: int = 240) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("fixture-bench")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("learner, condition", [("sac", "optimal"), ("ppo", "none")])
def test_tiny_run_through_train_evaluate_leaderboard(learner, condition, tmp_path):
    """SAC with the optimal fixture (cross-evaluated in the other two conditions), PPO without one."""
    card_path = _tiny_card(tmp_path)
    res, runs, out = tmp_path / "results", tmp_path / "runs", tmp_path / "board"
    out.mkdir()
    common = ["--task", str(card_path), "--learner", learner, "--condition", condition, "--seed", "1",
              "--profile", "tiny", "--results-dir", str(res), "--eval-num-envs", "1"]
    train = _fb("train", *common, "--runs-dir", str(runs), "--training-steps", "400", "--checkpoint-interval-steps", "200",
                "--learner-args", LEARNER_ARGS[learner], "--no-evaluate")
    assert train.returncode == 0, train.stdout[-2000:] + train.stderr[-3000:]
    run_dir = runs / f"peg_insertion__{learner}__{condition}__seed1"
    assert sorted(p.name for p in (run_dir / "checkpoints").glob("*.pt")) == ["step_00000200.pt", "step_00000400.pt"]
    assert not res.exists(), "--no-evaluate wrote a result"

    ev = _fb("evaluate", *common, "--run-dir", str(run_dir))
    assert ev.returncode == 0, ev.stdout[-2000:] + ev.stderr[-3000:]
    path = res / "peg_insertion" / f"{learner}__{condition}__tiny__seed1.json"
    r = json.loads(path.read_text())
    validate_result(r, str(path))
    assert (r["learner"], r["condition"], r["seed"], r["env_steps"], r["finished"]) == (learner, condition, 1, 400, False)
    assert [row["step"] for row in r["curve"]] == [200, 400] and all(row["episodes"] == 2 for row in r["curve"])
    if condition == "optimal":
        assert sorted(r["cross_evaluation"]) == ["none", "suboptimal"]
        assert all([row["step"] for row in rows] == [400] for rows in r["cross_evaluation"].values())
    else:
        assert r["cross_evaluation"] == {}
    cfg = r["training"]["config"]
    assert (cfg["algo"], cfg["total_timesteps"], cfg["checkpoint_interval_steps"], cfg["fixture"]) == (learner, 400, 200, condition)
    assert cfg["env_kwargs"] == {"max_episode_steps": 100} and r["training"]["budget_steps"] == 40000
    assert r["training_wall_time_s"] > 0 and r["wall_time_s"] >= r["training_wall_time_s"]
    # the evaluation's scalars sit in the run's TensorBoard log beside training's, at each checkpoint's step
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"eval/success_once", "eval/metric", "eval/steps_to_20pct"} <= tags and "train/steps_per_s" in tags
    assert [(e.step, e.value) for e in acc.Scalars("eval/success_once")] == \
        [(row["step"], pytest.approx(row["success_once"])) for row in r["curve"]]
    assert [e.value for e in acc.Scalars("eval/metric")] == [pytest.approx(row["success_once"]) for row in r["curve"]]
    reached = [row["step"] for row in r["curve"] if row["success_once"] >= 0.2]
    for e in acc.Scalars("eval/steps_to_20pct"):  # NaN until the curve reaches 20%, then the first step that did
        first = min((s for s in reached if s <= e.step), default=None)
        assert math.isnan(e.value) if first is None else e.value == first

    if learner == "sac":  # (once: a subprocess costs seconds) the result exists: train refuses before any work
        before = path.read_bytes()
        again = _fb("train", *common, "--runs-dir", str(tmp_path / "runs2"), "--training-steps", "400",
                    "--checkpoint-interval-steps", "200", "--learner-args", LEARNER_ARGS[learner])
        assert again.returncode != 0 and "refusing to overwrite the existing result file" in again.stderr
        assert not (tmp_path / "runs2").exists() and path.read_bytes() == before

    # the run records the checkout's state: from a checkout with uncommitted code the table refuses it unless told
    dirty = bool(r["provenance"]["dirty"])
    if dirty:
        refused = _fb("leaderboard", "--results-dir", str(res), "--out-dir", str(out), "--cards", str(card_path))
        assert refused.returncode == 2 and "ran from a checkout with uncommitted code" in refused.stderr
    lb = _fb("leaderboard", "--results-dir", str(res), "--out-dir", str(out), "--cards", str(card_path),
             *(["--accept-dirty"] if dirty else []))
    assert lb.returncode == 0, lb.stderr[-3000:]
    board = json.loads((out / "peg_insertion.json").read_text())
    assert set(board) == {"task", "env_id", "entries"} and board["env_id"] == "FixturePegInsertion-v2"
    (e,) = board["entries"]
    assert set(e) == {"learner", "condition", "profile", "metric", "mean", "ci95", "seeds", "finished", "env_steps",
                      "steps_to_20pct", "wall_time_s", "commit", "hardware", "learner_settings", "env_id",
                      "first_evaluation_seed", "wilson95_over_episodes"}
    assert e["env_id"] == "FixturePegInsertion-v2" and e["first_evaluation_seed"] == "10000"
    # the run's settings that differ from the learner's defaults: --learner-args, and the card's utd_ratio for SAC
    want = {"sac": {"batch_size=64", "learning_starts=100", "utd_ratio=2.0"},
            "ppo": {"num_steps=100", "num_minibatches=2", "update_epochs=2"}}[learner]
    assert set(e["learner_settings"].split(", ")) == want
    assert (e["learner"], e["condition"], e["profile"], e["metric"], e["seeds"], e["finished"], e["env_steps"]) == \
        (learner, condition, "tiny", "success_once", 1, False, 400)
    assert e["mean"] == pytest.approx(r["final"]["success_once"]) and e["ci95"] == pytest.approx([e["mean"]] * 2)
    assert e["wall_time_s"] == pytest.approx(r["wall_time_s"], abs=0.1)
    assert e["commit"].endswith(" (dirty, accepted)") == dirty
    readme = (out / "README.md").read_text()
    assert f"| {learner} | {condition} | tiny | {e['mean']:.2f} [" in readme
    assert ("Cross-evaluation" in readme) == (condition == "optimal")
    assert (out / "peg_insertion_curves.png").stat().st_size > 5000


def test_leaderboard_takes_carried_results_and_refuses_other_versions(tmp_path):
    """The peg card carries v1's sparse results (v2 changed the dense reward only): a v1 sparse result joins the v2
    board, a v1 dense one or another task's is refused with the file named."""
    from fixture_bench.harness.leaderboard import standing_results

    card = load_card("peg_insertion")
    ok = [(tmp_path / "v2_dense.json", {"env_id": "FixturePegInsertion-v2", "reward_mode": "dense"}),
          (tmp_path / "v1_sparse.json", {"env_id": "FixturePegInsertion-v1", "reward_mode": "sparse"})]
    assert standing_results(card, ok) == ok
    with pytest.raises(ValueError, match=r"v1_dense.json: a result of FixturePegInsertion-v1 with reward_mode='dense'; "
                                         r"card 'peg_insertion' is FixturePegInsertion-v2 and carries results of earlier "
                                         r"versions for: FixturePegInsertion-v1: sparse"):
        standing_results(card, [(tmp_path / "v1_dense.json", {"env_id": "FixturePegInsertion-v1", "reward_mode": "dense"})])
    with pytest.raises(ValueError, match=r"wrench.json: a result of FixtureWrench-v1"):
        standing_results(card, [(tmp_path / "wrench.json", {"env_id": "FixtureWrench-v1", "reward_mode": "sparse"})])
    # reward-free measurements (the funnel's) stand for every carried version
    assert card.result_stands("FixturePegInsertion-v1", None) and not card.result_stands("FixtureWrench-v1", None)
    assert not load_card("wrench").result_stands("FixtureWrench-v0", "sparse")


def test_demos_are_maniskill_trajectories_that_replay(tmp_path):
    out = tmp_path / "demos"
    rec = _fb("demos", "--out-dir", str(out), "--episodes", "2", "--condition", "optimal", timeout=180)
    assert rec.returncode == 0, rec.stderr[-3000:]
    meta = json.loads((out / "probe.json").read_text())
    assert meta["env_info"]["env_id"] == "FixturePegInsertion-v2" and meta["env_info"]["env_kwargs"]["fixture"] == "optimal"
    assert meta["episodes"] and all(ep["success"] for ep in meta["episodes"])  # only successful episodes are kept
    assert all(ep["reset_kwargs"]["seed"] >= 20000 for ep in meta["episodes"])  # not the held-out evaluation seeds
    import h5py

    with h5py.File(out / "probe.h5", "r") as f:
        ep = meta["episodes"][0]
        traj = f[f"traj_{ep['episode_id']}"]
        assert traj["actions"].shape == (ep["elapsed_steps"], 3)
        assert bool(np.asarray(traj["success"])[-1])
    # ManiSkill's own replay tool re-runs the actions from the reset seed and reaches the success again
    replay = subprocess.run(
        [sys.executable, "-c", "import fixture_bench, sys; from mani_skill.trajectory.replay_trajectory import main, "
         "parse_args; main(parse_args(sys.argv[1:]))", "--traj-path", str(out / "probe.h5"), "--count", "1"],
        capture_output=True, text=True, timeout=180)
    assert replay.returncode == 0, replay.stderr[-3000:]
    assert "Replayed 1 episodes, 1/1=100.00% demos saved" in replay.stdout + replay.stderr
    again = _fb("demos", "--out-dir", str(out), "--episodes", "1")
    assert again.returncode == 2 and "refusing to overwrite the existing trajectory" in again.stderr


def test_learner_settings_of_a_result():
    from fixture_bench.harness.leaderboard import learner_settings

    base = {"algo": "sac", "utd_ratio": 0.5, "hidden": [256, 256], "seed": 3, "runs_dir": "runs"}
    assert learner_settings({"training": {"config": base}}) == "default"  # run fields (seed, runs_dir) do not count
    assert learner_settings({"training": {"config": {**base, "utd_ratio": 2.0, "hidden": [64]}}}) == \
        "utd_ratio=2.0, hidden=[64]"
    # a removal result keeps its source run's config, which it continued with
    assert learner_settings({"training": {"from_config": {**base, "gamma": 0.9}}}) == "gamma=0.9"
    assert learner_settings({"learner": "probe", "training": None}) == "-"
    assert learner_settings({"training": {"config": {"algo": "sb3-sac"}}}) == "-"
