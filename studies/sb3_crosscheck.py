"""Cross-check of our SAC (``fixture_bench.learners.sac``) against Stable-Baselines3's, under the same task card,
condition, budget and hyperparameters; the SB3 policy is evaluated by the harness into a result file (learner
``sb3-sac``), so it sits on the leaderboard beside ours.

    python studies/sb3_crosscheck.py --task peg_insertion --condition optimal --seed 0        # the card's 40k steps
    python studies/sb3_crosscheck.py --task peg_insertion --seed 0 --utd-ratio 0.5          # one update per 2 steps

Matched to our SAC's settings for the card (``SACConfig`` with the card's ``[learners.sac]``; ``sb3_hyperparameters``):
discount, Adam's learning rate, batch, random steps first, the update-to-data ratio (SB3's ``train_freq`` and
``gradient_steps``: 0.5 -> one update every 2 env steps, 2 -> two updates every step), hidden layers, automatic
entropy tuning from our initial temperature (``ent_coef="auto_0.2"``: SB3's ``"auto"`` starts at 1.0, and with it
SB3 fell far below ours; docs/inner_loop.md, "the SB3 cross-check"), soft target
updates, a buffer as large as the budget, observations normalized by running statistics (VecNormalize;
ours: the same idea in ``nets.Preprocess``), truncation bootstrapped (SB3's ``handle_timeout_termination``). Not
matched: our critics' layer norm and return-range clipping (SB3 has neither). Needs ``stable-baselines3`` (the
``dev`` extra pins it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import tyro

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import load_card
from fixture_bench.harness.evaluate import evaluate_policy
from fixture_bench.results.store import check_result_free, result_path
from fixture_bench.learners import card_settings
from fixture_bench.learners.runlog import env_reset_seed
from fixture_bench.learners.sac import SACConfig
from fixture_bench.vector.single_env import make_single_env
from fixture_bench.io import results_dir as default_results_dir, runs_dir as default_runs_dir

LEARNER = "sb3-sac"


def sb3_hyperparameters(card, utd_ratio: Optional[float] = None) -> dict:
    """SB3 SAC's keyword arguments matching our SAC on ``card`` (``SACConfig`` with the card's ``[learners.sac]``);
    ``utd_ratio`` overrides the card's update-to-data ratio. A setting SB3 cannot express is a ``ValueError``."""
    settings = card_settings(card, "sac") | ({} if utd_ratio is None else {"utd_ratio": float(utd_ratio)})
    sac = SACConfig(**settings)
    sac.check()  # our SAC's own bounds (utd_ratio finite and > 0) before SB3's
    utd = sac.utd_ratio
    # SB3 updates gradient_steps times every train_freq env steps: a whole number of either
    if utd >= 1 and float(utd).is_integer():
        train_freq, gradient_steps = 1, int(utd)
    elif utd < 1 and float(1 / utd).is_integer():
        train_freq, gradient_steps = int(1 / utd), 1
    else:
        raise ValueError(f"utd_ratio={utd!r} has no SB3 equivalent: allowed a whole number of updates per step, or one "
                         f"update every whole number of steps (e.g. 2, 1, 0.5, 0.25)")
    if not sac.policy_lr == sac.q_lr == sac.alpha_lr:
        raise ValueError(f"SB3 uses one learning rate; the card's SAC has policy_lr={sac.policy_lr}, q_lr={sac.q_lr}, "
                         f"alpha_lr={sac.alpha_lr}")
    if sac.target_entropy_per_dim != -1.0:  # SB3's "auto" is -|A|; another target needs the task's action size here
        raise ValueError(f"target_entropy_per_dim={sac.target_entropy_per_dim!r} is not mapped to SB3: only -1 (SB3's "
                         f"target_entropy='auto')")
    return dict(gamma=sac.gamma, learning_rate=sac.policy_lr, batch_size=sac.batch_size,
                learning_starts=sac.learning_starts, train_freq=train_freq, gradient_steps=gradient_steps, tau=sac.tau,
                n_steps=sac.n_step, target_entropy="auto",
                ent_coef=f"auto_{sac.init_alpha}", policy_kwargs={"net_arch": list(sac.hidden)})


