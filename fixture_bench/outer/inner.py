"""Inner loops of the outer loop: what one round runs on a scene with the fixture placed, turned into the
learning performance R^f in [0, 1] (paper, Section IV-A: "after a fixed number of inner-loop episodes, the
outer loop receives a reward R^f representing the inner-loop learning performance").

An inner loop is any callable with the ``InnerLoop`` signature: ``(card, layout_seed, fixture_pose, budget,
seed) -> InnerResult``. ``fixture_pose`` is in the **table frame** (the frame the outer loop chooses in: its
context image is what says where the hole is); ``budget`` is the inner loop's own unit (episodes for the
scripted probe; the learners will read it as environment steps). It must be picklable (the driver sends it to
spawned worker processes or Ray tasks) and deterministic for a given ``seed``.

``LearnerInner``: SAC or PPO trained from scratch for ``budget`` env steps with the fixture placed; R^f = its
last training episodes' success rate.

``ScriptedProbe``: the task card's scripted probe (``card.scripted_probe``) for ``budget`` episodes on the scene
``layout_seed``; R^f = the fraction of episodes that succeed at least once. An episode whose start makes the
pose infeasible (the peg's start height varies with the episode seed, and the wall must clear it) is counted
as a failure without being run: the fixture could not be placed for it.

Each worker process keeps one env per task (``task_env``): building one costs seconds, a reset milliseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fixture_bench.cards import TaskCard

_ENVS: dict[str, Any] = {}
"""Per-process cache: env ID -> the single CPU env rounds in this process share."""


@dataclass(frozen=True)
class InnerResult:
    """What one inner-loop run reports back to the outer loop."""

    performance: float
    """The learning performance, in [0, 1]: the outer loop's reward R^f."""
    episodes: int
    """Episodes the inner loop ran (not counting those skipped as infeasible)."""
    details: dict = field(default_factory=dict)
    """JSON-serialisable extras (per-episode outcomes, counts), stored with the round."""

    def __post_init__(self):
        if not (isinstance(self.performance, (int, float)) and math.isfinite(self.performance) and 0.0 <= self.performance <= 1.0):
            raise ValueError(f"InnerResult.performance must be a finite number in [0, 1], got {self.performance!r}")


class InnerLoop(Protocol):
    """The inner-loop interface the driver calls once per round (see the module docstring)."""

    name: str

    def __call__(self, card: TaskCard, layout_seed: int, fixture_pose: np.ndarray, budget: int, seed: int) -> InnerResult:
        ...


def task_env(card: TaskCard):
    """This process's CPU env for ``card``'s task: no fixture by default, poses in the table frame, the card's
    episode length, state-dict observations (what the scripted policies read)."""
    env = _ENVS.get(card.env_id)
    if env is None:
        import gymnasium as gym

        import fixture_bench  # noqa: F401  (registers the tasks)

        env = gym.make(card.env_id, num_envs=1, sim_backend="physx_cpu", render_backend="cpu", obs_mode="state_dict",
                       fixture="none", fixture_frame="table", max_episode_steps=card.max_episode_steps)
        _ENVS[card.env_id] = env
    return env


def reset_scene(env, layout_seed: int, episode_seed: int, fixture_pose=None):
    """Reset to the scene ``layout_seed`` with the episode randomness of ``episode_seed``; no fixture, or the
    fixture at ``fixture_pose`` (table frame)."""
    opts: dict[str, Any] = {"layout_seed": int(layout_seed)}
    if fixture_pose is None:
        opts["fixture"] = "none"
    else:
        opts["fixture_pose"] = np.asarray(fixture_pose, dtype=np.float64)  # float64: a float32 pi/2 lies outside the space
    return env.reset(seed=int(episode_seed), options=opts)


def pose_feasible(env, fixture_pose) -> bool:
    """Whether the fixture fits at ``fixture_pose`` (table frame) in the env's current scene."""
    return bool(env.unwrapped.fixture_pose_feasible(np.asarray(fixture_pose, dtype=np.float64)[None])[0])


