"""Watching a run: ``--track`` (Weights & Biases, offline, no network) and ``--capture-video`` (ManiSkill's
RecordEpisode) on one tiny SAC run, asserting on what lands in the run folder: the W&B run's own ``.wandb`` file read
back record by record (``fixture_bench.learners.tracking.read_offline_run``), the mp4s' frames, and the evaluation's
numbers with and without recording; and a removal run's ``--capture-video`` (only its chosen points recorded). The
removal run's ``--track`` is also in tests/test_removal.py; the outer loop's, ``learned``'s and the reproduce matrix's
in tests/test_watch_outer.py."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(420)
REPO = Path(__file__).resolve().parents[1]
PEG_CARD = REPO / "tasks" / "peg_insertion.toml"
TINY = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"
STEPS = (100, 200)


@pytest.fixture(scope="module")
def watched_run(tmp_path_factory):
    """One tiny SAC run without a fixture: the peg card with 30-step episodes, 200 steps, checkpoints at 100 and 200,
    each evaluated on 2 episodes (one env, in this process), tracked offline and recording the first episode at both
    checkpoints (the second is not recorded)."""
    from fixture_bench.harness.train import TrainConfig, train_main

    tmp = tmp_path_factory.mktemp("watch")
    (tmp / "cards").mkdir()
    card = tmp / "cards" / "peg_insertion.toml"
    text = PEG_CARD.read_text()
    assert "\nmax_episode_steps = 100\n" in text
    card.write_text(text.replace("\nmax_episode_steps = 100\n", "\nmax_episode_steps = 30\n") + TINY)  # short episodes
    mp = pytest.MonkeyPatch()
    for var in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        mp.setenv(var, str(tmp / "wandb_home"))  # nothing of W&B's outside tmp
    mp.setenv("WANDB_MODE", "offline")
    mp.delenv("WANDB_API_KEY", raising=False)
    cfg = TrainConfig(task=str(card), learner="sac", condition="none", seed=1, profile="tiny", training_steps=200,
                      checkpoint_interval_steps=100, results_dir=tmp / "results", runs_dir=tmp / "runs",
                      learner_args="--learning-starts 50 --batch-size 32 --log-interval-steps 100", eval_num_envs=1,
                      track=True, wandb_mode="offline", capture_video=True, capture_video_steps=STEPS)
    try:
        result = train_main(cfg)
    finally:
        mp.undo()
    yield {"tmp": tmp, "card": card, "cfg": cfg, "result": result,
           "run_dir": tmp / "runs" / "peg_insertion__sac__none__seed1"}


def test_track_logs_the_tensorboard_scalars_config_card_and_commit_offline(watched_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from fixture_bench.cards import load_card_file
    from fixture_bench.results.store import card_sha256
    from fixture_bench.learners.tracking import read_offline_run

    run_dir, result = watched_run["run_dir"], watched_run["result"]
    (offline,) = sorted((run_dir / "wandb").glob("offline-run-*"))  # the W&B run's folder is inside the run folder
    run = read_offline_run(offline)  # its .wandb file, record by record, with wandb's own protobuf messages
    assert run["id"] == (run_dir / "wandb_run_id").read_text().strip() and run["project"] == "fixture-bench"
    history = run["history"]

    # train/*: every TensorBoard row of the training log, each at its env step
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [100, 200]
    train = {h["global_step"]: h for h in history if any(k.startswith("train/") for k in h)}
    assert sorted(train) == [100, 200]
    acc = EventAccumulator(str(run_dir / "tb"))
    acc.Reload()
    tb_tags = set(acc.Tags()["scalars"])
    for row in log:
        got = {k: v for k, v in train[row["step"]].items() if k.startswith("train/")}
        assert got == {f"train/{k}": pytest.approx(v) for k, v in row.items()
                       if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}
        assert set(got) <= tb_tags
    assert {t for t in tb_tags if t.startswith("train/")} == {k for h in train.values() for k in h if k.startswith("train/")}

    # eval/*: the result's learning curve (steps_to_20pct is TensorBoard's NaN gap until 20% is reached: not logged)
    evals = {h["global_step"]: h for h in history if any(k.startswith("eval/") for k in h)}
    assert sorted(evals) == [row["step"] for row in result["curve"]] == list(STEPS)
    for row in result["curve"]:
        assert evals[row["step"]]["eval/success_once"] == pytest.approx(row["success_once"])
        assert evals[row["step"]]["eval/metric"] == pytest.approx(row[result["metric"]])
    assert {"eval/success_once", "eval/metric", "eval/steps_to_20pct"} <= tb_tags

    # --capture-video's mp4s, at their checkpoints' steps, copied into the W&B run's media
    seed = load_card_file(watched_run["card"]).evaluation_seeds[0]
    key = f"video/none/seed{seed}"  # W&B keeps a media value's fields as nested keys under it
    videos = {h["global_step"]: h for h in history if f"{key}/path" in h}
    assert sorted(videos) == list(STEPS)
    for step, h in videos.items():
        assert h[f"{key}/_type"] == "video-file"
        assert (offline / "files" / h[f"{key}/path"]).read_bytes() == \
            (run_dir / "videos" / f"step_{step}" / "none" / f"seed{seed}.mp4").read_bytes()

    # the config: the harness's options, the learner's config, the card and the commit
    config = run["config"]
    assert config["harness"]["track"] is True and config["harness"]["capture_video_steps"] == list(STEPS)
    assert (config["learner"]["env_id"], config["learner"]["total_timesteps"], config["learner"]["seed"]) == \
        ("FixturePegInsertion-v2", 200, 1)
    card = load_card_file(watched_run["card"])
    assert config["card"]["sha256"] == card_sha256(card) == result["provenance"]["card_sha256"]
    assert config["card"]["tables"]["profiles"]["tiny"]["evaluation_episodes"] == 2
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    assert config["commit"] == result["provenance"]["commit"] == head
    assert not (REPO / "wandb").exists()


def test_capture_video_records_the_evaluated_episodes_without_changing_them(watched_run):
    import imageio
    import numpy as np

    from fixture_bench.cards import load_card_file
    from fixture_bench.harness.train import EvaluateConfig, evaluate_main

    run_dir, result = watched_run["run_dir"], watched_run["result"]
    card = load_card_file(watched_run["card"])
    seed = card.evaluation_seeds[0]
    for row in result["curve"]:
        folder = run_dir / "videos" / f"step_{row['step']}" / "none"
        assert sorted(p.name for p in folder.iterdir()) == ["episodes.json", f"seed{seed}.mp4"]
        reader = imageio.get_reader(folder / f"seed{seed}.mp4")
        try:
            frames = [f for f in reader]
        finally:
            reader.close()
        # the reset state, then one frame per control step of the card's episode
        assert len(frames) == card.max_episode_steps + 1 and frames[0].shape == (512, 512, 3)
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5, "the robot never moved on screen"
        (entry,) = json.loads((folder / "episodes.json").read_text())["episodes"]
        assert entry == {"file": f"seed{seed}.mp4", "seed": seed, "episode": 0,
                         "success_once": row["episode_success_once"][0], "success_at_end": row["episode_success_at_end"][0]}

    # the same checkpoints on the same seeds without recording: the same episodes, outcome by outcome
    plain = evaluate_main(EvaluateConfig(task=str(watched_run["card"]), learner="sac", condition="none", seed=1,
                                         profile="tiny", results_dir=watched_run["tmp"] / "results_plain",
                                         run_dir=run_dir, eval_num_envs=1))
    keys = ("step", "episode_success_once", "episode_success_at_end", "return_mean")
    assert [{k: r[k] for k in keys} for r in plain["curve"]] == [{k: r[k] for k in keys} for r in result["curve"]]


def test_track_logs_ppo_training_rows_too(tmp_path, monkeypatch):
    """PPO's training rows reach W&B through the same run log as SAC's (``--no-evaluate``: no eval/* then)."""
    from fixture_bench.harness.train import TrainConfig, train_main
    from fixture_bench.learners.tracking import read_offline_run

    for var in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "wandb_home"))
    monkeypatch.setenv("WANDB_MODE", "offline")
    train_main(TrainConfig(task="peg_insertion", learner="ppo", condition="none", seed=1, training_steps=200,
                           checkpoint_interval_steps=100, runs_dir=tmp_path / "runs", evaluate=False,
                           learner_args="--num-steps 100 --num-minibatches 2 --update-epochs 1 --log-interval-steps 100",
                           track=True))
    run_dir = tmp_path / "runs" / "peg_insertion__ppo__none__seed1"
    (offline,) = (run_dir / "wandb").glob("offline-run-*")
    run = read_offline_run(offline)
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    rows = [h for h in run["history"] if "train/steps_per_s" in h]
    assert [h["global_step"] for h in rows] == [r["step"] for r in log] == [100, 200]
    assert [h["train/steps_per_s"] for h in rows] == pytest.approx([r["steps_per_s"] for r in log])
    assert not any(k.startswith("eval/") for h in run["history"] for k in h)
    assert run["config"]["learner"]["num_steps"] == 100 and run["config"]["harness"]["learner"] == "ppo"


def test_removal_capture_video_records_the_chosen_points_only(tmp_path, monkeypatch):
    """``removal --capture-video --track``: a tiny removal (5 retreats of 1 cm every 40 steps, 60 more; checkpoints at
    130 and 260) from a 200-step SAC run with the optimal wall; by default the first and the last evaluated points
    are recorded (step 0, the policy it starts from, and 260), step 130 is evaluated without recording."""
    import imageio

    from fixture_bench.cards import load_card_file
    from fixture_bench.harness.removal import RemovalConfig, removal_main
    from fixture_bench.harness.train import TrainConfig, train_main
    from fixture_bench.learners.tracking import read_offline_run

    card_path = tmp_path / "cards" / "peg_insertion.toml"
    card_path.parent.mkdir()
    card_path.write_text(PEG_CARD.read_text().replace("\nmax_episode_steps = 100\n", "\nmax_episode_steps = 30\n") + TINY)
    card = load_card_file(card_path)
    for var in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "wandb_home"))
    monkeypatch.setenv("WANDB_MODE", "offline")
    runs = tmp_path / "runs"
    train_main(TrainConfig(task=str(card_path), learner="sac", condition="optimal", seed=1, training_steps=200,
                           checkpoint_interval_steps=200, runs_dir=runs, evaluate=False,
                           learner_args="--learning-starts 100 --batch-size 64"))
    result = removal_main(RemovalConfig(from_run=runs / "peg_insertion__sac__optimal__seed1", task=str(card_path),
                                        variant="removal", profile="tiny", interval_steps=40, after_steps=60,
                                        checkpoint_interval_steps=130, num_envs=2, eval_num_envs=1, runs_dir=runs,
                                        results_dir=tmp_path / "results", track=True, capture_video=True))
    run_dir = runs / "peg_insertion__sac__removal__seed1"
    cond = result["training"]["evaluated_in"]
    rows = {row["step"]: row for row in result["curve"]}
    assert sorted(rows) == [0, 130, 260]
    # only the chosen points have videos; the unrecorded one left nothing behind (no stray .partial folder)
    assert sorted(p.name for p in (run_dir / "videos").iterdir()) == ["step_0", "step_260"]
    assert not list((run_dir / "videos").rglob("*.partial"))
    seed = card.evaluation_seeds[0]
    for step in (0, 260):
        folder = run_dir / "videos" / f"step_{step}" / cond
        assert sorted(p.name for p in folder.iterdir()) == ["episodes.json", f"seed{seed}.mp4"]
        reader = imageio.get_reader(folder / f"seed{seed}.mp4")
        try:
            assert sum(1 for _ in reader) == card.max_episode_steps + 1
        finally:
            reader.close()
        (entry,) = json.loads((folder / "episodes.json").read_text())["episodes"]
        assert (entry["seed"], entry["success_once"], entry["success_at_end"]) == \
            (seed, rows[step]["episode_success_once"][0], rows[step]["episode_success_at_end"][0])
    # --track: the videos at their points' steps, beside the evaluation's scalars
    (offline,) = (run_dir / "wandb").glob("offline-run-*")
    tracked = read_offline_run(offline)
    key = f"video/{cond}/seed{seed}"
    videos = {h["global_step"]: h for h in tracked["history"] if f"{key}/path" in h}
    assert sorted(videos) == [0, 260]
    assert (offline / "files" / videos[260][f"{key}/path"]).read_bytes() == \
        (run_dir / "videos" / "step_260" / cond / f"seed{seed}.mp4").read_bytes()
    assert tracked["config"]["harness"]["capture_video"] is True
