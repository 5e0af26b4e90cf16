"""``fixture-bench removal``: the fixture-removal curriculum (paper, Sections IV-C and V-D).

    fixture-bench removal --task peg_insertion --from runs/peg_insertion__sac__optimal__seed0 --variant removal+pf

Starts from a SAC run trained with the optimal fixture (its ``resume.pt``: actor, critics, optimizers, normalizer
and replay buffer) and goes on training while the physical fixture retreats horizontally, away from the task's
origin, by the card's ``[removal] step_m`` every ``interval_steps`` training steps (the paper: 1 cm every 2k).
The task applies the schedule (``fixture_bench.scene.fixtures.StepwiseRetreat``): each env counts its own control
steps, across episodes, so with ``n`` training envs a retreat comes every ``interval_steps / n`` steps of each;
the fixture travels smoothly at ``speed_m_per_s`` during the episode that reaches the step and pushes what it
meets. After the last retreat (``distance_m``: out of the task's reach) the fixture is taken away at the next reset
(``StepwiseRetreat.remove_at_end``: the policy's state then says it is absent, as in the evaluation conditions;
before this, a policy trained during removal had only ever seen the fixture present, and its evaluation with it
absent met an observation it never saw) and training goes on without it for ``after_steps``.
SAC keeps its replay buffer: the transitions gathered with the fixture in place stay as they were recorded and
leave first-in first-out (the buffer holds the old run's transitions plus this run's).

Variants: ``removal`` (no field: the paper's "-Fixture"), ``removal+pf`` (the repulsive field kept at the fixture's
original pose and geometry throughout: "-Fixture+PF"), ``removal+pf-fade`` (the field's gain falls linearly to 0
over ``fade_steps`` after the last retreat: whether the skill survives with no scaffold at all).

The result (``leaderboards/results/<task>/sac__<variant>__<profile>__seed<k>.json``): the starting policy (step 0)
and the profile's checkpoints of the removal run evaluated on the held-out seeds in the world the policy ends in (the card's
``evaluation_condition``: no fixture; ``evaluation_condition_field`` for ``removal+pf``: no fixture, the field at
the original pose), the fixture's scheduled distance at each, and the run's training curve. ``--track`` and
``--capture-video`` as ``fixture-bench train``'s (docs/watching_runs.md); step 0 can be recorded too.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import torch
import tyro

from fixture_bench.cards import RemovalProtocol, TaskCard, resolve_task
from fixture_bench.scene.fixtures import BoxGeometry, StepwiseRetreat
from fixture_bench.harness.evaluate import Evaluator, check_evaluation
from fixture_bench.results.provenance import note_run_start
from fixture_bench.results.store import build_result, check_result_free, result_path, write_result_file
from fixture_bench.harness.train import eval_points, after_videos, before_videos, card_or, check_count, report_errors
from fixture_bench.harness.video import (capture_steps, check_capture_episodes, check_render_backend, check_videos_free,
                                         expected_checkpoints)
from fixture_bench.learners.tracking import DEFAULT_MODE, DEFAULT_PROJECT, check_track_args, harness_config, tracking
from fixture_bench.scene.potential_field import FieldFade
from fixture_bench.progress import progress
from fixture_bench.io import results_dir as default_results_dir, runs_dir as default_runs_dir

VARIANTS = ("removal", "removal+pf", "removal+pf-fade")
FIELD_GEOMETRIES = ("spec", "context")
CONTEXT_SUFFIX = "-context"
"""Appended to a field variant's name when its field's shape was inferred from the context image."""


def is_removal_condition(condition: str) -> bool:
    """Whether a result's condition is a removal variant (with or without ``CONTEXT_SUFFIX``)."""
    return condition.removesuffix(CONTEXT_SUFFIX) in VARIANTS


