"""Train Stable-Baselines3's SAC on a fixture-bench task and enter it on the leaderboard (docs/submit.md).

    python examples/sb3_sac.py --task peg_insertion --condition optimal --seed 0      # trains, saves checkpoints
    fixture-bench evaluate --task peg_insertion --condition optimal --seed 0 --learner sb3-sac \\
        --policy examples.sb3_sac:load_policy --checkpoints runs/sb3/peg_insertion__optimal__seed0 \\
        --learner-version "stable-baselines3 2.9.2" --learner-settings "$(cat runs/sb3/.../meta/settings.json)"

(the training prints the exact ``fixture-bench evaluate`` line to enter its run). An outside method as a user of
SB3 would write it: one ``make_single_env`` (numpy in and out, gymnasium's API), SB3's own ``SAC`` and
``VecNormalize``, a checkpoint every card interval (``sb3_sac_<steps>_steps.zip``, the name SB3's
``CheckpointCallback`` gives), and ``load_policy(path)``, the factory ``fixture-bench evaluate --policy`` calls
for each checkpoint. The settings (``SETTINGS``) are what the SB3 cross-check study (``studies/sb3_crosscheck.py`` until 38e2adf,
docs/inner_loop.md) found SB3 needs to learn the peg as our SAC does: SB3's temperature started at our 0.2
(``ent_coef="auto_0.2"``; SB3's ``"auto"`` starts at 1.0 and reached 0.00 on the peg), one gradient update per 2
env steps (at the peg card's 2 per step SB3 reached 0.00, without our critics' layer norm and target clipping),
observations normalized by running statistics.

The factory reads no pickle: the policy's weights come from the zip's ``policy.pth`` (SB3's
``load_from_zip_file(load_data=False)``, which loads them with ``weights_only=True``), the observation normalizer
and the action bounds from an ``.npz`` beside it (``obs_norm/``, read with ``allow_pickle=False``). Needs
``stable-baselines3`` (the ``dev`` extra pins 2.9.2).
"""

from __future__ import annotations

import json
import shlex
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

LEARNER = "sb3-sac"
SETTINGS = {
    "gamma": 0.8, "learning_rate": 3e-4, "batch_size": 256, "learning_starts": 1000, "train_freq": 2,
    "gradient_steps": 1, "tau": 0.005, "ent_coef": "auto_0.2", "target_entropy": "auto", "net_arch": [256, 256],
    "normalize_obs": True,
}
"""SB3 SAC's settings (SB3's own names) and the observation normalization; recorded in the result as given."""
PREFIX = "sb3_sac"


@dataclass
class Config:
    task: str = "peg_insertion"
    """Task card name, env ID or card path."""
    condition: str = "optimal"
    """The card's condition to train in."""
    seed: int = 0
    """Training seed (one of the card's training_seeds)."""
    total_timesteps: Optional[int] = None
    """Training budget; default the card's (a smaller one is for smoke tests: its row is marked unfinished)."""
    out_dir: Path = Path("runs/sb3")
    """Folder of the run folders (``<task>__<condition>__seed<k>``), each holding the checkpoints."""


def make_env(card, condition: str):
    from fixture_bench import make_single_env

    return make_single_env(card.env_id, obs_mode="state", reward_mode="sparse", max_episode_steps=card.max_episode_steps,
                           **card.condition_kwargs(condition))