@dataclass
class CrossCheckConfig:
    task: str = "peg_insertion"
    """Task card name, env ID or card path."""
    condition: str = "optimal"
    """The card's condition to train and evaluate in."""
    seed: int = 0
    """Training seed (one of the card's training_seeds)."""
    total_timesteps: Optional[int] = None
    """Training budget; default the card's (a smaller one is for smoke tests: its result is marked unfinished)."""
    profile: str = "quick"
    """Evaluation profile (its episodes; the final policy only)."""
    utd_ratio: Optional[float] = None
    """Gradient updates per env step; default the card's SAC setting (ours for this task)."""
    eval_num_envs: int = 2
    """Envs of the evaluation."""
    results_dir: Path = field(default_factory=default_results_dir)
    """Folder of the task folders of result files."""
    models_dir: Path = field(default_factory=lambda: default_runs_dir() / "sb3")
    """Where the trained SB3 model and its normalizer statistics are saved."""
    overwrite: bool = False
    """Replace an existing result file."""


def main(cfg: CrossCheckConfig) -> dict:
    from stable_baselines3 import SAC
    from stable_baselines3 import __version__ as sb3_version
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    card = load_card(cfg.task)
    if cfg.seed not in card.training_seeds:
        raise ValueError(f"seed={cfg.seed} is not one of the card's training_seeds {list(card.training_seeds)}")
    card.profile(cfg.profile)  # an unknown profile fails here, before the training
    budget = cfg.total_timesteps or card.protocol.training_steps
    hyper = sb3_hyperparameters(card, cfg.utd_ratio)
    path = result_path(cfg.results_dir, card, LEARNER, cfg.condition, cfg.profile, cfg.seed)
    check_result_free(path, cfg.overwrite)
    torch.set_num_threads(1)
    kwargs = card.condition_kwargs(cfg.condition) | {"max_episode_steps": card.max_episode_steps}
    # training resets draw their seeds far above the evaluation seeds, as our learners' do
    venv = VecNormalize(DummyVecEnv([lambda: make_single_env(card.env_id, obs_mode="state", reward_mode="sparse", **kwargs)]),
                        norm_obs=True, norm_reward=False)
    venv.seed(env_reset_seed(cfg.seed, 0))
    model = SAC("MlpPolicy", venv, buffer_size=budget, seed=cfg.seed, device="cpu", verbose=0, **hyper)
    t0 = time.perf_counter()
    model.learn(total_timesteps=budget, log_interval=10_000)
    train_s = time.perf_counter() - t0
    out = Path(cfg.models_dir) / f"{card.name}__{LEARNER}__{cfg.condition}__seed{cfg.seed}"
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    venv.training = False

    def policy(obs: torch.Tensor) -> torch.Tensor:
        o = venv.normalize_obs(np.asarray(obs, dtype=np.float32))
        action, _ = model.predict(o, deterministic=True)
        return torch.as_tensor(action, dtype=torch.float32)

    result, written = evaluate_policy(policy, card, cfg.condition, learner=LEARNER, seed=cfg.seed, profile=cfg.profile,
                                      env_steps=budget, num_envs=cfg.eval_num_envs, results_dir=cfg.results_dir,
                                      overwrite=cfg.overwrite, cross_evaluate=False, training_wall_time_s=train_s,
                                      training={"library": "stable-baselines3", "version": sb3_version, "budget_steps": budget,
                                                "model": str(out / "model.zip"), "hyperparameters": hyper})
    print(f"[{LEARNER} {card.name} {cfg.condition} seed {cfg.seed}] {budget} steps in {train_s:.0f} s; {card.metric} "
          f"{result['final'][card.metric]:.2f} over {result['final']['episodes']} episodes; wrote {written}", flush=True)
    venv.close()
    return result


if __name__ == "__main__":
    main(tyro.cli(CrossCheckConfig))