@dataclass
class RemovalConfig:
    """Continue a SAC run trained with the optimal fixture while the fixture is removed, then evaluate it."""

    from_run: Path
    """The run folder (with ``resume.pt``) of a SAC run trained with the card's optimal fixture."""
    task: str = "peg_insertion"
    """Task card name, env ID or card path (it needs a ``[removal]`` table)."""
    variant: Literal["removal", "removal+pf", "removal+pf-fade"] = "removal+pf"
    """Which scaffold stays while the physical fixture goes."""
    profile: str = "quick"
    """Evaluation profile (which checkpoints, how many episodes): ``paper`` or one of the card's."""
    field_geometry: Literal["spec", "context"] = "spec"
    """The field's shape: the fixture's spec, or inferred from the context depth image taken with the fixture in
    place (``FixtureTaskEnv.infer_fixture_geometry``; the paper infers it so). The result's condition then carries
    ``-context``."""
    interval_steps: Optional[int] = None
    """Override the card's training steps between two retreats (a compressed schedule; the result records it)."""
    after_steps: Optional[int] = None
    """Override the card's training steps after the last retreat."""
    fade_steps: Optional[int] = None
    """Override the card's fade length (``removal+pf-fade``)."""
    checkpoint_interval_steps: Optional[int] = None
    """Checkpoint interval; default the card's."""
    num_envs: int = 2
    """Training envs (CPU worker processes)."""
    eval_num_envs: int = 2
    """Envs of the evaluation."""
    runs_dir: Path = field(default_factory=default_runs_dir)
    """Folder of the run folders (``<task>__sac__<variant>__seed<k>``)."""
    results_dir: Path = field(default_factory=default_results_dir)
    """Folder of the task folders of result files."""
    resume: bool = False
    """Continue a killed removal run from its last checkpoint."""
    overwrite: bool = False
    """Replace an existing result file (otherwise an existing one is an error, found before any training)."""
    track: bool = False
    """Log the removal run to Weights & Biases (``pip install 'fixture-bench[track]'``): its ``train/*`` and
    ``eval/*`` scalars, config, card and commit, in ``<run_dir>/wandb`` (as ``fixture-bench train --track``)."""
    wandb_project: str = DEFAULT_PROJECT
    """W&B project of ``--track``."""
    wandb_entity: Optional[str] = None
    """W&B entity of ``--track``; default your W&B default entity."""
    wandb_mode: Literal["online", "offline", "disabled"] = DEFAULT_MODE
    """``offline`` (default: ``wandb sync`` uploads it later), ``online`` (needs ``wandb login``) or ``disabled``."""
    capture_video: bool = False
    """Record evaluation episodes as mp4s (ManiSkill's ``RecordEpisode``) into
    ``<run_dir>/videos/step_<n>/<condition>/`` (as ``fixture-bench train --capture-video``); step 0 is the policy the
    removal starts from. Needs a render backend that works (docs/watching_runs.md)."""
    capture_video_steps: tuple[int, ...] = ()
    """The evaluated points to record: 0 (the starting policy) or checkpoints the profile evaluates; default the first
    and the last (before and after the removal)."""
    capture_video_episodes: int = 1
    """How many of each recorded point's evaluation episodes to record (its first ones, in seed order)."""


def schedule_for(protocol: RemovalProtocol, num_envs: int) -> StepwiseRetreat:
    """The task's retreat schedule, in each env's own control steps."""
    if protocol.interval_steps % num_envs:
        raise ValueError(f"interval_steps={protocol.interval_steps} must be a multiple of num_envs={num_envs} (each env "
                         "counts its own steps)")
    return StepwiseRetreat(step_m=protocol.step_m, interval_steps=protocol.interval_steps // num_envs,
                           max_distance_m=protocol.retreats * protocol.step_m, speed_m_per_s=protocol.speed_m_per_s,
                           remove_at_end=True)