def train(cfg: Config) -> Path:
    """Train SB3's SAC for the budget, a checkpoint every card interval; returns the run folder."""
    import stable_baselines3
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from fixture_bench.cards import resolve_task
    from fixture_bench.learners.runlog import env_reset_seed

    card = resolve_task(cfg.task)
    if cfg.seed not in card.training_seeds:
        raise ValueError(f"seed={cfg.seed} is not one of the card's training_seeds {list(card.training_seeds)}")
    card.condition_kwargs(cfg.condition)  # an unknown condition fails here, before training
    budget = cfg.total_timesteps or card.protocol.training_steps
    every = card.protocol.checkpoint_interval_steps  # the card's checkpoints, so the curves compare step for step
    run = Path(cfg.out_dir) / f"{card.name}__{cfg.condition}__seed{cfg.seed}"
    if run.exists():
        raise FileExistsError(f"{run} exists; give another --out-dir or remove it")
    (run / "obs_norm").mkdir(parents=True)
    (run / "meta").mkdir()
    torch.set_num_threads(1)
    venv = DummyVecEnv([lambda: make_env(card, cfg.condition)])
    venv = VecNormalize(venv, norm_obs=SETTINGS["normalize_obs"], norm_reward=False)
    venv.seed(env_reset_seed(cfg.seed, 0))  # training episodes draw seeds far from the card's evaluation seeds
    sb3 = {k: v for k, v in SETTINGS.items() if k not in ("net_arch", "normalize_obs")}
    model = SAC("MlpPolicy", venv, buffer_size=budget, seed=cfg.seed, device="cpu", verbose=0,
                policy_kwargs={"net_arch": list(SETTINGS["net_arch"])}, **sb3)

    class Checkpoints(BaseCallback):
        """The model and the normalizer's statistics every ``every`` env steps (one env: calls are env steps)."""

        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                name = f"{PREFIX}_{self.num_timesteps}_steps"
                self.model.save(run / f"{name}.zip")
                rms = venv.obs_rms
                space = venv.action_space
                np.savez(run / "obs_norm" / f"{name}.npz", mean=rms.mean, var=rms.var, epsilon=venv.epsilon,
                         clip_obs=venv.clip_obs, action_low=space.low, action_high=space.high,
                         net_arch=np.array(SETTINGS["net_arch"]))
            return True

    t0 = time.perf_counter()
    model.learn(total_timesteps=budget, callback=Checkpoints(), log_interval=10_000)
    wall = time.perf_counter() - t0
    venv.close()
    (run / "meta" / "settings.json").write_text(json.dumps(SETTINGS) + "\n")
    (run / "meta" / "training.json").write_text(json.dumps(
        {"task": card.name, "condition": cfg.condition, "seed": cfg.seed, "budget_steps": budget, "wall_time_s": wall,
         "version": f"stable-baselines3 {stable_baselines3.__version__}"}) + "\n")
    enter = ["fixture-bench", "evaluate", "--task", cfg.task, "--condition", cfg.condition, "--seed", str(cfg.seed),
             "--learner", LEARNER, "--policy", "examples.sb3_sac:load_policy", "--checkpoints", str(run),
             "--learner-version", f"stable-baselines3 {stable_baselines3.__version__}",
             "--learner-settings", json.dumps(SETTINGS), "--training-wall-time-s", f"{wall:.1f}"]
    print(f"[{LEARNER} {card.name} {cfg.condition} seed {cfg.seed}] {budget} steps in {wall:.0f} s; enter it with:\n"
          f"  {shlex.join(enter)}", flush=True)
    return run


def load_policy(path: str):
    """The factory of ``fixture-bench evaluate --policy examples.sb3_sac:load_policy``: one checkpoint file
    (``<run>/sb3_sac_<steps>_steps.zip``) -> a policy from a float32 ``(n, obs_dim)`` numpy batch to ``(n, action_dim)``
    actions, SB3's deterministic ones on the normalized observation. No pickle is read."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.sac.policies import SACPolicy

    path = Path(path)
    norm_path = path.parent / "obs_norm" / f"{path.stem}.npz"
    with np.load(norm_path, allow_pickle=False) as z:
        norm = {k: z[k] for k in z.files}
    _, params, _ = load_from_zip_file(path, load_data=False, device="cpu")  # weights only (weights_only=True)
    obs_space = gym.spaces.Box(-np.inf, np.inf, norm["mean"].shape, np.float32)
    act_space = gym.spaces.Box(norm["action_low"], norm["action_high"], dtype=np.float32)
    policy = SACPolicy(obs_space, act_space, lambda _: 0.0, net_arch=[int(n) for n in norm["net_arch"]])
    policy.load_state_dict(params["policy"])
    policy.set_training_mode(False)
    mean, std = norm["mean"], np.sqrt(norm["var"] + norm["epsilon"])
    clip = float(norm["clip_obs"])

    def act(obs: np.ndarray) -> np.ndarray:
        o = np.clip((obs - mean) / std, -clip, clip).astype(np.float32)  # VecNormalize.normalize_obs
        with torch.no_grad():
            action, _ = policy.predict(o, deterministic=True)
        return action

    return act


if __name__ == "__main__":
    import tyro

    train(tyro.cli(Config))
