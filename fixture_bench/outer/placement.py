"""The learned-fixture baseline (paper, Sections IV-A and V-B): for each episode's context, the fixture pose that
Q_w + CEM chooses, placed before the episode starts; evaluated through the harness as condition ``learned``.

- :class:`LearnedPlacement`: a fitted Q-network file (an outer run's ``qnet.pt``) and the CEM settings of its argmax.
- :class:`LearnedPlacementEnv`: a gymnasium wrapper of one CPU env. Every reset first resets the scene without a
  fixture, renders its context (``fixture_context()``, the depth image the outer loop saw), asks the placement
  for a pose in the table frame, and resets the same scene again (same seed) with the fixture there. A pose that
  does not fit the scene (``fixture_pose_feasible`` false) cannot be placed: that episode runs without a fixture,
  and its info says so (``placement_feasible`` 0), as an outer-loop round scores such a pose 0 without a run.
  Info entries every step: ``placement_feasible``, ``placement_error_xy_m`` (the chosen pose's (x, y) distance
  to the scene's optimal pose, both in the table frame).
- :func:`evaluate_learned`: the card's scripted probe (the cheap inner loop the Q-network was fitted with) in
  those envs, on the card's held-out evaluation seeds, into the same result file as every other row
  (``probe__learned__<profile>__seed0.json``), which also records the placement's file, hash and pose errors.
- :func:`train_learned`: SAC or PPO trained for the card's budget with every training episode's fixture placed so
  (the paper's learned-fixture row: the skill learnt with the fixture the outer loop chose), then evaluated with
  it like every trained row (``sac__learned__<profile>__seed<k>.json``). The run folder records the placement's
  identity (``env_wrapper.json``); ``--resume`` continues only with the same Q-network file and CEM seed.

    fixture-bench learned --task peg_insertion --qnet leaderboards/outer/runs/<run>/qnet.pt
    fixture-bench learned --task peg_insertion --qnet ... --learner sac --seed 0
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import gymnasium as gym
import numpy as np

from fixture_bench.cards import LEARNED_CONDITION
from fixture_bench.harness.baseline import BaselineConfig
from fixture_bench.outer.cem import CEMConfig
from fixture_bench.io import results_dir as default_results_dir, runs_dir as default_runs_dir
from fixture_bench.learners.tracking import DEFAULT_MODE, DEFAULT_PROJECT, check_track_args
PLACEMENT_INFO_KEYS = ("placement_feasible", "placement_error_xy_m")
"""Per-step info entries :class:`LearnedPlacementEnv` adds."""


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class LearnedPlacement:
    """A fitted Q_w and how its argmax is searched. Picklable: the network is loaded where it is first used (each
    spawned env worker loads its own copy)."""

    qnet_path: Path
    """A Q-network file written by ``QNet.save`` (an outer run's ``qnet.pt``)."""
    cem: CEMConfig = field(default_factory=CEMConfig)
    """The CEM settings of the argmax (the paper's six iterations)."""
    seed: int = 0
    """Seed of the CEM samples (the same context and seed give the same pose)."""
    feasible_only: bool = False
    """Search only the poses that can be placed in the episode's scene (``fixture_pose_feasible``): the outer loop
    scores an infeasible pose R^f = 0 before any run, so Q_w's argmax over the feasible poses is the argmax of the
    reward it was fitted to. Off: the paper's plain argmax of Q_w (a pose that does not fit runs without a fixture)."""

    def __post_init__(self):
        if not Path(self.qnet_path).is_file():
            raise ValueError(f"Q-network file {str(self.qnet_path)!r} does not exist (an outer run's qnet.pt)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")

    def load(self):
        from fixture_bench.outer.qnet import QNet

        return QNet.load(self.qnet_path)

    def describe(self) -> dict:
        """What a result file records of the placement."""

        net = self.load()
        from fixture_bench.io import shown_path

        shown = shown_path(self.qnet_path)  # a checkout's path reads anywhere
        return {"qnet": str(shown), "qnet_sha256": file_sha256(self.qnet_path), "cem_seed": self.seed,
                "feasible_only": self.feasible_only,
                "cem": {"num_samples": self.cem.num_samples, "num_elite": self.cem.num_elite,
                        "iterations": self.cem.iterations},
                "pose_box_low": net.pose_low.tolist(), "pose_box_high": net.pose_high.tolist(),
                "final_fit_mse": net.fit_history[-1]["mse"] if net.fit_history else None}


class LearnedPlacementEnv(gym.Wrapper):
    """One CPU env of a fixture-bench task whose fixture is placed at every reset where the learned placement puts
    it (see the module docstring). The env must be made with ``fixture="none"`` and ``fixture_frame="table"``."""

    def __init__(self, env: gym.Env, placement: LearnedPlacement):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "num_envs", 1) != 1 or getattr(base, "gpu_sim_enabled", False):
            raise ValueError("LearnedPlacementEnv wraps one CPU env (num_envs=1, physx_cpu): the context is rendered "
                             "with the CPU scene")
        if base.fixture_frame != "table":
            raise ValueError(f"LearnedPlacementEnv needs fixture_frame='table' (the outer loop's frame), got "
                             f"{base.fixture_frame!r}")
        self.placement = placement
        self.qnet = placement.load()
        names = tuple(base.fixture_pose_names)
        if len(names) != self.qnet.pose_low.numel():
            raise ValueError(f"the Q-network chooses {self.qnet.pose_low.numel()}-D poses; {base.spec.id if base.spec else base}"
                             f" has fixture poses {names}")
        self._rng: Optional[np.random.Generator] = None
        self._last = {"placement_feasible": 0.0, "placement_error_xy_m": float("nan")}
        self.last_pose: Optional[np.ndarray] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        opts = dict(options or {})
        owned = sorted(set(opts) & {"fixture", "fixture_pose"})
        if owned:
            raise ValueError(f"reset options {owned} are the learned placement's to set")
        if seed is not None:
            self._rng = np.random.default_rng(int(seed))
        else:
            # the two resets below must build the same scene: an unseeded reset draws its seed here (from the last
            # seeded reset's stream, or fresh entropy before any)
            if self._rng is None:
                self._rng = np.random.default_rng()
            seed = int(self._rng.integers(2**31 - 1))
        base = self.env.unwrapped
        obs, info = self.env.reset(seed=seed, options={**opts, "fixture": "none"})
        depth = base.fixture_context()[0].cpu().numpy().astype(np.float32)
        mask = self._feasible if self.placement.feasible_only else None
        pose = np.asarray(self.qnet.best_pose(depth, self.placement.cem, self.placement.seed, mask).x,
                          dtype=np.float64)
        optimal = base.optimal_fixture_pose[0].cpu().numpy().astype(np.float64)
        feasible = bool(base.fixture_pose_feasible(pose[None])[0])
        if feasible:
            obs, info = self.env.reset(seed=seed, options={**opts, "fixture": "custom", "fixture_pose": pose})
        self.last_pose = pose
        self._last = {"placement_feasible": float(feasible),
                      "placement_error_xy_m": float(np.linalg.norm(pose[:2] - optimal[:2]))}
        return obs, {**info, **self._last}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, **self._last}

    def _feasible(self, poses: np.ndarray) -> np.ndarray:
        # one env, M candidate poses: the task's check is per env (row i against env i's bodies), so one call each;
        # a few hundred per reset on the CPU, small beside the episode
        base = self.env.unwrapped
        return np.array([bool(base.fixture_pose_feasible(p[None])[0]) for p in np.asarray(poses, dtype=np.float64)])


