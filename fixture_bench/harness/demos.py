"""``fixture-bench demos``: the scripted probe's successful episodes as ManiSkill-format trajectories, for
imitation-learning users.

    fixture-bench demos --task peg_insertion --condition optimal --episodes 20 --out-dir demos/peg_optimal

Writes ``<out-dir>/<trajectory-name>.h5`` and ``.json`` with ManiSkill's ``RecordEpisode`` (actions, env states,
observations, rewards, success per step; the reset seed and the env kwargs in the JSON), keeping only the
episodes the probe completed. An episode ends at the probe's success (the env terminates there) or at the card's
``max_episode_steps``. Reset seeds start at ``seed_start``, outside the card's evaluation seeds, so an imitation
learner trained on the demos is still evaluated on held-out episodes. Replay one with ManiSkill's tool (importing
``fixture_bench`` first registers the tasks):

    python -c "import fixture_bench, sys; from mani_skill.trajectory.replay_trajectory import main, parse_args; \\
        main(parse_args(sys.argv[1:]))" --traj-path <out-dir>/<name>.h5 --count 1
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro

from fixture_bench.cards import resolve_task
from fixture_bench.io import check_out_dir, path_inside, safe_name


@dataclass
class DemosConfig:
    """Record the scripted probe's successful episodes of a task card's condition."""

    out_dir: Path
    """Folder of the trajectory files (created; existing files of the same name are an error)."""
    task: str = "peg_insertion"
    """Task card name, env ID or card path."""
    condition: str = "optimal"
    """The card's condition the probe runs in."""
    episodes: int = 20
    """Episodes attempted (only the successful ones are saved)."""
    seed_start: int = 20_000
    """Reset seed of the first episode (then +1 per episode); must avoid the card's evaluation seeds."""
    obs_mode: str = "state"
    """Observation mode recorded with the trajectories (``state``, ``state_dict``, ``rgb``, ...)."""
    trajectory_name: str = "probe"
    """Base name of the .h5 / .json pair: a plain file name (not empty, no '/', '\\', '..' or NUL)."""


def obs_modes() -> tuple[str, ...]:
    """The observation modes a task takes: ManiSkill's named ones; any ``+``-combination of its camera textures
    with ``state`` / ``state_dict`` is allowed too (``rgb+depth``, ``state+rgb``)."""
    from mani_skill.envs.sapien_env import BaseEnv

    return tuple(dict.fromkeys(m for m in (*BaseEnv.SUPPORTED_OBS_MODES, "rgbd") if m != "any_textures"))


def check_obs_mode(obs_mode: str) -> str:
    """``obs_mode`` if ManiSkill takes it; otherwise ``ValueError`` with what is allowed (ManiSkill's own check is an
    assert deep inside gym.make)."""
    from mani_skill.envs.utils.observations import ALL_VISUAL_TEXTURES

    parts = obs_mode.split("+") if isinstance(obs_mode, str) else None
    extra = {"state", "state_dict", "none", "pointcloud"}
    if not isinstance(obs_mode, str) or not (obs_mode in obs_modes() or (all(parts) and set(parts) <= extra | set(ALL_VISUAL_TEXTURES))):
        raise ValueError(f"--obs-mode {obs_mode!r} is not an observation mode; allowed: {', '.join(obs_modes())}, "
                         f"or textures {', '.join(ALL_VISUAL_TEXTURES)} joined by '+' (optionally with state or state_dict)")
    return obs_mode


def record_demos(cfg: DemosConfig) -> dict:
    import fixture_bench  # noqa: F401  (registers the tasks)
    from mani_skill.utils.wrappers.record import RecordEpisode

    from fixture_bench.scripted import scripted_policies
    from fixture_bench.scripted import observation_extras

    card = resolve_task(cfg.task)
    kwargs = card.condition_kwargs(cfg.condition)
    if not (isinstance(cfg.episodes, int) and cfg.episodes >= 1):
        raise ValueError(f"episodes must be an int >= 1, got {cfg.episodes!r}")
    seeds = list(range(cfg.seed_start, cfg.seed_start + cfg.episodes))
    clash = sorted(set(seeds) & set(card.evaluation_seeds))
    if cfg.seed_start < 0 or clash:
        raise ValueError(f"seed_start={cfg.seed_start} gives reset seeds {clash[:3]}... of the card's held-out evaluation "
                         "seeds (or is negative); pick seeds outside them")
    check_obs_mode(cfg.obs_mode)
    safe_name(cfg.trajectory_name, "--trajectory-name")
    out_dir = check_out_dir(cfg.out_dir)
    h5 = path_inside(out_dir, f"{cfg.trajectory_name}.h5", what="--trajectory-name")
    path_inside(out_dir, f"{cfg.trajectory_name}.json", what="--trajectory-name")
    if h5.exists() or h5.with_suffix(".json").exists():
        raise FileExistsError(f"refusing to overwrite the existing trajectory {h5}")
    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(card.env_id, num_envs=1, obs_mode=cfg.obs_mode, sim_backend="physx_cpu", render_backend="cpu",
                       max_episode_steps=card.max_episode_steps, **kwargs)
    env = RecordEpisode(env, str(out_dir), save_trajectory=True, trajectory_name=cfg.trajectory_name,
                        save_video=False, save_on_reset=False, record_reward=True,
                        source_type="motionplanning", source_desc=f"fixture-bench scripted probe {card.scripted_probe} "
                        f"in condition {cfg.condition!r} of task card {card.name}")
    policy = scripted_policies()[card.scripted_probe](num_envs=1)
    kept, lengths = [], []
    try:
        for seed in seeds:
            env.reset(seed=seed)
            policy.reset()
            base = env.unwrapped
            success = False
            for t in range(card.max_episode_steps):
                _, _, terminated, truncated, info = env.step(policy(observation_extras(base)))
                success = bool(np.asarray(info["success"]).reshape(-1)[0])
                if bool(np.asarray(terminated).any()) or bool(np.asarray(truncated).any()):
                    break
            env.flush_trajectory(save=success)
            if success:
                kept.append(seed)
                lengths.append(t + 1)
    finally:
        env.close()
    out = {"trajectory": str(h5), "attempted": len(seeds), "saved": len(kept), "seeds": kept, "lengths": lengths}
    print(f"saved {len(kept)}/{len(seeds)} successful probe episodes to {h5} (+ .json)")
    return out


def main(cfg: DemosConfig) -> dict | int:
    from fixture_bench.harness.train import report_errors

    return report_errors("fixture-bench demos", record_demos, cfg)


if __name__ == "__main__":
    out = main(tyro.cli(DemosConfig))
    raise SystemExit(out if isinstance(out, int) else 0)