def _check_round_args(layout_seed, fixture_pose, budget, seed) -> np.ndarray:
    for name, v, lo in (("layout_seed", layout_seed, 0), ("budget", budget, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    p = np.asarray(fixture_pose, dtype=np.float64)
    if p.ndim != 1 or not np.all(np.isfinite(p)):
        raise ValueError(f"fixture_pose must be a finite 1-D pose, got {fixture_pose!r}")
    return p


@dataclass(frozen=True)
class ScriptedProbe:
    """The card's scripted probe as an inner loop: ``budget`` episodes (reset seeds ``seed``, ``seed + 1``, ...)
    on the scene ``layout_seed``; R^f = the mean over episodes of 1 for a success (at any step) and, for a failure,
    ``near_credit * max(0, 1 - d / 4 cm)``, ``d`` the task's ``reference_distance`` (peg tip to hole, ...) at the
    episode's end and 4 cm the sparse reward's far radius. With ``near_credit = 0`` R^f is the success rate: on the
    peg task that is a needle in the pose space (about 4 mm of wall offset succeed), which 160 rounds never found; the
    credit makes a wall that stops the peg near the hole score more than one it slides past, so the landscape
    slopes toward the good band and stays discontinuous at it (a wall over the hole stops the peg short of it)."""

    name: str = "probe"
    """Name recorded with each round."""
    near_credit: float = 0.0
    """The most a failed episode earns for ending near its target, in [0, 1)."""

    def __post_init__(self):
        v = self.near_credit
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v < 1.0):
            raise ValueError(f"near_credit must be a number in [0, 1), got {v!r}")

    def __call__(self, card: TaskCard, layout_seed: int, fixture_pose: np.ndarray, budget: int, seed: int) -> InnerResult:
        from fixture_bench.harness.record import make_scripted_policy
        from fixture_bench.scripted import observation_extras

        pose = _check_round_args(layout_seed, fixture_pose, budget, seed)
        env = task_env(card)
        base = env.unwrapped
        policy = make_scripted_policy(card.scripted_probe, num_envs=1, device=base.device)
        from fixture_bench.tasks.base import FAR_DISTANCE_M

        outcomes: list[Any] = []  # True / False per run episode, None where the pose was infeasible
        end_distances: list[Any] = []  # reference_distance (m) at a failed episode's end; None otherwise
        for k in range(budget):
            s = seed + k
            reset_scene(env, layout_seed, s)
            if not pose_feasible(env, pose):
                outcomes.append(None)
                end_distances.append(None)
                continue
            reset_scene(env, layout_seed, s, pose)
            policy.reset()
            once = False
            for _ in range(card.max_episode_steps):
                _, _, _, _, info = env.step(policy(observation_extras(base)))
                if bool(np.asarray(info["success"]).reshape(-1)[0]):
                    once = True
                    break  # success at any step is what counts; the rest of the episode cannot change it
            outcomes.append(once)
            end_distances.append(None if once else float(np.asarray(info["reference_distance"]).reshape(-1)[0]))
        successes = sum(1 for o in outcomes if o)
        ran = sum(1 for o in outcomes if o is not None)
        credit = sum(self.near_credit * max(0.0, 1.0 - d / FAR_DISTANCE_M) for d in end_distances if d is not None)
        return InnerResult(performance=(successes + credit) / budget, episodes=ran,
                           details={"successes": successes, "infeasible_episodes": budget - ran, "outcomes": outcomes,
                                    "end_distances_m": end_distances, "near_credit": self.near_credit,
                                    "policy": card.scripted_probe})


@dataclass(frozen=True)
class LearnerInner:
    """A learner (SAC or PPO, ``fixture_bench.learners``) as an inner loop, the paper's setting: train from scratch
    for ``budget`` environment steps (with the card's settings of the learner) on the scene ``layout_seed`` (every episode of the run is that scene) with the
    fixture at the pose; R^f = the success rate of its last ``window_episodes`` training episodes (the learning
    performance after a fixed number of steps). An episode whose start the pose does not fit runs without the
    fixture (``infeasible_fixture="absent"``: a learner's autoresets cannot skip one), and counts as the learner
    met it. The run's folder is a temporary one: the round's record is what is kept."""

    name: str = "sac"
    """The learner: ``sac`` or ``ppo``."""
    window_episodes: int = 20
    """Training episodes at the end of the run whose success rate is R^f."""

    def __call__(self, card: TaskCard, layout_seed: int, fixture_pose: np.ndarray, budget: int, seed: int) -> InnerResult:
        import tempfile
        from pathlib import Path

        pose = _check_round_args(layout_seed, fixture_pose, budget, seed)
        from fixture_bench.learners import card_settings, config_class

        Config = config_class(self.name)
        if self.name == "sac":
            from fixture_bench.learners.sac import train
        else:
            from fixture_bench.learners.ppo import train
        env_kwargs = {"fixture_pose": tuple(float(v) for v in pose), "fixture_frame": "table",
                      "layout_seed": int(layout_seed), "infeasible_fixture": "absent",
                      "max_episode_steps": card.max_episode_steps}
        with tempfile.TemporaryDirectory(prefix="fixture_bench_round_") as tmp:
            cfg = Config(**card_settings(card, self.name), env_id=card.env_id, fixture="custom", env_kwargs=env_kwargs, seed=int(seed),
                         total_timesteps=int(budget), checkpoint_interval_steps=int(budget), num_envs=1,
                         success_window_episodes=self.window_episodes, runs_dir=Path(tmp),
                         run_name=f"round__{card.name}__layout{layout_seed}__seed{seed}")
            summary = train(cfg)
        rate = summary["success_rate_final_window"]
        return InnerResult(performance=0.0 if rate is None else float(rate), episodes=int(summary["episodes"]),
                           details={"learner": self.name, "env_steps": int(summary["env_steps"]),
                                    "window_episodes": self.window_episodes,
                                    "train_wall_s": float(summary["wall_time_s"])})


INNER_LOOPS: dict[str, Any] = {"probe": ScriptedProbe, "sac": lambda: LearnerInner("sac"), "ppo": lambda: LearnerInner("ppo")}
"""Inner loops by CLI name."""


def make_inner(name: str, probe_near_credit: float = 0.0) -> InnerLoop:
    """The inner loop ``name``; ``probe_near_credit`` is the probe's ``near_credit`` (the learners have none)."""
    if name not in INNER_LOOPS:
        raise ValueError(f"unknown inner loop {name!r}; allowed: {', '.join(INNER_LOOPS)}")
    if name == "probe":
        return ScriptedProbe(near_credit=probe_near_credit)
    if probe_near_credit:
        raise ValueError(f"probe_near_credit={probe_near_credit!r} applies to the probe inner loop, not {name!r}")
    return INNER_LOOPS[name]()