@dataclass(frozen=True)
class LearnedPlacementWrapper:
    """The ``env_wrapper`` the harness's and the learners' envs take (picklable: each spawned worker wraps its env)."""

    placement: LearnedPlacement

    def __call__(self, env: gym.Env) -> LearnedPlacementEnv:
        return LearnedPlacementEnv(env, self.placement)

    def identity(self) -> dict:
        """What a training run records and checks on resume: the Q-network's content and the CEM's settings, not
        the file's path (a checkout may move)."""
        cem = self.placement.cem
        return {"wrapper": "learned_placement", "qnet_sha256": file_sha256(self.placement.qnet_path),
                "cem_seed": self.placement.seed, "feasible_only": self.placement.feasible_only,
                "cem": {"num_samples": cem.num_samples, "num_elite": cem.num_elite, "iterations": cem.iterations}}


def wrap_learned(placement: LearnedPlacement) -> LearnedPlacementWrapper:
    return LearnedPlacementWrapper(placement)


# --------------------------------------------------------------------------------------------- #
# The baseline's result file
# --------------------------------------------------------------------------------------------- #
@dataclass
class LearnedConfig:
    """The learned-fixture baseline: the fixture where a fitted Q_w + CEM places it, per episode, for the card's
    scripted probe (evaluated only) or for SAC / PPO (trained with it for the card's budget, then evaluated)."""

    qnet: Path
    """The Q-network file (an outer run's ``qnet.pt``), fitted on this task's rounds."""
    task: str = "peg_insertion"
    """Task card name, env ID or card path."""
    learner: Literal["probe", "sac", "ppo"] = "probe"
    """``probe`` (the card's scripted probe, no training) or ``sac`` / ``ppo`` (trained with the placement)."""
    seed: Optional[int] = None
    """Training seed (one of the card's ``training_seeds``); default the card's first."""
    profile: str = "quick"
    """Evaluation profile (how many held-out episodes, which checkpoints)."""
    cem_seed: int = 0
    """Seed of the CEM samples."""
    feasible_only: bool = False
    """Search only poses that fit the episode's scene (``LearnedPlacement.feasible_only``)."""
    eval_num_envs: int = 2
    """Evaluation envs (CPU worker processes); each episode's context is its own."""
    episodes_from: Literal["evaluation", "validation"] = "evaluation"
    """The card's seeds the evaluation episodes come from (``fixture-bench evaluate --episodes-from``): ``evaluation``
    for a leaderboard row, ``validation`` to choose between placement variants (not into the leaderboard's folder)."""
    first_episode: int = 0
    """Skip this many of the range's first seeds (``fixture-bench evaluate --first-episode``)."""
    num_envs: int = 1
    """Training envs (CPU worker processes) of ``sac`` / ``ppo``."""
    training_steps: Optional[int] = None
    """Training budget of ``sac`` / ``ppo`` in env steps; default the card's (a smaller one: a result marked unfinished)."""
    checkpoint_interval_steps: Optional[int] = None
    """Checkpoint interval of ``sac`` / ``ppo`` in env steps; default the card's."""
    learner_args: str = ""
    """Further options of ``sac`` / ``ppo`` as on its command line (as ``fixture-bench train --learner-args``)."""
    runs_dir: Optional[Path] = None
    """Folder of the training run folders; default ``runs/``."""
    resume: bool = False
    """Continue the killed ``sac`` / ``ppo`` run of this task and seed (with the same Q-network and CEM seed)."""
    results_dir: Optional[Path] = None
    """Folder of the task folders of result files; default ``leaderboards/results``."""
    overwrite: bool = False
    """Replace an existing result file (refused otherwise)."""
    track: bool = False
    """Log the ``sac`` / ``ppo`` run to Weights & Biases, as ``fixture-bench train --track`` (``pip install
    'fixture-bench[track]'``): its ``train/*`` and ``eval/*``, config, card and commit, in ``<run_dir>/wandb``. The
    probe trains nothing: refused there."""
    wandb_project: str = DEFAULT_PROJECT
    """W&B project of ``--track``."""
    wandb_entity: Optional[str] = None
    """W&B entity (user or team) of ``--track``; default your W&B default entity."""
    wandb_mode: Literal["online", "offline", "disabled"] = DEFAULT_MODE
    """``offline`` (the default: ``wandb sync`` uploads it later), ``online`` (needs ``wandb login``) or ``disabled``."""

    capture_video: bool = False
    """Record evaluation episodes of the ``sac`` / ``ppo`` run as mp4s, as ``fixture-bench train --capture-video``
    (``<run_dir>/videos/step_<n>/learned/``; the fixture where the placement put it). The probe: refused."""
    capture_video_steps: tuple[int, ...] = ()
    """The evaluated checkpoints to record; default the first and the last."""
    capture_video_episodes: int = 1
    """How many of each recorded checkpoint's evaluation episodes to record (its first ones, in seed order)."""

    def track_options(self) -> dict:
        """The ``--track`` options, checked (``tracking.check_track_args``), as ``TrainConfig``'s fields."""
        check_track_args(self.track, self.wandb_project, self.wandb_entity, self.wandb_mode)
        return {"track": self.track, "wandb_project": self.wandb_project, "wandb_entity": self.wandb_entity,
                "wandb_mode": self.wandb_mode}


