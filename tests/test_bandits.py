"""The bandits' ask/tell contract, SmoothedZooming on a small discontinuous function, the landscapes, and the
benchmark's result/table round trip (on a tiny run)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fixture_bench.bandits import ALGORITHMS, SmoothedZooming, UCB1Grid, UniformRandom, Zooming, bandit_from_state
from fixture_bench.bandits.external import hoo_unavailable_reason
from fixture_bench.bandits.landscapes import LANDSCAPES

pytestmark = pytest.mark.timeout(120)

LOW = np.array([-0.05, 0.1, -30.0])
HIGH = np.array([0.05, 0.3, 30.0])
NAMES = [*ALGORITHMS, "hoo"]


def make(name: str, seed: int = 0, horizon: int = 60, low=LOW, high=HIGH, **kw):
    if name == "hoo":
        reason = hoo_unavailable_reason()
        if reason is not None:
            pytest.skip(reason)
        from fixture_bench.bandits.external import PyXABHOO

        return PyXABHOO(low, high, horizon, seed, **kw)
    return ALGORITHMS[name](low, high, horizon, seed, **kw)


def reward_of(a: np.ndarray) -> float:
    """A deterministic step reward over the test box (depends on the action only)."""
    u = (a - LOW) / (HIGH - LOW)
    return float(0.9 if 0.55 <= u[0] <= 0.65 else (0.0 if u[0] < 0.55 else 0.3 * u[1]))


def play(b, rounds: int) -> list[np.ndarray]:
    acts = []
    for _ in range(rounds):
        a = b.select()
        acts.append(a)
        b.update(a, reward_of(a))
    return acts


# --------------------------------------------------------------------------------------------- #
# The contract, for every algorithm
# --------------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("name", NAMES)
def test_actions_inside_box_with_right_shape(name):
    b = make(name)
    for a in play(b, 60):
        assert a.shape == (3,) and a.dtype == np.float64
        assert np.all(a >= LOW) and np.all(a <= HIGH)
    assert b.n_told == 60 and b.n_pending == 0
    with pytest.raises(RuntimeError, match="horizon"):
        b.select()


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_actions_other_seed_differs(name):
    a1 = np.stack(play(make(name, seed=3), 40))
    a2 = np.stack(play(make(name, seed=3), 40))
    np.testing.assert_array_equal(a1, a2)
    if name != "hoo":  # HOO's cell centres depend on the seed only through the split dimensions
        a3 = np.stack(play(make(name, seed=4), 40))
        assert not np.array_equal(a1, a3)


@pytest.mark.parametrize("name", NAMES)
def test_state_round_trip_continues_identically(name):
    b = make(name, seed=5)
    play(b, 25)
    pending = b.select()  # a pending action travels with the state
    state = json.loads(json.dumps(b.state_dict()))  # JSON-serialisable, and survives the trip
    c = make(name, seed=5)
    c.load_state_dict(state)
    b.update(pending, reward_of(pending))
    c.update(pending, reward_of(pending))
    np.testing.assert_array_equal(np.stack(play(b, 20)), np.stack(play(c, 20)))
    d = bandit_from_state(state)  # rebuilt from the state alone
    d.update(pending, reward_of(pending))
    e = make(name, seed=5)
    e.load_state_dict(state)
    e.update(pending, reward_of(pending))
    np.testing.assert_array_equal(np.stack(play(d, 10)), np.stack(play(e, 10)))


@pytest.mark.parametrize("name", NAMES)
def test_bad_arguments_raise_value_error(name):
    if name == "hoo" and hoo_unavailable_reason() is not None:
        pytest.skip(hoo_unavailable_reason())
    cls = ALGORITHMS.get(name)
    if cls is None:
        from fixture_bench.bandits.external import PyXABHOO as cls
    for args, match in [
        ((LOW, LOW, 10, 0), "low must be < high"),
        ((HIGH, LOW, 10, 0), "dimension 0"),
        ((LOW[:2], HIGH, 10, 0), "same shape"),
        ((np.zeros((2, 2)), np.ones((2, 2)), 10, 0), r"shape \(d,\)"),
        (([0.0, np.nan], [1.0, 1.0], 10, 0), "finite"),
        ((LOW, HIGH, 0, 0), "horizon must be an int >= 1"),
        ((LOW, HIGH, 2.5, 0), "horizon"),
        ((LOW, HIGH, 10, -1), "seed"),
    ]:
        with pytest.raises(ValueError, match=match):
            cls(*args)
    with pytest.raises(ValueError, match="reward_range"):
        cls(LOW, HIGH, 10, 0, reward_range=(1.0, 1.0))
    b = make(name)
    a = b.select()
    for action, reward, match in [
        (a, float("nan"), "finite"),
        (a, 1.5, r"outside reward_range \[0.0, 1.0\]"),
        (a, -0.1, "outside reward_range"),
        (a, True, "real number"),
        (a[:2], 0.5, r"shape \(3,\)"),
        (HIGH + 1.0, 0.5, "outside the box"),
        (LOW if not np.allclose(a, LOW) else HIGH, 0.5, "not returned by select"),
    ]:
        with pytest.raises(ValueError, match=match):
            b.update(action, reward)
    b.update(a.astype(np.float32), 0.5)  # a float32 copy of the action still matches
    with pytest.raises(ValueError, match="already told"):
        b.update(a, 0.5)
    with pytest.raises(ValueError, match="k must be an int >= 1"):
        b.select_batch(0)
    with pytest.raises(ValueError, match="exceed what is left of the horizon"):
        b.select_batch(b.horizon)
    other = make(name, seed=9)
    with pytest.raises(ValueError, match="seed"):
        other.load_state_dict(b.state_dict())


def test_reward_range_is_respected():
    b = SmoothedZooming(LOW, HIGH, 10, 0, reward_range=(-5.0, 5.0))
    a = b.select()
    b.update(a, -5.0)
    a = b.select()
    with pytest.raises(ValueError, match=r"outside reward_range \[-5.0, 5.0\]"):
        b.update(a, 6.0)


def test_param_checks():
    for kw, match in [(dict(h=0.0), "h must"), (dict(h=1.5), r"h must be in \(0, 1\]"), (dict(radius_scale=-1.0), "radius_scale"),
                      (dict(coverage_points=0), "coverage_points"), (dict(recount="yes"), "recount")]:
        with pytest.raises(ValueError, match=match):
            SmoothedZooming(LOW, HIGH, 10, 0, **kw)
    with pytest.raises(ValueError, match="points_per_dim"):
        UCB1Grid(LOW, HIGH, 10, 0, points_per_dim=0)
    with pytest.raises(ValueError, match="larger h"):
        SmoothedZooming(np.zeros(8), np.ones(8), 10, 0, h=0.1)


@pytest.mark.parametrize("name", [n for n in NAMES if n != "hoo"])
def test_batch_spreads_and_equals_successive_selects(name):
    b1, b2 = make(name, seed=2), make(name, seed=2)
    play(b1, 10)
    play(b2, 10)
    batch = b1.select_batch(6)
    singles = np.stack([b2.select() for _ in range(6)])
    assert batch.shape == (6, 3)
    np.testing.assert_array_equal(batch, singles)
    assert len({tuple(a) for a in batch}) == 6  # pending actions count as played: no arm asked for twice
    for a in batch[::-1]:  # rewards may come back in any order
        b1.update(a, reward_of(a))
    assert b1.n_pending == 0 and b1.n_told == 16


def test_hoo_is_sequential_and_keeps_the_global_rng():
    if hoo_unavailable_reason() is not None:
        pytest.skip(hoo_unavailable_reason())
    np.random.seed(123)
    expected = np.random.rand()
    np.random.seed(123)
    b = make("hoo")
    play(b, 20)
    assert np.random.rand() == expected  # PyXAB's draws come from the adapter's own RandomState
    b.select()
    with pytest.raises(RuntimeError, match="pending"):
        b.select()
    with pytest.raises(ValueError, match="pending"):
        b.select_batch(1)


def test_bandits_import_no_simulator_or_torch():
    # fixture_bench/__init__.py registers the tasks (imports the simulator); load the subpackage under a bare
    # parent package to see what the bandits themselves import.
    root = Path(__file__).resolve().parent.parent
    code = (
        "import sys, types\n"
        f"pkg = types.ModuleType('fixture_bench'); pkg.__path__ = [{str(root / 'fixture_bench')!r}]\n"
        "sys.modules['fixture_bench'] = pkg\n"
        "import fixture_bench.bandits, fixture_bench.bandits.landscapes, fixture_bench.bandits.external\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'sapien', 'mani_skill', 'gymnasium', 'PyXAB'))\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------------------------- #
# What the algorithms do
# --------------------------------------------------------------------------------------------- #
def test_smoothed_zooming_finds_the_good_band_in_1d():
    # A band [0.60, 0.68] of success 0.9 right next to a blocked region (0) on its left, a weak slope on its
    # right (like a wall a few mm too close covering the hole); Bernoulli rewards.
    def p(x):
        return np.where(x < 0.60, 0.0, np.where(x <= 0.68, 0.9, 0.2))

    for seed in range(5):
        b = SmoothedZooming([0.0], [1.0], 300, seed)
        rng = np.random.default_rng(100 + seed)
        xs = []
        for _ in range(300):
            a = b.select()
            xs.append(a[0])
            b.update(a, float(rng.random() < p(a[0])))
        last = np.asarray(xs[-100:])
        in_band = np.mean((last >= 0.60) & (last <= 0.68))
        # uniform play would be in the band 8% of the time
        assert in_band >= 0.6, f"seed {seed}: only {in_band:.0%} of the last 100 actions in the good band"


def test_smoothed_zooming_beats_uniform_on_a_landscape():
    ls = LANDSCAPES["peg_wall"]
    regrets = {"smoothed_zooming": [], "uniform": []}
    for seed in range(3):
        inst = ls.instance(seed)
        for name, cls in (("smoothed_zooming", SmoothedZooming), ("uniform", UniformRandom)):
            b = cls(ls.low, ls.high, 300, seed)
            rng = np.random.default_rng(seed)
            reg = 0.0
            for _ in range(300):
                a = b.select()
                pa = float(ls.mean(a[None], inst)[0])
                b.update(a, float(rng.random() < pa))
                reg += ls.best - pa
            regrets[name].append(reg)
    assert np.mean(regrets["smoothed_zooming"]) < 0.75 * np.mean(regrets["uniform"]), regrets


def test_zooming_plays_ball_centres_and_balls_shrink():
    b = Zooming([0.0, 0.0], [1.0, 1.0], 80, 0)
    centres0 = {tuple(c) for c in b.balls()["centre_u"]}
    first = b.select()
    assert tuple(first) in centres0  # a centre of the initial mesh (box = unit square)
    b.update(first, 1.0)
    for _ in range(79):
        a = b.select()
        b.update(a, float(a[0] > 0.5))
    balls = b.balls()
    assert balls["radius_u"].min() < 0.2 * 0.5 and b.n_balls > len(centres0)
    # every check point stays covered
    d = np.linalg.norm(b._check[:, None] - balls["centre_u"][None], axis=-1)
    assert np.all((d <= balls["radius_u"][None] + 1e-12).any(axis=1))


def test_ucb1_default_grid_and_play_order():
    b = UCB1Grid(LOW, HIGH, 400, 0)
    assert b.points_per_dim == 2 and len(b.arms_u) == 8
    first8 = {tuple(np.round((b.select() - LOW) / (HIGH - LOW), 6)) for _ in range(8)}
    assert first8 == {tuple(np.round(a, 6)) for a in b.arms_u}  # every arm once before any repeat


def test_landscapes_best_is_their_maximum_and_reachable():
    rng = np.random.default_rng(0)
    for ls in LANDSCAPES.values():
        lo, hi = np.asarray(ls.low), np.asarray(ls.high)
        for seed in range(4):
            inst = ls.instance(seed)
            m = ls.mean(lo + rng.random((100_000, 3)) * (hi - lo), inst)
            assert m.min() >= 0.0 and m.max() <= ls.best + 1e-12
            assert m.max() >= ls.best - 0.02, f"{ls.name} seed {seed}: best {ls.best} not approached ({m.max():.3f})"
            assert (m == 0).mean() > 0.05  # a blocking region
        with pytest.raises(ValueError, match="shape"):
            ls.mean(np.zeros((2, 2)), ls.instance(0))


def _clean_git_state(monkeypatch) -> None:
    from fixture_bench.results import provenance

    real = provenance.git_state
    # the table refuses a run from a dirty checkout (tests/test_published.py); these tests are about the table
    monkeypatch.setattr(provenance, "git_state", lambda repo=provenance.SOURCE_ROOT: {**real(repo), "dirty": False, "dirty_files": []})


def test_bench_writes_result_and_regenerates_table(tmp_path, monkeypatch):
    from fixture_bench.benchmarks import bandit_regret as bench

    _clean_git_state(monkeypatch)
    (tmp_path / "results").mkdir()
    cfg = bench.BanditBenchConfig(seeds=2, horizon=30, landscapes=("peg_wall",), algos=("smoothed_zooming", "uniform", "ucb1_grid"),
                                  leaderboards_dir=tmp_path)
    r1 = bench.run(cfg, "test")
    r2 = bench.run(cfg, "test")
    files = sorted((tmp_path / "results" / "bandits").glob("*.json"))
    assert len(files) == 2 and r1["_path"] != r2["_path"]  # a second run never replaces the first
    obj = json.loads(files[0].read_text())
    fr = obj["final_regret"]["peg_wall"]
    assert set(fr) == {"smoothed_zooming", "uniform", "ucb1_grid"} and all(len(v) == 2 for v in fr.values())
    s = obj["summary"]["per_landscape"]["peg_wall"]
    assert s["ratio"] == pytest.approx(np.mean(fr["smoothed_zooming"]) / min(np.mean(fr["uniform"]), np.mean(fr["ucb1_grid"])))
    assert obj["machine"]["git"] is not None and obj["command"] == "test" and obj["wall_time_s"] > 0
    md = (tmp_path / "bandits.md").read_text()
    assert "GENERATED" in md and files[0].name in md and files[1].name in md
    assert (tmp_path / "bandits_regret.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="seeds"):
        bench.BanditBenchConfig(seeds=0)
    with pytest.raises(ValueError, match="algos"):
        bench.BanditBenchConfig(algos=("nope",))  # type: ignore[arg-type]


def test_bench_skips_hoo_with_a_printed_reason_when_pyxab_is_missing(tmp_path, monkeypatch, capsys):
    from fixture_bench.bandits import external
    from fixture_bench.benchmarks import bandit_regret as bench

    monkeypatch.setattr(external, "hoo_unavailable_reason", lambda: "PyXAB is not importable (test)")
    _clean_git_state(monkeypatch)
    (tmp_path / "results").mkdir()
    cfg = bench.BanditBenchConfig(seeds=2, horizon=10, landscapes=("slot_stop",), algos=("uniform", "hoo"), leaderboards_dir=tmp_path)
    r = bench.run(cfg, "test")
    assert r["skipped"] == {"hoo": "PyXAB is not importable (test)"} and list(r["algorithms"]) == ["uniform"]
    assert "skipping hoo: PyXAB is not importable (test)" in capsys.readouterr().out
    assert "Skipped: `hoo`: PyXAB is not importable (test)" in (tmp_path / "bandits.md").read_text()


def test_bench_makes_a_missing_leaderboards_folder_and_refuses_a_file(tmp_path, monkeypatch):
    """A run that writes a result makes its leaderboards folder, as train and outer do; a path that cannot be a
    folder is refused before any episode (only the render-only path needs existing results)."""
    from fixture_bench.benchmarks import bandit_regret as bench

    _clean_git_state(monkeypatch)
    lb = tmp_path / "new" / "leaderboards"
    cfg = bench.BanditBenchConfig(seeds=2, horizon=10, landscapes=("slot_stop",), algos=("uniform",), leaderboards_dir=lb)
    bench.run(cfg, "test")
    assert len(list((lb / "results" / bench.KIND).glob("*.json"))) == 1 and (lb / "bandits.md").is_file()
    (tmp_path / "f").write_text("")
    bad = bench.BanditBenchConfig(seeds=2, horizon=10, landscapes=("slot_stop",), algos=("uniform",),
                                  leaderboards_dir=tmp_path / "f" / "lb")
    with pytest.raises(ValueError, match=r"--leaderboards-dir .*/f/lb cannot be created: .*/f is a file"):
        bench.run(bad, "test")