def variant_env_kwargs(variant: str, protocol: RemovalProtocol, num_envs: int, field_config: Optional[dict] = None) -> dict:
    """gym.make kwargs of the removal run's training envs; ``field_config``: the field's (that of the card's
    ``evaluation_condition_field``, so training and evaluation meet the same field)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown removal variant {variant!r}; allowed: {', '.join(VARIANTS)}")
    kw: dict = {"fixture_schedule": schedule_for(protocol, num_envs), "potential_field": variant != "removal"}
    if variant != "removal" and field_config is not None:
        kw["field_config"] = dict(field_config)
    if variant == "removal+pf-fade":
        kw["field_fade"] = FieldFade(start_steps=protocol.removal_steps // num_envs,
                                     duration_steps=max(1, protocol.fade_steps // num_envs))
    return kw


def distance_at(protocol: RemovalProtocol, step: int) -> float:
    """The fixture's scheduled retreat (metres) after ``step`` training steps: the task's schedule, counted in
    training steps (as one env would count them)."""
    return float(schedule_for(protocol, 1).displacement_m(torch.tensor([step]))[0])


def run_name(card: TaskCard, variant: str, seed: int) -> str:
    return f"{card.name}__sac__{variant}__seed{seed}"


def removal_main(cfg: RemovalConfig) -> dict:
    from fixture_bench.learners.runlog import list_checkpoints, load_resume_state
    from fixture_bench.learners.sac import SACConfig

    note_run_start()  # the result names the code that ran, not a commit made meanwhile
    card = resolve_task(cfg.task)
    if card.removal is None:
        raise ValueError(f"task card {card.name!r} has no [removal] table")
    prof = card.profile(cfg.profile)
    for k in ("interval_steps", "after_steps", "fade_steps", "checkpoint_interval_steps"):
        check_count(k, getattr(cfg, k), optional=True)
    check_count("num_envs", cfg.num_envs)
    check_count("eval_num_envs", cfg.eval_num_envs)
    check_evaluation(card, cfg.eval_num_envs, prof.evaluation_episodes)
    track = check_track_args(cfg.track, cfg.wandb_project, cfg.wandb_entity, cfg.wandb_mode)
    overrides = {k: getattr(cfg, k) for k in ("interval_steps", "after_steps", "fade_steps") if getattr(cfg, k) is not None}
    protocol = dataclasses.replace(card.removal, **overrides)
    check_capture_episodes(cfg.capture_video, cfg.capture_video_steps, cfg.capture_video_episodes, prof.evaluation_episodes)
    interval = card_or(cfg.checkpoint_interval_steps, card.protocol.checkpoint_interval_steps)
    # the points the evaluation will evaluate: step 0 (the starting policy), then the profile's of the run's checkpoints
    chosen = capture_steps(cfg.capture_video_steps, _evaluated_points(
        prof, expected_checkpoints(protocol.total_steps, interval, cfg.num_envs))) if cfg.capture_video else ()
    src = Path(cfg.from_run)
    stored_path = src / "config.json"
    if not (stored_path.is_file() and (src / "resume.pt").is_file()):
        raise ValueError(f"--from-run {str(src)!r} is not a finished training run folder (config.json and resume.pt)")
    if not list_checkpoints(src):
        raise ValueError(f"--from-run {str(src)!r} has no checkpoints/step_*.pt (the starting policy it evaluates)")
    if not cfg.resume:
        load_resume_state(src / "resume.pt", "sac")  # a foreign or corrupted file is refused before any env starts
    stored = json.loads(stored_path.read_text())
    if stored.get("algo") != "sac" or stored.get("env_id") != card.env_id or stored.get("fixture") != "optimal":
        raise ValueError(f"--from-run {str(src)!r} is a {stored.get('algo')} run of {stored.get('env_id')} with fixture="
                         f"{stored.get('fixture')!r}; removal starts from SAC on {card.env_id} with the optimal fixture")
    seed = int(stored["seed"])
    if cfg.field_geometry == "context" and cfg.variant == "removal":
        raise ValueError("field_geometry='context' shapes the field; variant 'removal' has none")
    label = cfg.variant + (CONTEXT_SUFFIX if cfg.field_geometry == "context" else "")
    path = result_path(cfg.results_dir, card, "sac", label, cfg.profile, seed)
    check_result_free(path, cfg.overwrite)
    if cfg.capture_video:
        # a resumed (or an earlier) run's folder may hold videos of these points: refused now, not after the training
        check_videos_free(cfg.runs_dir / run_name(card, label, seed), chosen, cfg.overwrite)
        check_render_backend()

    env_kwargs = dict(stored["env_kwargs"])
    field_config = card.condition_kwargs(card.removal.evaluation_condition_field).get("field_config")
    env_kwargs.update(variant_env_kwargs(cfg.variant, protocol, cfg.num_envs, field_config))
    inferred = None
    if cfg.field_geometry == "context":
        inferred = context_field_geometry(card)
        env_kwargs["field_geometry"] = inferred
    fields = {f.name for f in dataclasses.fields(SACConfig)}
    hyper = {k: v for k, v in stored.items() if k in fields and k not in (
        "env_kwargs", "total_timesteps", "run_name", "runs_dir", "resume", "num_envs", "checkpoint_interval_steps",
        "exp_name", "init_from", "buffer_size", "learning_starts", "device")}
    hyper["hidden"] = tuple(hyper["hidden"])
    lcfg = SACConfig(**hyper, env_kwargs=env_kwargs, total_timesteps=protocol.total_steps, num_envs=cfg.num_envs,
                     checkpoint_interval_steps=interval, runs_dir=cfg.runs_dir, run_name=run_name(card, label, seed), resume=cfg.resume,
                     exp_name=f"sac-{label}", init_from=None if cfg.resume else src / "resume.pt",
                     learning_starts=0)
    torch.set_num_threads(1)
    with tracking(None if track is None else dataclasses.replace(track, config=harness_config(cfg, card))):
        return _train_and_evaluate(cfg, card, prof, protocol, lcfg, src, stored, seed, label, inferred, path)


def _train_and_evaluate(cfg: RemovalConfig, card: TaskCard, prof, protocol: RemovalProtocol, lcfg, src: Path,
                        stored: dict, seed: int, label: str, inferred: Optional[BoxGeometry], path: Path) -> dict:
    from fixture_bench.learners import load_policy
    from fixture_bench.learners.runlog import list_checkpoints, write_eval_scalars
    from fixture_bench.learners.sac import train

    summary = train(lcfg)  # --track: the learner's Run opens the W&B run in the removal run's folder
    run_dir = Path(summary["run_dir"])

    ckpts = {int(p.stem.split("_")[1]): p for p in list_checkpoints(run_dir)}
    steps = prof.evaluated_steps(tuple(sorted(ckpts)))
    cond = card.removal.evaluation_condition_field if cfg.variant == "removal+pf" else card.removal.evaluation_condition
    extra = {"field_geometry": inferred} if inferred is not None and cfg.variant == "removal+pf" else {}
    t0 = time.perf_counter()
    rows = []
    # step 0: the policy the removal starts from (the source run's last checkpoint), already in the end's world
    start = max(list_checkpoints(src), key=lambda p: int(p.stem.split("_")[1]))
    points = [(0, start)] + [(s, ckpts[s]) for s in steps]
    videos = {}
    if cfg.capture_video:  # the points checked before training, now against the run's own checkpoints
        seeds = tuple(card.episode_seeds("evaluation", cfg.capture_video_episodes, 0))
        videos = {s: seeds for s in capture_steps(cfg.capture_video_steps, _evaluated_points(prof, tuple(sorted(ckpts))))}
    bar = progress(len(points), f"removal {card.name} {label} seed {seed}", "checkpoints")
    with Evaluator(card, cond, num_envs=cfg.eval_num_envs, extra_env_kwargs=extra, record_video=bool(videos)) as ev:
        for s, ckpt in points:
            before_videos(ev, run_dir, s, cond, videos)
            stats = ev.run(load_policy(ckpt), prof.evaluation_episodes)
            bar.update(1)
            row = stats.summary(s) | {"fixture_distance_m": distance_at(protocol, s)}
            rows.append(row)
            after_videos(run_dir, s, cond, row, videos)
            print(f"[removal {card.name} {label} seed {seed}] step {s} (fixture {row['fixture_distance_m'] * 100:.0f} cm "
                  f"away) in {cond}: {card.metric} {row[card.metric]:.2f} over {row['episodes']} episodes", flush=True)
    bar.close()
    # the removal's evaluation beside its training curve in TensorBoard (and W&B with --track), with the fixture's distance
    write_eval_scalars(run_dir, [(s, {**p, "fixture_distance_m": row["fixture_distance_m"]})
                                 for (s, p), row in zip(eval_points(rows, card.metric), rows)])
    training = {"run_dir": str(run_dir), "from_run": str(src), "from_config": stored, "summary": summary,
                "removal": dataclasses.asdict(protocol), "card_removal": dataclasses.asdict(card.removal),
                "evaluated_in": cond, "start_checkpoint": str(start), "field_geometry": cfg.field_geometry,
                "field_half_size_m": list(inferred.half_size_m) if inferred is not None else None, "checkpoints_saved": sorted(ckpts), "budget_steps": protocol.total_steps,
                "training_curve": _training_curve(run_dir)}
    finished = summary["finished"] and protocol == card.removal
    result = build_result(card, learner="sac", condition=label, profile=prof, seed=seed, reward_mode=stored["reward_mode"],
                          env_steps=max(ckpts), finished=finished, curves={label: rows}, training=training,
                          evaluation_wall_time_s=time.perf_counter() - t0, training_wall_time_s=float(summary["wall_time_s"]),
                          evaluation_num_envs=cfg.eval_num_envs)
    write_result_file(path, result, cfg.overwrite)
    print(f"wrote {path}", flush=True)
    return result


def _evaluated_points(prof, checkpoints: tuple[int, ...]) -> tuple[int, ...]:
    """The steps a removal run's evaluation evaluates: 0 (the policy it starts from), then the profile's of its
    checkpoints."""
    return (0, *prof.evaluated_steps(checkpoints))


def context_field_geometry(card: TaskCard) -> BoxGeometry:
    """The fixture's box as the context camera sees it at the optimal pose (one CPU env, the card's first
    evaluation seed's layout; the fixture's shape does not depend on the layout)."""
    import gymnasium as gym

    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   **card.condition_kwargs("optimal"))
    try:
        env.reset(seed=card.evaluation_seeds[0])
        half = env.unwrapped.infer_fixture_geometry()[0].tolist()
    finally:
        env.close()
    return BoxGeometry(tuple(float(h) for h in half))


def _training_curve(run_dir: Path) -> list[dict]:
    """(step, success rate over the log's window) rows of the run's JSONL log."""
    out = []
    log = run_dir / "log.jsonl"
    for line in log.read_text().splitlines() if log.is_file() else []:
        row = json.loads(line)
        if "success_rate" in row and row["success_rate"] is not None and math.isfinite(row["success_rate"]):
            out.append({"step": row["step"], "success_rate": row["success_rate"]})
    return out


def main(cfg: RemovalConfig) -> dict | int:
    return report_errors("fixture-bench removal", removal_main, cfg)


if __name__ == "__main__":
    out = main(tyro.cli(RemovalConfig))
    raise SystemExit(out if isinstance(out, int) else 0)