def evaluate_learned(cfg: LearnedConfig) -> tuple[dict, Path]:
    import torch

    from fixture_bench.cards import resolve_task
    from fixture_bench.harness.evaluate import ProbePolicy, evaluate_policy

    torch.set_num_threads(1)
    card = resolve_task(cfg.task)
    placement = LearnedPlacement(Path(cfg.qnet), seed=cfg.cem_seed, feasible_only=cfg.feasible_only)
    t0 = time.perf_counter()
    # the probe reads its extras from the flat state, laid out as in the no-fixture condition
    policy = ProbePolicy(card, "none", cfg.eval_num_envs)
    result, path = evaluate_policy(
        policy, card, LEARNED_CONDITION, learner="probe", seed=_seed(cfg, card), profile=cfg.profile, env_steps=0,
        num_envs=cfg.eval_num_envs, results_dir=cfg.results_dir or default_results_dir(), overwrite=cfg.overwrite,
        cross_evaluate=False, env_wrapper=wrap_learned(placement), extra_info_keys=PLACEMENT_INFO_KEYS,
        training={"placement": placement.describe()}, episodes_from=cfg.episodes_from, first_episode=cfg.first_episode)
    row = result["curve"][-1]
    feas = row["episode_final_placement_feasible"]
    err = row["episode_final_placement_error_xy_m"]
    print(f"[learned {card.name}] {card.metric} {result['final'][card.metric]:.2f} over {row['episodes']} episodes; "
          f"placed {int(sum(feas))}/{len(feas)}; median (x, y) error to the optimal pose {np.median(err) * 1000:.1f} mm; "
          f"{time.perf_counter() - t0:.0f} s; wrote {path}", flush=True)
    return result, path


