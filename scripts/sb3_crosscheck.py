"""Cross-check of our SAC (``fixture_bench.learners.sac``) against Stable-Baselines3's, under the same task card,
condition, budget and hyperparameters; the SB3 policy is evaluated by the harness into a result file (learner
``sb3-sac``), so it sits on the leaderboard beside ours.

    python scripts/sb3_crosscheck.py --task peg_insertion --condition optimal --seed 0        # the card's 40k steps

Matched to our SACConfig defaults: discount 0.8, Adam 3e-4, batch 256, 1000 random steps first, one gradient
update every 2 env steps (our utd_ratio 0.5), two 256-unit hidden layers, automatic entropy tuning from our
initial temperature (``ent_coef="auto_0.2"``: SB3's ``"auto"`` starts at 1.0, and with it SB3 fell far below ours;
README, "the SB3 cross-check"), soft target
updates 0.005, a buffer as large as the budget, observations normalized by running statistics (VecNormalize;
ours: the same idea in ``nets.Preprocess``), truncation bootstrapped (SB3's ``handle_timeout_termination``). Not
matched: our critics' layer norm and return-range clipping (SB3 has neither). Needs ``stable-baselines3`` (the
``dev`` extra pins it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import tyro

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import load_card
from fixture_bench.harness.evaluate import evaluate_policy
from fixture_bench.harness.results import RESULTS_DIR, check_result_free, result_path
from fixture_bench.leaderboard_io import REPO_ROOT
from fixture_bench.learners.runlog import env_reset_seed
from fixture_bench.learners.sac import SACConfig
from fixture_bench.single_env import make_single_env

LEARNER = "sb3-sac"
HYPER = dict(gamma=0.8, learning_rate=3e-4, batch_size=256, learning_starts=1000, train_freq=2, gradient_steps=1, tau=0.005,
             ent_coef=f"auto_{SACConfig.init_alpha}", policy_kwargs={"net_arch": [256, 256]})
"""SB3 SAC's settings, matched to our SACConfig defaults (module docstring)."""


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
    eval_num_envs: int = 2
    """Envs of the evaluation."""
    results_dir: Path = RESULTS_DIR
    """Folder of the task folders of result files."""
    models_dir: Path = REPO_ROOT / "runs" / "sb3"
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
    path = result_path(cfg.results_dir, card, LEARNER, cfg.condition, cfg.profile, cfg.seed)
    check_result_free(path, cfg.overwrite)
    torch.set_num_threads(1)
    kwargs = card.condition_kwargs(cfg.condition) | {"max_episode_steps": card.max_episode_steps}
    # training resets draw their seeds far above the evaluation seeds, as our learners' do
    venv = VecNormalize(DummyVecEnv([lambda: make_single_env(card.env_id, obs_mode="state", reward_mode="sparse", **kwargs)]),
                        norm_obs=True, norm_reward=False)
    venv.seed(env_reset_seed(cfg.seed, 0))
    model = SAC("MlpPolicy", venv, buffer_size=budget, seed=cfg.seed, device="cpu", verbose=0, **HYPER)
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
                                                "model": str(out / "model.zip"), "hyperparameters": HYPER})
    print(f"[{LEARNER} {card.name} {cfg.condition} seed {cfg.seed}] {budget} steps in {train_s:.0f} s; {card.metric} "
          f"{result['final'][card.metric]:.2f} over {result['final']['episodes']} episodes; wrote {written}", flush=True)
    venv.close()
    return result


if __name__ == "__main__":
    main(tyro.cli(CrossCheckConfig))
