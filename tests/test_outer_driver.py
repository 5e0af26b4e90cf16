"""The outer-loop driver end to end with the scripted inner loop: files written, resume after a kill, infeasible
poses scored 0 without a run, the Q-guided bandit's use of the context, and bad CLI values."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fixture_bench.outer.driver import OuterConfig, QGuidedSmoothedZooming, read_rounds

PY = sys.executable
REPO = Path(__file__).resolve().parent.parent


def _cli(lb: Path, run_dir: Path, rounds: int, *extra: str) -> list[str]:
    return [PY, "-m", "fixture_bench.cli", "outer", "--task", "peg_insertion", "--inner", "probe", "--rounds", str(rounds),
            "--episodes-per-round", "1", "--refit-every", "2", "--fit-epochs", "5", "--train-layout-count", "3",
            "--leaderboards-dir", str(lb), "--run-dir", str(run_dir), "--no-qmap", *extra]


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1"}


def test_tiny_run_end_to_end_with_a_worker_process(tmp_path):
    lb, run = tmp_path / "lb", tmp_path / "lb" / "run"
    lb.mkdir()
    out = subprocess.run(_cli(lb, run, 3, "--workers", "1", "--qmap"), capture_output=True, text=True, timeout=120,
                         env=_env(), cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    recs = read_rounds(run / "rounds.jsonl")
    assert sorted(r["round"] for r in recs) == [0, 1, 2]
    for r in recs:
        assert 0.0 <= r["reward"] <= 1.0 and len(r["pose"]) == 3
        assert (run / r["context_file"]).exists()
        with np.load(run / r["context_file"]) as z:
            assert z["depth_m"].shape == (60, 80) and int(z["layout_seed"]) == r["layout_seed"]
        if r["ran"]:
            assert r["episodes"] + r["details"]["infeasible_episodes"] == 1
    state = json.loads((run / "state.json").read_text())
    assert state["bandit"]["n_told"] == 3 and state["in_flight"] == {}
    assert state["qnet_fitted_at"] == 3 and (run / "qnet.pt").exists()
    res = json.loads((run / "result.json").read_text())
    assert res["summary"]["rounds"] == 3 and res["machine"]["git"]["commit"] and "outer" in res["command"]
    assert res["wall_time_s"] > 0
    assert len(list((lb / "outer" / "results").glob("*.json"))) == 1
    assert (lb / "outer" / "qmap_peg_insertion.png").stat().st_size > 1000
    # a finished run is never overwritten
    from fixture_bench.outer.driver import OuterRun

    with pytest.raises(FileExistsError, match="finished"):
        OuterRun(OuterConfig(rounds=3, episodes_per_round=1, refit_every=2, fit_epochs=5, train_layout_count=3, workers=0),
                 run, "test")


def test_resume_after_kill(tmp_path):
    lb, run = tmp_path / "lb", tmp_path / "lb" / "run"
    lb.mkdir()
    cmd = _cli(lb, run, 3, "--workers", "0")
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(), cwd=REPO)
    try:
        deadline = time.time() + 90
        while time.time() < deadline:
            if (run / "rounds.jsonl").exists() and len(read_rounds(run / "rounds.jsonl")) >= 1:
                break
            if p.poll() is not None:
                break
            time.sleep(0.05)
        assert p.poll() is None, "the run ended before it could be killed"
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    n_before = len(read_rounds(run / "rounds.jsonl"))
    assert 1 <= n_before < 3 and not (run / "result.json").exists()
    # a changed config does not resume into the same folder (checked before any env is built)
    from fixture_bench.outer.driver import OuterRun

    with pytest.raises(ValueError, match="different config.*episodes_per_round"):
        OuterRun(OuterConfig(rounds=3, episodes_per_round=2, refit_every=2, fit_epochs=5, train_layout_count=3, workers=0),
                 run, "test")
    assert len(read_rounds(run / "rounds.jsonl")) == n_before
    # a state saved before the Q-network's fields existed resumes as their defaults
    state = json.loads((run / "state.json").read_text())
    del state["config"]["qnet_strides"], state["config"]["qnet_relative_pose"]
    (run / "state.json").write_text(json.dumps(state))
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=_env(), cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "resuming" in out.stderr
    rounds = [r["round"] for r in read_rounds(run / "rounds.jsonl")]
    assert sorted(rounds) == [0, 1, 2]  # no round lost, none twice
    state = json.loads((run / "state.json").read_text())
    assert state["bandit"]["n_told"] == 3 and len(state["sessions"]) == 2


def test_outer_config_defaults_build_the_default_q_network_config():
    # the driver restates QNetConfig's defaults to keep torch out of its import; they must agree
    from fixture_bench.outer.qnet import QNetConfig

    assert OuterConfig().qnet_config() == QNetConfig()


def test_infeasible_pose_scores_zero_without_a_run(tmp_path, monkeypatch):
    import fixture_bench.outer.driver as drv

    def no_run(*a, **k):
        raise AssertionError("an infeasible pose was run")

    monkeypatch.setattr(drv, "run_round", no_run)
    # every selection goes to the pose box's far corner: the wall hangs off the box's top face there
    monkeypatch.setattr(drv.QGuidedSmoothedZooming, "_select_u", lambda self: np.ones(self.dim))
    lb = tmp_path / "lb"
    lb.mkdir()
    cfg = OuterConfig(rounds=2, episodes_per_round=1, workers=0, train_layout_count=2, qmap=False, leaderboards_dir=lb,
                      run_dir=lb / "run", fit_epochs=2)
    run = drv.OuterRun(cfg, lb / "run", "test")
    run.run()
    recs = read_rounds(lb / "run" / "rounds.jsonl")
    assert [r["round"] for r in recs] == [0, 1]
    for r in recs:
        assert r["pose"] == pytest.approx(run.high.tolist())
        assert r["feasible"] is False and r["ran"] is False and r["reward"] == 0.0 and r["episodes"] == 0
    assert run.bandit.n_told == 2


def test_q_guided_bandit_follows_the_scorer_per_context():
    low, high = np.zeros(2), np.ones(2)
    for target in (np.array([0.2, 0.2]), np.array([0.8, 0.6])):
        b = QGuidedSmoothedZooming(low, high, 60, seed=1, h=0.2)
        b.set_scorer(lambda p, t=target: np.exp(-np.sum((p - t) ** 2, axis=1) / 0.01))
        picks = []
        for _ in range(30):
            a = b.select()
            picks.append(a)
            b.update(a, float(np.exp(-np.sum((a - target) ** 2) / 0.01)))
        # with a scorer the early picks already go near the context's optimum (no blind exploration first)
        d = np.linalg.norm(np.array(picks[:10]) - target, axis=1)
        assert np.median(d) < 0.25, d
    # without a scorer it is plain SmoothedZooming (state round trip keeps the algorithm)
    b = QGuidedSmoothedZooming(low, high, 5, seed=0)
    b2 = QGuidedSmoothedZooming(low, high, 5, seed=0)
    b2.load_state_dict(b.state_dict())
    assert np.allclose(b.select(), b2.select())


@pytest.mark.parametrize("args, needle", [
    (["--rounds", "0"], "--rounds"),
    (["--episodes-per-round", "-1"], "--episodes-per-round"),
    (["--workers", "5"], "--workers"),
    (["--task", "no_such_task"], "no_such_task"),
    (["--train-layout-start", "9990", "--train-layout-count", "20"], "evaluation seeds"),
    (["--pose-box-low", "0", "0", "0"], "--pose-box-high"),
    (["--pose-box-low", "0", "0", "0", "--pose-box-high", "0.5", "0.1", "0.1"], "inside the table-frame pose space"),
    (["--probe-near-credit", "1.5"], "--probe-near-credit must be a number in [0, 1), got 1.5"),
    (["--inner", "sac", "--probe-near-credit", "0.5"], "--probe-near-credit=0.5 applies to --inner probe, not 'sac'"),
    (["--qnet-strides", "3", "1", "1"], "QNetConfig.strides must be three ints, each 1 or 2, got (3, 1, 1)"),
])
def test_bad_cli_values_give_clear_errors(tmp_path, args, needle, capsys):
    from fixture_bench import cli

    assert cli.main(["outer", "--leaderboards-dir", str(tmp_path), "--run-dir", str(tmp_path / "r"), "--no-qmap", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fixture-bench outer: ") and needle in err and "Traceback" not in err
    assert not (tmp_path / "r" / "rounds.jsonl").exists()


def test_unknown_inner_loop_is_refused(tmp_path):
    # a subprocess: tyro's error console can keep the stderr of an earlier test's capture in this process
    exe = Path(sys.executable).with_name("fixture-bench")
    out = subprocess.run([str(exe), "outer", "--inner", "dqn", "--leaderboards-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "dqn" in out.stderr, (out.returncode, out.stderr[-2000:])


def test_learner_inner_loop_trains_on_the_rounds_scene_with_the_fixture_placed(monkeypatch):
    import fixture_bench.learners.sac as sac
    from fixture_bench.cards import load_card
    from fixture_bench.outer.inner import make_inner
    from fixture_bench.vector.single_env import make_single_env

    card = load_card("peg_insertion")
    probe = make_single_env(card.env_id, obs_mode="state", fixture="none", fixture_frame="table", layout_seed=7)
    try:
        probe.reset(seed=0)
        pose = probe.unwrapped.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
        hole = probe.unwrapped.reference_pos_true()[0].cpu().numpy()
    finally:
        probe.close()
    seen = {}
    real_train = sac.train

    def spy(cfg):
        seen["cfg"] = cfg
        return real_train(cfg)

    monkeypatch.setattr(sac, "train", spy)
    res = make_inner("sac")(card, 7, pose, 120, 3)
    assert 0.0 <= res.performance <= 1.0 and res.details["env_steps"] == 120 and res.episodes >= 1
    # the learner's env: every episode is the round's scene, with the fixture at the round's pose
    cfg = seen["cfg"]
    assert cfg.fixture == "custom" and cfg.total_timesteps == 120 and cfg.seed == 3
    assert cfg.utd_ratio == 2.0  # the card's [learners.sac] settings, as in the harness's runs
    env = make_single_env(cfg.env_id, obs_mode="state", fixture=cfg.fixture, **cfg.env_kwargs)
    try:
        for s in (11, 12):
            env.reset(seed=s)
            np.testing.assert_allclose(env.unwrapped.reference_pos_true()[0].cpu().numpy(), hole, atol=1e-9)
            np.testing.assert_allclose(env.unwrapped.fixture_pose[0].cpu().numpy(), pose, atol=1e-5)
            assert bool(env.unwrapped.fixture_present[0])
    finally:
        env.close()


def test_probe_near_credit_slopes_toward_the_good_wall_and_is_zero_without_it():
    """A wall 1 cm too far stops the peg 1 cm past the hole (failure, credit ~0.5 * 0.75); one 3 cm too far lets it
    slide further (less credit); with near_credit 0 both score their success rate, 0."""
    from fixture_bench.cards import load_card
    from fixture_bench.outer.inner import ScriptedProbe, make_inner
    from fixture_bench.tasks.base import FAR_DISTANCE_M

    card = load_card("peg_insertion")
    from fixture_bench.outer.inner import reset_scene, task_env

    env = task_env(card)
    reset_scene(env, 7, 0)
    best = env.unwrapped.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
    rates = {}
    for off in (0.01, 0.03):
        pose = best + np.array([off, 0.0, 0.0])
        res = ScriptedProbe(near_credit=0.5)(card, 7, pose, 2, 100)
        assert res.details["successes"] == 0 and res.details["infeasible_episodes"] == 0
        d = res.details["end_distances_m"]
        assert res.performance == pytest.approx(sum(0.5 * max(0.0, 1 - x / FAR_DISTANCE_M) for x in d) / 2)
        assert make_inner("probe", 0.0)(card, 7, pose, 2, 100).performance == 0.0
        rates[off] = res.performance
    assert rates[0.01] > rates[0.03] > 0.0
    with pytest.raises(ValueError, match="near_credit must be a number in \\[0, 1\\), got 1.0"):
        ScriptedProbe(near_credit=1.0)


def _fake_run(run: Path, layouts: dict, rounds: list, low, high) -> Path:
    """A finished outer-loop run folder as far as pooling reads it: rounds, contexts and a Q-network (its box)."""
    from fixture_bench.outer.qnet import QNet, QNetConfig

    (run / "contexts").mkdir(parents=True)
    for s, depth in layouts.items():
        np.savez(run / "contexts" / f"{s}.npz", depth_m=depth)
    (run / "rounds.jsonl").write_text("".join(json.dumps({"round": i, "layout_seed": s, "pose": p, "reward": r}) + "\n"
                                              for i, (s, p, r) in enumerate(rounds)))
    QNet(low, high, QNetConfig(channels=(2, 2, 2), hidden=4)).save(run / "qnet.pt")
    return run


def test_refit_pools_the_rounds_of_several_runs_into_a_new_network(tmp_path):
    from fixture_bench.outer.driver import pooled_triples
    from fixture_bench.outer.qnet import QNet

    low, high = np.array([-0.05, -0.05, -0.3]), np.array([0.05, 0.05, 0.3])
    rng = np.random.default_rng(0)
    img = {s: (0.54 + 0.01 * rng.random((60, 80))).astype(np.float32) for s in (3, 5, 8)}
    a = _fake_run(tmp_path / "a", {3: img[3], 5: img[5]}, [(5, [0.0, 0.01, 0.1], 0.5), (3, [0.01, 0.0, 0.0], 1.0)], low, high)
    b = _fake_run(tmp_path / "b", {5: img[5], 8: img[8]}, [(8, [0.02, 0.0, 0.0], 0.0), (5, [0.0, 0.0, 0.2], 0.25)], low, high)
    ctx, idx, poses, rew, seeds, box = pooled_triples((a, b))
    assert seeds == [3, 5, 8] and ctx.shape == (3, 60, 80)  # layout 5, in both runs, once
    np.testing.assert_array_equal(ctx[idx], np.stack([img[5], img[3], img[8], img[5]]))
    np.testing.assert_allclose(rew, [0.5, 1.0, 0.0, 0.25])
    np.testing.assert_allclose(poses[1], [0.01, 0.0, 0.0])
    np.testing.assert_allclose(box[0], low, rtol=1e-6)

    out = tmp_path / "pooled" / "qnet.pt"
    cmd = [PY, str(REPO / "studies" / "refit_qnet.py"), "--runs", str(a), str(b), "--out", str(out), "--epochs", "2",
           "--channels", "2", "2", "2", "--strides", "1", "1", "1", "--relative-pose"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=_env(), cwd=REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    net = QNet.load(out)
    assert net.cfg.relative_pose and net.cfg.strides == (1, 1, 1) and len(net.fit_history) == 2
    info = json.loads((out.parent / "refit.json").read_text())
    assert info["triples"] == 4 and info["layouts"] == 3 and info["runs"] == [str(a), str(b)]
    # never over an existing network
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=_env(), cwd=REPO)
    assert again.returncode != 0 and "exists" in again.stderr and "Traceback" not in again.stderr
    # nor beside another refit's record: refused before the fit, so no network is written
    lone = tmp_path / "lone" / "qnet.pt"
    lone.parent.mkdir()
    (lone.parent / "refit.json").write_text("{}")
    cmd_lone = cmd[:cmd.index("--out") + 1] + [str(lone)] + cmd[cmd.index("--out") + 2:]
    refused = subprocess.run(cmd_lone, capture_output=True, text=True, timeout=120, env=_env(), cwd=REPO)
    assert refused.returncode != 0 and "refit.json exists" in refused.stderr and not lone.exists()

    # runs of different tasks are refused: another image for the same layout seed, or another pose box
    c = _fake_run(tmp_path / "c", {5: img[3]}, [(5, [0.0, 0.0, 0.0], 0.0)], low, high)
    with pytest.raises(ValueError, match="layout seed 5 has different context images"):
        pooled_triples((a, c))
    d = _fake_run(tmp_path / "d", {3: img[3]}, [(3, [0.0, 0.0, 0.0], 0.0)], low, high * 2)
    with pytest.raises(ValueError, match="pose box .* differs"):
        pooled_triples((a, d))
    with pytest.raises(ValueError, match="not a finished outer-loop run folder"):
        pooled_triples((tmp_path / "nowhere",))


def test_qmap_draws_a_refit_network_over_a_runs_rounds(tmp_path):
    """The pooled Q_w the leaderboard's learned peg rows use has no rounds of its own: drawn over a committed run's
    rounds and contexts, with its colour bar; a missing network file is refused before drawing."""
    from fixture_bench.outer.driver import qmap_figure

    runs = Path(__file__).resolve().parents[1] / "leaderboards" / "outer" / "runs"
    net = runs / "peg_pooled_2400r_fullres_relative" / "qnet.pt"
    out = qmap_figure(runs / "peg_probe_1600r_k2_64l_credit", tmp_path / "q.png", qnet=net)
    assert out["qnet"] == str(net) and set(out["argmax_per_slice"]) == {"θ = -15°", "θ = 0°", "θ = 15°"}
    assert all(0.0 <= v["q"] <= 1.0 for v in out["argmax_per_slice"].values())
    assert (tmp_path / "q.png").stat().st_size > 5000
    with pytest.raises(ValueError, match="no Q-network file"):
        qmap_figure(runs / "peg_probe_1600r_k2_64l_credit", tmp_path / "r.png", qnet=tmp_path / "missing.pt")
    assert not (tmp_path / "r.png").exists()