def _seed(cfg: LearnedConfig, card) -> int:
    seed = card.training_seeds[0] if cfg.seed is None else cfg.seed
    if seed not in card.training_seeds:
        raise ValueError(f"seed={seed!r} is not one of task card {card.name!r}'s training_seeds {list(card.training_seeds)}")
    return seed


def train_learned(cfg: LearnedConfig) -> dict:
    """SAC / PPO trained and evaluated with the learned placement (see the module docstring); returns the result."""
    from fixture_bench.cards import resolve_task
    from fixture_bench.harness.train import TrainConfig, train_main

    card = resolve_task(cfg.task)
    placement = LearnedPlacement(Path(cfg.qnet), seed=cfg.cem_seed, feasible_only=cfg.feasible_only)
    wrapper = wrap_learned(placement)
    tcfg = TrainConfig(task=cfg.task, learner=cfg.learner, condition=LEARNED_CONDITION, seed=_seed(cfg, card),
                       profile=cfg.profile, eval_num_envs=cfg.eval_num_envs, results_dir=cfg.results_dir or default_results_dir(),
                       episodes_from=cfg.episodes_from, first_episode=cfg.first_episode,
                       overwrite=cfg.overwrite, num_envs=cfg.num_envs, training_steps=cfg.training_steps,
                       checkpoint_interval_steps=cfg.checkpoint_interval_steps,
                       learner_args=cfg.learner_args, runs_dir=cfg.runs_dir or default_runs_dir(), resume=cfg.resume,
                       capture_video=cfg.capture_video, capture_video_steps=cfg.capture_video_steps,
                       capture_video_episodes=cfg.capture_video_episodes,  # checked by train_main before training
                       **cfg.track_options())  # --track: train_main's, so the learner's train/* and eval/* reach W&B
    return train_main(tcfg, env_wrapper=wrapper, extra_info_keys=PLACEMENT_INFO_KEYS,
                      training_extra={"placement": placement.describe()})


