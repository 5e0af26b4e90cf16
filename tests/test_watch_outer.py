"""``--track`` on the long runs beyond ``train`` / ``evaluate`` / ``removal`` (tests/test_watch.py): the outer loop (one
W&B run for the outer run, per round what ``rounds.jsonl`` holds, each Q_w fit's losses, resumed after a kill), the
learned placement's SAC (``learned --track``) and the reproduce matrix (``baselines/reproduce.py --track``), each read
back from its offline W&B run (``tracking.read_offline_run``; no network), and the new options' bad-input table, each
refused before any env starts."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(420)
REPO = Path(__file__).resolve().parents[1]
PEG_CARD = REPO / "tasks" / "peg_insertion.toml"
TINY = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"
SAC_TINY = "--learning-starts 50 --batch-size 32 --log-interval-steps 100"


def _offline_env(mp: pytest.MonkeyPatch, home: Path) -> None:
    for var in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        mp.setenv(var, str(home))  # nothing of W&B's outside tmp
    mp.setenv("WANDB_MODE", "offline")
    mp.delenv("WANDB_API_KEY", raising=False)


def _offline_runs(run_dir: Path) -> list[dict]:
    from fixture_bench.learners.tracking import read_offline_run

    return [read_offline_run(p) for p in sorted((run_dir / "wandb").glob("offline-run-*"))]


@pytest.fixture(scope="module")
def tiny_card(tmp_path_factory) -> Path:
    """The peg card with 30-step episodes, one training seed and a ``tiny`` profile (2 episodes per checkpoint)."""
    text = PEG_CARD.read_text()
    assert "\nmax_episode_steps = 100\n" in text
    text = text.replace("\nmax_episode_steps = 100\n", "\nmax_episode_steps = 30\n")
    text, n = re.subn(r"(?m)^training_seeds = \[.*\]$", "training_seeds = [0]", text)
    assert n == 1
    card = tmp_path_factory.mktemp("card") / "cards" / "peg_insertion.toml"
    card.parent.mkdir()
    card.write_text(text + TINY)
    return card


@pytest.fixture(scope="module")
def outer_run(tmp_path_factory):
    """An outer run of 3 rounds with the scripted probe (1 episode a round, 2 training layouts, Q_w refitted every 2
    rounds and after the last), tracked offline, killed in its second round and resumed."""
    import fixture_bench.outer.driver as driver
    from fixture_bench.outer.driver import OuterConfig

    tmp = tmp_path_factory.mktemp("outer")
    lb, run_dir = tmp / "lb", tmp / "lb" / "run"
    lb.mkdir()
    cfg = OuterConfig(task="peg_insertion", inner="probe", rounds=3, episodes_per_round=1, refit_every=2, fit_epochs=5,
                      train_layout_count=2, workers=0, qmap=False, run_dir=run_dir, leaderboards_dir=lb, track=True)
    mp = pytest.MonkeyPatch()
    _offline_env(mp, tmp / "wandb_home")
    real, calls = driver.run_round, []

    def killed_in_round_1(*args):
        calls.append(args)
        if args[6] == cfg.episode_seed_start + 1 * cfg.episodes_per_round:  # round 1's episode seed
            raise KeyboardInterrupt  # as Ctrl-C in round 1: its plan stays in flight
        return real(*args)

    try:
        mp.setattr(driver, "run_round", killed_in_round_1)
        with pytest.raises(KeyboardInterrupt):
            driver.main(cfg)
        mp.setattr(driver, "run_round", real)
        result = driver.main(cfg)  # the same folder and config: resumes
    finally:
        mp.undo()
    yield {"cfg": cfg, "run_dir": run_dir, "result": result, "killed_calls": len(calls)}


def test_outer_track_logs_each_round_each_fit_and_the_config_resuming_one_w_and_b_run(outer_run):
    from fixture_bench.cards import resolve_task
    from fixture_bench.outer.driver import read_rounds
    from fixture_bench.outer.qnet import QNet
    from fixture_bench.results.store import card_sha256

    run_dir = outer_run["run_dir"]
    rounds = sorted(read_rounds(run_dir / "rounds.jsonl"), key=lambda r: r["round"])
    assert [r["round"] for r in rounds] == [0, 1, 2]
    killed, resumed = _offline_runs(run_dir)  # the killed session's W&B run and the resumed one: the same id
    run_id = (run_dir / "wandb_run_id").read_text().strip()
    assert killed["id"] == resumed["id"] == run_id and resumed["project"] == "fixture-bench"
    assert killed["exit_code"] == 1 and resumed["exit_code"] == 0  # the kill marks the first session failed

    # per round: its rounds.jsonl line, at its round index (round 1, killed, was logged once: by the session that ran it)
    def logged(run):
        return {h["round"]: h for h in run["history"] if "outer/reward" in h}

    assert sorted(logged(killed)) == [0] and sorted(logged(resumed)) == [1, 2]
    by_round = logged(killed) | logged(resumed)
    card = resolve_task("peg_insertion")
    names = card.fixture_pose_space.names
    told = 0
    for rec in rounds:
        h, told = by_round[rec["round"]], told + 1
        assert h["outer/reward"] == pytest.approx(rec["reward"])
        assert [h[f"outer/pose/{n}"] for n in names] == pytest.approx(rec["pose"])
        assert (h["outer/layout_seed"], h["outer/episode_seed"]) == (rec["layout_seed"], rec["episode_seed"])
        assert (h["outer/feasible"], h["outer/ran"]) == (float(rec["feasible"]), float(rec["ran"]))
        assert h["outer/selected_by_qnet"] == float(rec["selected_by"] == "q_w+bonus")
        assert h["outer/wall_s"] == pytest.approx(rec["wall_s"]) and h["outer/rounds_told"] == told
        with np.load(run_dir / rec["context_file"]) as z:
            dist = float(np.linalg.norm(np.asarray(rec["pose"][:2]) - z["optimal_pose_table"][:2]))
        assert h["outer/xy_distance_to_optimal_m"] == pytest.approx(dist)
        assert h["outer/mean_reward_so_far"] == pytest.approx(np.mean([r["reward"] for r in rounds[:told]]))
        if rec["ran"]:  # the probe's numeric details; its per-episode lists are not scalars
            assert h["outer/inner/successes"] == rec["details"]["successes"]
            assert h["outer/inner/infeasible_episodes"] == rec["details"]["infeasible_episodes"]
    # round 2 came after the first fit: Q_w chose it
    assert rounds[2]["selected_by"] == "q_w+bonus" and by_round[2]["outer/selected_by_qnet"] == 1.0

    # each Q_w fit (after rounds 2 and 3) at the rounds it was fitted on; the last one's losses are qnet.pt's
    fits = {h["rounds_told"]: h for run in (killed, resumed) for h in run["history"] if "qnet/bce" in h}
    assert sorted(fits) == [2, 3]
    last = QNet.load(run_dir / "qnet.pt").fit_history[-1]
    assert fits[3]["qnet/bce"] == pytest.approx(last["bce"]) and fits[3]["qnet/mse"] == pytest.approx(last["mse"])
    assert (fits[3]["qnet/triples"], fits[3]["qnet/epochs"]) == (3, 5)

    # the config (the outer options, the card, the commit) and the result's summary
    config = resumed["config"]
    assert config["harness"]["rounds"] == 3 and config["harness"]["inner"] == "probe" and config["harness"]["track"]
    assert config["card"]["sha256"] == card_sha256(card) and "learner" not in config
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    assert config["commit"] == outer_run["result"]["machine"]["git"]["commit"] == head
    summary = outer_run["result"]["summary"]
    assert resumed["summary"]["summary/mean_reward"] == pytest.approx(summary["mean_reward"])
    assert resumed["summary"]["summary/median_xy_distance_to_optimal_m"] == pytest.approx(
        summary["median_xy_distance_to_optimal_m"])
    # --track is not part of the run's identity: the same run resumes with or without it
    assert "track" not in json.loads((run_dir / "state.json").read_text())["config"]


def test_learned_track_logs_the_sac_runs_training_and_evaluation(outer_run, tiny_card, tmp_path, monkeypatch):
    """SAC trained with the outer run's Q_w placing the fixture (``learned --learner sac --track --capture-video``): its
    ``train/*``, ``eval/*`` and videos reach the run's W&B run, as ``train --track``'s do."""
    from fixture_bench.cards import load_card_file
    from fixture_bench.outer.placement import LearnedConfig, run_learned

    _offline_env(monkeypatch, tmp_path / "wandb_home")
    runs, res = tmp_path / "runs", tmp_path / "results"
    result = run_learned(LearnedConfig(qnet=outer_run["run_dir"] / "qnet.pt", task=str(tiny_card), learner="sac", seed=0,
                                       profile="tiny", eval_num_envs=1, training_steps=200, checkpoint_interval_steps=100,
                                       runs_dir=runs, results_dir=res, learner_args=SAC_TINY, track=True,
                                       capture_video=True, capture_video_steps=(200,)))
    run_dir = runs / "peg_insertion__sac__learned__seed0"
    (run,) = _offline_runs(run_dir)
    assert run["id"] == (run_dir / "wandb_run_id").read_text().strip() and run["exit_code"] == 0
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    train = {h["global_step"]: h for h in run["history"] if "train/steps_per_s" in h}
    assert sorted(train) == [r["step"] for r in log] == [100, 200]
    for row in log:
        assert train[row["step"]]["train/steps_per_s"] == pytest.approx(row["steps_per_s"])
    evals = {h["global_step"]: h for h in run["history"] if "eval/success_once" in h}
    assert sorted(evals) == [row["step"] for row in result["curve"]] == [100, 200]
    for row in result["curve"]:
        assert evals[row["step"]]["eval/success_once"] == pytest.approx(row["success_once"])
        assert evals[row["step"]]["eval/metric"] == pytest.approx(row[result["metric"]])
    assert run["config"]["harness"]["condition"] == "learned" and run["config"]["harness"]["track"] is True
    assert run["config"]["learner"]["env_kwargs"]["fixture_frame"] == "table"
    # the video of the last checkpoint's first episode, in condition learned, beside its outcome
    seed = load_card_file(tiny_card).evaluation_seeds[0]
    folder = run_dir / "videos" / "step_200" / "learned"
    assert sorted(p.name for p in (run_dir / "videos").iterdir()) == ["step_200"]
    assert sorted(p.name for p in folder.iterdir()) == ["episodes.json", f"seed{seed}.mp4"]
    (entry,) = json.loads((folder / "episodes.json").read_text())["episodes"]
    assert entry["success_once"] == result["curve"][-1]["episode_success_once"][0]
    (video,) = [h for h in run["history"] if f"video/learned/seed{seed}/path" in h]
    assert video["global_step"] == 200


def test_reproduce_track_gives_each_training_run_its_w_and_b_run(tiny_card, tmp_path, monkeypatch, capsys):
    """``baselines/reproduce.py --track`` on a one-cell matrix (the tiny card, condition none, the probe and SAC):
    SAC's run is tracked, the probe's row (nothing trained) says it is not."""
    sys.path.insert(0, str(REPO / "baselines"))
    try:
        from reproduce import ReproduceConfig, reproduce
    finally:
        sys.path.remove(str(REPO / "baselines"))
    _offline_env(monkeypatch, tmp_path / "wandb_home")
    runs, res, lb = tmp_path / "runs", tmp_path / "results", tmp_path / "lb"
    lb.mkdir()
    assert reproduce(ReproduceConfig(tasks=(str(tiny_card),), conditions=("none",), learners=("probe", "sac"),
                                     profile="tiny", training_steps=200, checkpoint_interval_steps=100, eval_num_envs=1,
                                     results_dir=res, runs_dir=runs, leaderboards_dir=lb, accept_dirty=True,
                                     track=True, wandb_project="my-matrix")) == 0
    assert "probe: not tracked (--track logs training runs; the probe trains nothing)" in capsys.readouterr().out
    assert sorted(p.name for p in runs.iterdir()) == ["peg_insertion__sac__none__seed0"]
    run_dir = runs / "peg_insertion__sac__none__seed0"
    (run,) = _offline_runs(run_dir)
    assert run["project"] == "my-matrix" and run["exit_code"] == 0
    result = json.loads((res / "peg_insertion" / "sac__none__tiny__seed0.json").read_text())
    evals = {h["global_step"]: h["eval/success_once"] for h in run["history"] if "eval/success_once" in h}
    assert evals == {row["step"]: pytest.approx(row["success_once"]) for row in result["curve"]}
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    assert [h["global_step"] for h in run["history"] if "train/steps_per_s" in h] == [r["step"] for r in log]
    assert log  # the learner's default log interval (1000 steps): one row, at the end of the 200
    assert run["config"]["harness"]["wandb_project"] == "my-matrix"


# --------------------------------------------------------------------------------------------- #
# Bad input: refused before any env starts
# --------------------------------------------------------------------------------------------- #
TRACK_CASES = [
    ("wandb-mode-unknown", {"track": True, "wandb_mode": "cloud"},
     r"--wandb-mode='cloud' is not allowed; allowed: online, offline, disabled"),
    ("wandb-project-with-a-slash", {"track": True, "wandb_project": "a/b"},
     r"--wandb-project='a/b' is not allowed; it must be 1-128 letters"),
    ("wandb-entity-empty", {"track": True, "wandb_entity": ""}, r"--wandb-entity='' is not allowed"),
    ("wandb-project-without-track", {"wandb_project": "mine"},
     r"--wandb-project given without --track: add --track to log the run to W&B"),
    ("wandb-entity-without-track", {"wandb_entity": "me"}, r"--wandb-entity given without --track"),
    ("wandb-mode-without-track", {"wandb_mode": "online"}, r"--wandb-mode given without --track"),
]
NO_WANDB = r"--track needs the wandb package, which is not installed .*: pip install 'fixture-bench\[track\]'"


def _outer(tmp: Path, **fields):
    from fixture_bench.outer.driver import OuterConfig, main

    return main(OuterConfig(rounds=2, episodes_per_round=1, workers=0, qmap=False, run_dir=tmp / "run",
                            leaderboards_dir=tmp / "lb", **fields))


def _learned(tmp: Path, **fields):
    from fixture_bench.outer.placement import LearnedConfig, run_learned

    qnet = tmp / "qnet.pt"
    qnet.write_bytes(b"never read: refused before")
    fields = {"learner": "sac", **fields}
    if fields["learner"] != "probe":
        fields["runs_dir"] = tmp / "runs"
    return run_learned(LearnedConfig(qnet=qnet, results_dir=tmp / "results", **fields))


def _reproduce(tmp: Path, **fields):
    sys.path.insert(0, str(REPO / "baselines"))
    try:
        from reproduce import ReproduceConfig, reproduce
    finally:
        sys.path.remove(str(REPO / "baselines"))
    return reproduce(ReproduceConfig(tasks=("peg_insertion",), runs_dir=tmp / "runs", results_dir=tmp / "results",
                                     leaderboards_dir=tmp / "lb", **fields))


def _baseline(tmp: Path, **fields):
    from fixture_bench.harness.baseline import BaselineConfig, run_baseline

    return run_baseline("none", BaselineConfig(runs_dir=tmp / "runs", results_dir=tmp / "results", **fields))


COMMANDS = {"outer": _outer, "learned": _learned, "reproduce": _reproduce, "baseline": _baseline}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("fields, message", [c[1:] for c in TRACK_CASES], ids=[c[0] for c in TRACK_CASES])
def test_track_options_are_refused_before_any_work(tmp_path, no_sim, command, fields, message):
    with pytest.raises(ValueError, match=message):
        COMMANDS[command](tmp_path, **fields)
    assert not any((tmp_path / d).exists() for d in ("run", "runs", "results", "lb"))


@pytest.mark.parametrize("command", list(COMMANDS))
def test_track_without_wandb_names_the_extra(tmp_path, no_sim, monkeypatch, command):
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed: importing it raises ImportError
    with pytest.raises(ValueError, match=NO_WANDB):
        COMMANDS[command](tmp_path, track=True)
    assert not any((tmp_path / d).exists() for d in ("run", "runs", "results", "lb"))


@pytest.mark.parametrize("fields, named", [
    ({"track": True}, "'track'"), ({"capture_video": True}, "'capture_video'"),
    ({"capture_video_steps": (100,)}, "'capture_video_steps'"), ({"capture_video_episodes": 2}, "'capture_video_episodes'"),
], ids=["track", "capture-video", "capture-video-steps", "capture-video-episodes"])
def test_learned_probe_refuses_the_watch_options(tmp_path, no_sim, fields, named):
    with pytest.raises(ValueError, match=rf"\[{named}\] are options of a trained learner \(sac / ppo\); the probe is "
                                         r"not trained"):
        _learned(tmp_path, learner="probe", **fields)


@pytest.mark.parametrize("fields, message", [
    ({"capture_video": True, "capture_video_steps": (150,), "training_steps": 200, "checkpoint_interval_steps": 100},
     r"--capture-video-steps \[150\] are not checkpoints this evaluation evaluates; allowed: \[200\]"),
    ({"capture_video_episodes": 3}, r"given without --capture-video"),
], ids=["capture-step-not-evaluated", "capture-episodes-without-capture-video"])
def test_learned_sac_checks_the_capture_options_before_training(tmp_path, no_sim, fields, message):
    """``learned --learner sac`` passes them to ``train``, which checks them before any env (the quick profile
    evaluates every 4th checkpoint and the last: of 100 and 200, only 200)."""
    from fixture_bench.outer.qnet import QNet

    qnet = QNet(np.zeros(3), np.ones(3), seed=0).save(tmp_path / "real_qnet.pt")
    from fixture_bench.outer.placement import LearnedConfig, run_learned

    with pytest.raises(ValueError, match=message):
        run_learned(LearnedConfig(qnet=qnet, learner="sac", runs_dir=tmp_path / "runs", results_dir=tmp_path / "results",
                                  **fields))
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("args, message", [
    (["outer", "--capture-video"], r"Unrecognized options: --capture-video"),
    (["outer", "--wandb-project", "mine"], r"fixture-bench outer: --wandb-project given without --track"),
    (["learned", "--qnet", "q.pt", "--wandb-mode", "online"], r"--wandb-mode given without --track"),
], ids=["outer-capture-video-not-an-option", "outer-wandb-project-without-track", "learned-wandb-mode-without-track"])
def test_the_command_lines_refuse_them_in_one_line(tmp_path, args, message):
    """On the command line: exit status 2 and the reason (outer records no videos: its inner loop evaluates no
    checkpoints, docs/watching_runs.md)."""
    (tmp_path / "q.pt").write_bytes(b"x")
    out = subprocess.run([sys.executable, "-m", "fixture_bench.cli", *args], capture_output=True, text=True, cwd=tmp_path,
                         timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 2 and re.search(message, out.stderr), out.stderr[-2000:]


def test_outer_track_with_a_learner_inner_loop_in_this_process(tmp_path, monkeypatch):
    """``--inner sac`` with ``--workers 0``: each round's SAC trains in this process, in a temporary run folder; its
    training does not attach to the outer run's W&B run (it would be another run's folder), and the round's R^f and
    the inner loop's numbers are what the outer run logs."""
    from fixture_bench.outer.driver import OuterConfig, main, read_rounds

    _offline_env(monkeypatch, tmp_path / "wandb_home")
    run_dir = tmp_path / "lb" / "run"
    (tmp_path / "lb").mkdir()
    # layout 0 only, the pose searched within 1 mm and 0.3 degrees of its optimal pose (19.2, 17.2 mm, 0): it fits
    main(OuterConfig(task="peg_insertion", inner="sac", inner_steps=100, rounds=1, refit_every=1, fit_epochs=2,
                     train_layout_count=1, workers=0, qmap=False, run_dir=run_dir, leaderboards_dir=tmp_path / "lb",
                     pose_box_low=(0.0182, 0.0162, -0.005), pose_box_high=(0.0202, 0.0182, 0.005), track=True))
    (rec,) = read_rounds(run_dir / "rounds.jsonl")
    (run,) = _offline_runs(run_dir)
    assert run["exit_code"] == 0
    (h,) = [h for h in run["history"] if "outer/reward" in h]
    assert h["outer/reward"] == pytest.approx(rec["reward"]) and h["round"] == 0
    assert rec["feasible"] and rec["ran"]  # SAC trained, in this process
    assert h["outer/inner/env_steps"] == rec["details"]["env_steps"] == 100
    assert h["outer/inner/train_wall_s"] == pytest.approx(rec["details"]["train_wall_s"])
    assert not any(k.startswith("train/") for row in run["history"] for k in row)
