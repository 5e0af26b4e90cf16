"""What every task's scripted policies share, and the registry through which a task's scripted file offers them.

Scripted policies use only what a policy may see (the noisy estimate, proprioception, the held object's pose):
each task's fixture probe and the strongest no-fixture searches we could write. They are batched state machines
in torch (no loop over envs) that map the named observation extras (``obs["extra"]`` of ``obs_mode="state_dict"``,
or the same dict from :func:`observation_extras`) to actions. The harness and the outer loop reuse the probes as
their cheap inner loop.

A task offers its policies and its funnel plan with :func:`register_task` in its own file of this package (or of
an outside package: importing that file registers them); nothing here lists the tasks.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
import torch
from mani_skill.utils.registration import REGISTERED_ENVS

from fixture_bench.scene.agents import EE_DELTA_POS_LIMIT_M
from fixture_bench.tasks.base import FixtureTaskEnv

ACTION_SCALE_M = EE_DELTA_POS_LIMIT_M
"""pd_ee_delta_pos_held: ±1 = ±2 cm target delta; no policy here commands more than that per step."""
ROT_SCALE_RAD = 0.1
"""pd_ee_delta_pose_held: ±1 = ±0.1 rad of rotation per step (ManiSkill's range, unchanged)."""


def observation_extras(env: FixtureTaskEnv) -> dict[str, torch.Tensor]:
    """The policy-visible named extras of the current state (never the true positions)."""
    info = env.get_info()
    extras = env._get_obs_extra(info)
    return {k: v for k, v in extras.items() if not k.endswith("_true")}


def toward(current: torch.Tensor, target: torch.Tensor, max_step_m: float) -> torch.Tensor:
    """Action that asks for ``target`` from ``current``, each component limited to ``max_step_m``."""
    delta = (target - current).clamp(-max_step_m, max_step_m)
    return (delta / ACTION_SCALE_M).clamp(-1, 1)


def push_down(steps_in_phase: torch.Tensor, push_step_m: float, wiggle_m: float, wiggle_period_steps: int) -> torch.Tensor:
    """Action that pushes straight down, the hand circling with radius ``wiggle_m`` (a delta per step that
    traces the circle; 0: x-y left compliant, the arm yields to the chamfer). The wiggle frees a peg that has
    jammed in the bore."""
    ang = 2 * math.pi * steps_in_phase.float() / wiggle_period_steps
    step = 2 * math.sin(math.pi / wiggle_period_steps) * wiggle_m
    circle = torch.stack([-torch.sin(ang), torch.cos(ang)], -1) * step / ACTION_SCALE_M
    down = torch.full_like(circle[:, :1], -push_step_m / ACTION_SCALE_M)
    return torch.cat([circle, down], -1)


def episode_limit(env) -> int:
    """The control steps of ``env``'s episodes: its time limit (ManiSkill's ``TimeLimitWrapper``, which gymnasium's
    ``spec.max_episode_steps`` does not show), or the registered length. Raises ``ValueError`` if it has neither."""
    w = env
    while w is not None:
        limit = getattr(w, "_max_episode_steps", None)
        if limit:
            return int(limit)
        w = getattr(w, "env", None)
    spec = REGISTERED_ENVS.get(env.unwrapped.spec.id) if env.unwrapped.spec is not None else None
    if spec is None or not spec.max_episode_steps:
        raise ValueError(f"{env!r} has no time limit and no registered episode length: pass max_steps")
    return int(spec.max_episode_steps)


class TcpRelativeActions:
    """Wraps a policy written for the IK modes (each action a delta from the current TCP: ManiSkill's pd_ee_delta_pos,
    ``use_target=False``) for an impedance mode, whose action moves the accumulated target instead: the action sent
    is the one that puts the target at TCP + delta, ``a + (tcp - target) / ACTION_SCALE_M``, clipped to ±1. Unwrapped,
    such a policy's "delta = goal - position" integrates the compliant hand's lag into the target (it winds up and
    circles the goal). The target is the commanded setpoint, the sum of the policy's own clamped deltas; it is read
    from the controller. Translation only (the first three action dims)."""

    def __init__(self, policy, env):
        self.policy, self.env = policy, env.unwrapped
        if getattr(self.env.agent.controller.controllers["arm"].config, "planar_pitch", False):
            # its action is (dx, dz, dpitch): the rebasing below reads the first three dims as (dx, dy, dz)
            raise ValueError(f"TcpRelativeActions rebases (dx, dy, dz) actions; {self.env.control_mode!r} takes (dx, dz, "
                             "dpitch): run policies written for its accumulated target (WithCommandedTarget) instead")

    def reset(self, mask=None):
        self.policy.reset(mask)

    def __call__(self, extra):
        a = self.policy(extra)
        arm = self.env.agent.controller.controllers["arm"]
        tcp, _ = arm.tcp_pose_at_base()
        target, _ = arm.target_pose_at_base
        out = a.clone()
        out[:, :3] = (a[:, :3] + (tcp - target).to(a.device) / ACTION_SCALE_M).clamp(-1, 1)
        return out


COMMANDED_TARGET_KEY = "tcp_target_pos"
"""The extra that :class:`WithCommandedTarget` adds: the impedance target's position, world frame (n, 3)."""
COMMANDED_TARGET_QUAT_KEY = "tcp_target_quat"
"""The other extra it adds: the impedance target's orientation, wxyz quaternion, world frame (n, 4) (the base is
never rotated, so the base frame's; a 3-D mode holds it at reset)."""


class WithCommandedTarget:
    """Runs a policy written for an impedance mode's accumulated target (``fixture_bench.scripted.peg_insertion``'s
    ``*_accum`` policies): adds the commanded target, the setpoint its own actions have accumulated (the TCP at reset
    plus the sum of its deltas as the controller clamped them), to the extras under ``COMMANDED_TARGET_KEY``, in the
    world frame of the other extras, and its orientation under ``COMMANDED_TARGET_QUAT_KEY`` (the wrench's turn
    rotates it). The target is read from the controller, as a real impedance controller reports its equilibrium pose.
    The actions pass unchanged (robot-base axes, which these tasks align with the world's)."""

    def __init__(self, policy, env):
        self.policy, self.env = policy, env.unwrapped
        arm = self.env.agent.controller.controllers["arm"]
        if not hasattr(arm, "target_pose_at_base"):
            raise ValueError(f"WithCommandedTarget needs an impedance control mode; {self.env.spec.id} runs "
                             f"{self.env.control_mode!r}")
        q = self.env.agent.robot.pose.q
        if not torch.allclose(q.abs(), torch.tensor([1.0, 0.0, 0.0, 0.0], device=q.device).expand_as(q), atol=1e-6):
            raise ValueError(f"WithCommandedTarget: the robot base is rotated ({q.tolist()}); the actions are in its axes "
                             "and the extras in the world's")

    def reset(self, mask=None):
        self.policy.reset(mask)

    def __call__(self, extra):
        target, quat = self.env.agent.controller.controllers["arm"].target_pose_at_base
        return self.policy(extra | {COMMANDED_TARGET_KEY: target + self.env.agent.robot.pose.p, COMMANDED_TARGET_QUAT_KEY: quat})


def commanded_target(extra: dict) -> torch.Tensor:
    """The commanded target's position from the extras; a clear error where the policy runs without it."""
    if COMMANDED_TARGET_KEY not in extra:
        raise ValueError(f"this policy moves the impedance target it commanded: run it under an impedance mode, wrapped "
                         f"in WithCommandedTarget (the extras lack {COMMANDED_TARGET_KEY!r})")
    return extra[COMMANDED_TARGET_KEY]


def commanded_target_quat(extra: dict) -> torch.Tensor:
    """The commanded target's orientation (wxyz) from the extras; a clear error where the policy runs without it."""
    if COMMANDED_TARGET_QUAT_KEY not in extra:
        raise ValueError(f"this policy turns the impedance target it commanded: run it under an impedance mode, wrapped "
                         f"in WithCommandedTarget (the extras lack {COMMANDED_TARGET_QUAT_KEY!r})")
    return extra[COMMANDED_TARGET_QUAT_KEY]


def run_scripted_episodes(env, policy, seeds, fixture: str | None = None, fixture_pose=None, max_steps: int | None = None,
                          info_keys: tuple[str, ...] = ()):
    """Run one episode per seed on a single (``num_envs=1``) unwrapped-able env; returns a dict of numpy arrays:
    ``success_once``, ``success_at_end``, ``steps`` (first success step or episode length), and ``final_<key>``, the
    last step's value, for each of ``info_keys`` (e.g. the wrench's ``bolt_angle_deg``)."""
    base = env.unwrapped
    horizon = max_steps or episode_limit(env)
    succ_once, succ_end, steps = [], [], []
    finals = {k: [] for k in info_keys}
    for seed in seeds:
        opts = {}
        if fixture is not None:
            opts["fixture"] = fixture
        if fixture_pose is not None:
            opts["fixture_pose"] = fixture_pose
        env.reset(seed=int(seed), options=opts)
        policy.reset()
        once, first = False, horizon
        info = {}
        for t in range(horizon):
            action = policy(observation_extras(base))
            _, _, _, _, info = env.step(action)
            s = bool(np.asarray(info["success"]).reshape(-1)[0])
            if s and not once:
                once, first = True, t + 1
        succ_once.append(once)
        succ_end.append(bool(np.asarray(info["success"]).reshape(-1)[0]))
        steps.append(first)
        for k in info_keys:
            finals[k].append(float(np.asarray(info[k]).reshape(-1)[0]))
    out = {"success_once": np.array(succ_once), "success_at_end": np.array(succ_end), "steps": np.array(steps)}
    return out | {f"final_{k}": np.array(v) for k, v in finals.items()}




@dataclass(frozen=True)
class FunnelPlan:
    """What the funnel evidence of one task runs and how it is judged."""

    probe: str
    """The fixture probe (a key of ``fixture_bench.scripted.scripted_policies()``), run under every ``PROBE_MODES``."""
    searches: tuple[str, ...]
    """The no-fixture strategies, run with no fixture; the best of them is the "none" the targets judge."""
    extra_runs: tuple[tuple[str, str], ...]
    """Further (policy, fixture) runs reported beside them."""
    targets: Mapping[str, float]
    """The issue's targets: ``probe_optimal_min``, ``probe_none_max``, ``probe_blocking_max``, ``best_search_none_max``,
    ``probe_minus_best_search_min`` (a key left out is not judged)."""
    parameters: Callable[[object], dict]
    """The env's parameters that decide whether the fixture funnels (they go in the table)."""
    results_subdir: str
    """Where the task's funnel result files go, below the leaderboards folder (``<leaderboards>/results/<this>``)."""
    table: str
    """The generated table's file name in the leaderboards folder."""
    accumulated: Mapping[str, str] = dataclasses.field(default_factory=dict)
    """The version of each of the plan's policies written for an impedance mode's accumulated target (the IK-mode
    policy's name -> that version's name); the funnel evidence runs them with ``--accumulated-target-policies``."""
    accumulated_extra_searches: tuple[str, ...] = ()
    """No-fixture strategies that set runs beside the mapped searches (those with no IK-mode counterpart)."""



def ee_action_limit_mm(env) -> float:
    """The hand's translation per control step at action ±1, mm: the IK modes' ``pos_upper``, the impedance modes'
    ``pos_limit_m`` (a delta of the accumulated target)."""
    arm = env.unwrapped.agent.controller.controllers["arm"].config
    return float(arm.pos_limit_m if hasattr(arm, "pos_limit_m") else arm.pos_upper) * 1000


def noise_and_timing(env) -> dict:
    """The parameters every task's table shows: the estimate's noise, the motor noise and the simulation's timing."""
    base = env.unwrapped
    c, u = base.cfg, base.uncertainty
    return {
        "sigma_along_mm": u.sigma_along_m * 1000,
        "sigma_across_mm": u.sigma_across_m * 1000,
        "sigma_vertical_mm": u.sigma_vertical_m * 1000,
        "motor_noise": u.motor_noise,
        # only where set, so that every earlier table's parameters stay as they were
        **({"motor_noise_rot": u.motor_noise_rot} if u.motor_noise_rot > 0 else {}),
        "sim_freq_hz": c.sim_freq,
        "control_freq_hz": c.control_freq,
        # the episodes' length as run: the env's time limit (a gym.make max_episode_steps overrides the registry's)
        "max_episode_steps": episode_limit(env),
    }


@dataclass(frozen=True)
class ScriptedTask:
    """What one task's scripted file registers."""

    env_id: str
    """The task's env ID."""
    policies: Mapping[str, Callable[..., Any]]
    """Scripted policies by name: a constructor taking ``num_envs`` and ``device`` (a class or a ``partial``)."""
    funnel: FunnelPlan | None
    """The task's funnel evidence plan (None: the task has none)."""


_TASKS: dict[str, ScriptedTask] = {}


def register_task(env_id: str, policies: Mapping[str, Callable[..., Any]], funnel: FunnelPlan | None = None) -> ScriptedTask:
    """Offer ``env_id``'s scripted policies and funnel plan to the harness, the funnel evidence and the outer loop.
    Registering the same env ID again replaces its entry (a reloaded module); a policy name bound to a different
    constructor by another task raises ``ValueError``."""
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"register_task: env_id must be a non-empty string, got {env_id!r}")
    if not isinstance(policies, Mapping) or not policies or not all(isinstance(k, str) and callable(v) for k, v in policies.items()):
        raise ValueError(f"register_task({env_id!r}): policies must be a non-empty mapping of names to constructors, got {policies!r}")
    if funnel is not None and not isinstance(funnel, FunnelPlan):
        raise ValueError(f"register_task({env_id!r}): funnel must be a FunnelPlan or None, got {funnel!r}")
    if funnel is not None and (funnel.probe not in policies or any(s not in policies for s in funnel.searches)):
        raise ValueError(f"register_task({env_id!r}): the funnel plan names policies the task does not register "
                         f"({', '.join(sorted({funnel.probe, *funnel.searches} - set(policies)))})")
    if funnel is not None:
        named = {*funnel.accumulated, *funnel.accumulated.values(), *funnel.accumulated_extra_searches}
        if named - set(policies):
            raise ValueError(f"register_task({env_id!r}): the funnel plan's accumulated-target set names policies the task "
                             f"does not register ({', '.join(sorted(named - set(policies)))})")
    for other in _TASKS.values():
        if other.env_id == env_id:
            continue
        for name, make in policies.items():
            if name in other.policies and other.policies[name] is not make:
                raise ValueError(f"scripted policy name {name!r} of {env_id} is already bound by {other.env_id} "
                                 f"to {other.policies[name]!r}")
    entry = ScriptedTask(env_id, dict(policies), funnel)
    _TASKS[env_id] = entry
    return entry


def registered_tasks() -> dict[str, ScriptedTask]:
    """Every registered task's entry by env ID (a copy)."""
    return dict(_TASKS)


def scripted_policies() -> dict[str, Callable[..., Any]]:
    """Every scripted policy of every registered task by name: name -> constructor taking ``num_envs`` and
    ``device`` (a class or a ``partial``)."""
    return {name: make for task in _TASKS.values() for name, make in task.policies.items()}


def funnel_plans() -> dict[str, FunnelPlan]:
    """The funnel plan of every registered task that has one, by env ID."""
    return {env_id: t.funnel for env_id, t in _TASKS.items() if t.funnel is not None}


def funnel_plan(env_id: str) -> FunnelPlan:
    """``env_id``'s funnel plan; ``ValueError`` naming the tasks that have one otherwise."""
    plans = funnel_plans()
    if env_id not in plans:
        raise ValueError(f"no funnel evidence plan for {env_id!r}; tasks with one: {', '.join(plans)}")
    return plans[env_id]