def run_learned(cfg: LearnedConfig) -> dict:
    cfg.track_options()  # W&B options without --track, or --track without wandb: refused before any work
    if cfg.learner == "probe":
        trained_only = [k for k, v in (("training_steps", cfg.training_steps), ("learner_args", cfg.learner_args),
                                       ("checkpoint_interval_steps", cfg.checkpoint_interval_steps),
                                       ("runs_dir", cfg.runs_dir), ("resume", cfg.resume), ("track", cfg.track),
                                       ("capture_video", cfg.capture_video),
                                       ("capture_video_steps", cfg.capture_video_steps)) if v]
        if cfg.capture_video_episodes != 1:
            trained_only.append("capture_video_episodes")
        if cfg.num_envs != 1:
            trained_only.append("num_envs")
        if trained_only:
            raise ValueError(f"{trained_only} are options of a trained learner (sac / ppo); the probe is not trained")
        return evaluate_learned(cfg)[0]
    if cfg.learner not in ("sac", "ppo"):
        raise ValueError(f"unknown learner {cfg.learner!r}; allowed: probe, sac, ppo")
    return train_learned(cfg)


def main(cfg: LearnedConfig) -> dict:
    return run_learned(cfg)


# --------------------------------------------------------------------------------------------- #
# The baseline as users run it (baselines/learned.py)
# --------------------------------------------------------------------------------------------- #
@dataclass(kw_only=True)
class LearnedBaselineConfig(BaselineConfig):
    """The ``learned`` condition of a task card: every learner and training seed with the fixture where a fitted
    Q_w + CEM places it."""

    qnet: Path
    """The Q-network file (an outer run's ``qnet.pt``), fitted on this task's rounds."""
    cem_seed: int = 0
    """Seed of the CEM samples."""
    feasible_only: bool = False
    """Search only poses that fit the episode's scene (``LearnedPlacement.feasible_only``)."""


def run_learned_baseline(cfg: LearnedBaselineConfig) -> list[Path]:
    """Run what is missing of the ``learned`` condition (``harness.baseline.run_baseline``'s loop): a result that
    exists is skipped, a killed training run resumes, a finished one without a result is evaluated."""
    from fixture_bench.harness.baseline import run_baseline
    from fixture_bench.harness.train import PROBE

    if cfg.reward_mode != "sparse":
        raise ValueError(f"reward_mode={cfg.reward_mode!r}: the learned placement runs the sparse track (the one its "
                         "Q-network was fitted on)")

    def run_one(learner: str, seed: int, run_dir: Path) -> dict:
        common = dict(qnet=cfg.qnet, task=cfg.task, learner=learner, seed=seed, profile=cfg.profile,
                      cem_seed=cfg.cem_seed, feasible_only=cfg.feasible_only, eval_num_envs=cfg.eval_num_envs,
                      results_dir=cfg.results_dir)
        if learner == PROBE:
            return run_learned(LearnedConfig(**common))
        return run_learned(LearnedConfig(**common, num_envs=cfg.num_envs, runs_dir=cfg.runs_dir, resume=run_dir.is_dir(),
                                         training_steps=cfg.training_steps,
                                         checkpoint_interval_steps=cfg.checkpoint_interval_steps, **cfg.track_options()))

    return run_baseline(LEARNED_CONDITION, cfg, run_one)
