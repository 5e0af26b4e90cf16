"""Robustness run (a benchmark, not a test): many random-action episodes over every fixture condition, checking
what must never happen.

    fixture-bench robustness                       # 1,000 episodes
    fixture-bench robustness --episodes 50 --memory-baseline-episodes 10
    fixture-bench robustness --resume leaderboards/results/robustness/partial/<run>.json
    python -m fixture_bench.robustness --control-mode pd_ee_impedance_pos_held   # an opt-in mode the task offers
    fixture-bench robustness --only-episodes 216 549 --no-write  # re-run two episodes of a run, as it ran them
    fixture-bench robustness --only-episodes 216 --no-write --no-rebuild-scene-each-episode  # of a run from before

Conditions (episode ``i`` runs condition ``i mod 14`` with seed ``seed + i``): fixture ``none``; each of
``optimal``, ``suboptimal``, ``blocking`` and ``custom`` (a random feasible pose from the pose space) with the
physical fixture alone, with fixture and potential field, and with the field alone (``physical_fixture=False``:
the field needs a fixture pose); and ``optimal`` under a fast removal schedule (the wall retreats during the
episode, the kinematic motion the removal curriculum uses). The fixture mode is switched by reset options, so
four envs (one per construction-time setting) serve all conditions and are built before the first episode.
Actions are uniform in [-1, 1] (``uniform``) or a random action held for 5-20 steps (``sticky``: pushes
into walls and the table the way learners do), alternating per pass over the conditions.

Checks, every control step (and after every reset); each check counts the episodes that broke it (and the
steps), and lists the first violating step of each such episode:
- ``non_finite``: no NaN/inf in the observation, the reward or any numeric info value;
- ``out_of_workspace``: the peg's centre stays where the robot can carry it (within ``reach_radius_m`` of the
  arm's shoulder) or where it can lie after a drop (above the table's top face), and never below the table's top
  inside the table's footprint;
- ``too_fast``: the peg's displacement over each control step, divided by the step's duration, stays below
  ``hand_speed_bound_m_s + sqrt(2 g max(0, z_free - z))``, where ``z_free`` is the highest the peg has been since
  it last sat in the grasp (``agent.is_grasping``): held, it moves with the hand; released, it keeps at most the
  hand's speed (restitution 0: a struck peg takes the striker's speed, not more) plus what falling from
  ``z_free`` adds (energy). While held, the height it is carried down does not count: the arm absorbs that
  energy. An ejection by a kinematic body, a squeeze between fingers and box, or a solver blow-up breaks it;
- ``physics_step_too_fast``: the same for the peg's displacement over each physics step (10 ms at 100 Hz; the bound
  of the control step it lies in; the positions come from the task's ``physics_step_hook``): a jump shorter than a
  control step is not averaged away. Its ``max_displacement_speed_over_bound`` (and ``too_fast``'s, per control
  step) is the largest ratio of that displacement speed to the bound; ``too_fast.max_speed_over_bound`` took the
  larger of the reported velocity and the control step's displacement;
- ``velocity_spike`` (a diagnostic: counted and listed, not a failure, ``DIAGNOSTIC_CHECKS``): the peg's velocity as
  PhysX reports it at the end of a control step beyond the same bound. It is not the peg's motion: with the TGS
  solver a peg squeezed by the fingers reports ~15-50 rad/s while its pose stays still, and a one-physics-step
  spike of several m/s when it is pressed against an edge while it moves 1-2 mm per physics step before and after
  (docs/impedance.md, episode 337: 3.93 m/s reported, 0.18 and 0.12 m/s moved). Runs before this rule
  (their files lack ``diagnostic_checks``) counted it as a failure;
- ``hand_too_fast``: the TCP's displacement per control step stays below ``hand_speed_bound_m_s`` (the arm itself:
  the IK of ``pd_ee_delta_pos`` can whip the simulated arm faster than a real Panda moves);
- ``hand_turns_too_fast`` (a diagnostic): the TCP's rotation angle over each physics step (from its orientation
  after each, the task's ``physics_step_hook``), divided by the physics step's duration, stays below
  ``hand_rotation_bound_rad_s`` (libfranka's Cartesian rotation limit): the arm itself turning faster than a real
  Panda's controller allows (it aborts the motion there). Measured from poses, not from PhysX's reported angular velocity;
- ``joint_too_fast`` (a diagnostic): each arm joint's position change over each physics step, divided by its
  duration, stays below its bound in ``joint_speed_bounds_rad_s`` (libfranka's joint velocity limits);
- ``blocked_success``: no success under the blocking fixture (insertion is geometrically impossible there; a
  success means the peg passed through the wall);
- ``exceptions``: nothing raises (recorded with its traceback; the run goes on with the next episode);
- ``memory``: resident memory (``/proc/self/statm``) at the end within ``max_rss_growth`` of memory after the
  first ``memory_baseline_episodes`` episodes of the process.

Progress is checkpointed atomically every ``checkpoint_every`` episodes to ``results/robustness/partial/``;
``--resume`` continues a run from its checkpoint (episodes are determined by their index: each starts from a rebuilt
scene, ``rebuild_scene_each_episode``, so the resumed run runs exactly the episodes the first one would have).
``--only-episodes 216 549 --no-write`` re-runs chosen episodes with every check, to trace them. The final result goes to
``leaderboards/results/robustness/<UTC>_<host>.json`` and ``leaderboards/robustness.md`` is regenerated.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import time
import traceback
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, Optional

import numpy as np
import torch
import tyro

from fixture_bench.io import atomic_write_json
from fixture_bench.results.store import SCHEMAS, write_result
from fixture_bench.results.tables import regenerate_table_after_run
from fixture_bench.results.provenance import describe_machine, host_kind, utc_timestamp
from fixture_bench.progress import progress
from fixture_bench.io import check_out_dir
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir

GRAVITY_M_S2 = 9.81
ACTION_STYLES = ("uniform", "sticky")


@dataclass(frozen=True)
class RobustnessConfig:
    """Settings of one robustness run."""

    episodes: int = 1000
    """Random-action episodes in total (over all conditions)."""
    env_id: Annotated[str, tyro.conf.arg(name="task")] = "FixturePegInsertion-v2"
    """Task to check (``--task`` on the command line: a card name, a card path or an env ID; kept as the env ID)."""
    control_mode: Optional[str] = None
    """The task's control mode (one of its ``supported_control_modes``, e.g. the peg's opt-in
    ``pd_ee_impedance_pos_held``); None: its default. The result file records it (and an impedance mode's config)."""
    env_kwargs_json: str = "{}"
    """Extra ``gym.make`` kwargs as JSON, e.g. '{"task_config": {"impedance_target_floor": "workspace_minus_lead"}}'
    (docs/impedance.md); not the ones the run sets itself (the control mode, the fixture, the field, the schedule, the
    backend). The result file records it (``config``), the env's control record and its whole task config
    (``task_config``, defaults included, and ``task_config_changed``: ``FixtureTaskEnv.task_config_record``)."""
    held_actor: str = "peg"
    """Attribute of the unwrapped env holding the free object that is tracked (position and velocity)."""
    seed: int = 0
    """Episode ``i`` resets with seed ``seed + i`` and draws its actions from ``[seed, i]``."""
    max_episode_steps: int = 100
    """Control steps per episode (the task's episode length); an episode ends earlier when it terminates."""
    hand_speed_bound_m_s: float = 2.0
    """Fastest the hand can move the peg, and so the fastest a peg it strikes can leave (restitution 0), m/s:
    Franka's Cartesian translation limit is 1.7 m/s (datasheet), plus
    0.3 m/s for the peg's centre swinging about the TCP (a lever of <= 6 cm at the wrist's 2.6 rad/s limit gives
    0.16). Measured under random pd_ee_delta_pos actions: TCP <= 1.02 m/s, peg displacement <= 1.2 m/s."""
    hand_rotation_bound_rad_s: float = 2.5
    """Fastest the TCP may turn, rad/s (the ``hand_turns_too_fast`` diagnostic): libfranka's Cartesian rotation limit,
    ``kMaxRotationalVelocity`` in ``include/franka/rate_limiting.h`` (2.5 rad/s before its packet-loss margin of
    3 packets x 1 ms x 25 rad/s^2 and its 1e-3 epsilon)."""
    joint_speed_bounds_rad_s: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
    """Fastest each of the 7 arm joints may move, rad/s, joint 1 first (the ``joint_too_fast`` diagnostic): libfranka's
    ``kMaxJointVelocity`` in ``include/franka/rate_limiting.h`` (2.175 for joints 1-4, 2.61 for 5-7, before its
    packet-loss margin of 3 packets x 1 ms x the joint's acceleration limit and its 1e-3 epsilon)."""
    reach_radius_m: float = 1.18
    """Farthest the peg's centre can be from the arm's shoulder while held, metres: the Panda's reach (0.855 m,
    datasheet) + flange to TCP (0.107 + 0.103 m in ManiSkill's panda) + TCP to the peg's centre (<= 0.06 m) +
    5 cm. (The arm does reach back over its own base: held pegs were seen at x = -1.36 m, behind the table.)"""
    shoulder_height_m: float = 0.333
    """Height of the Panda's shoulder (joint 2) above its base, metres."""
    table_x_range_m: tuple[float, float] = (-0.7245, 0.4845)
    """World x extent of the table's top face (ManiSkill's TableSceneBuilder collision box), metres; a dropped peg
    may lie or roll anywhere on it."""
    table_y_range_m: tuple[float, float] = (-1.209, 1.209)
    """World y extent of the table's top face, metres."""
    table_top_z_m: float = 0.0
    """Height of the table's top face, metres. Inside the footprint the peg's centre must stay above it (minus
    2 mm of contact tolerance); its radius keeps it 1 cm above when lying."""
    max_height_m: float = 1.55
    """Highest the peg's centre can be, metres: the shoulder's height (base <= 0.03 m + 0.333 m) plus
    ``reach_radius_m`` (1.18 m)."""
    memory_baseline_episodes: int = 100
    """Resident memory is first measured after this many episodes of the process (allocator warm-up)."""
    max_rss_growth: float = 0.05
    """Allowed growth of resident memory from the baseline to the end, as a fraction."""
    retreat_interval_steps: int = 10
    """Removal-schedule condition: control steps between two retreats of the wall."""
    retreat_step_m: float = 0.005
    """Removal-schedule condition: distance of each retreat, metres."""
    retreat_max_m: float = 0.03
    """Removal-schedule condition: total retreat, metres (reached in 60 of the episode's 100 steps)."""
    retreat_speed_m_s: float = 0.02
    """Removal-schedule condition: speed of the wall's motion, m/s (the removal curriculum's default)."""
    checkpoint_every: int = 25
    """Episodes between two checkpoints of the partial result."""
    max_exceptions: int = 20
    """Stop the run after this many exceptions (a broken env would only repeat them)."""
    max_violation_records: int = 200
    """Violations listed in detail in the result (all are counted)."""
    rebuild_scene_each_episode: bool = True
    """Rebuild the scene before every episode (the reset option ``reconfigure``), so an episode depends on its index
    alone. Without it PhysX keeps state across resets (its contact and broadphase state; positions, velocities and
    drive targets are reset): the same episode runs differently after another history (docs/impedance.md, measured:
    episode 216 of the peg's impedance run diverges from step 13), so it cannot be re-run alone and a resumed run
    is not the run it continues. False: the runs before the option (their files record no such field)."""
    only_episodes: Optional[tuple[int, ...]] = None
    """Re-run only these episode indices (each below ``episodes``), each as the full run runs it, to trace a
    violation; writes nothing (needs ``--no-write``). With ``rebuild_scene_each_episode`` an episode runs alone; without
    it the earlier episodes of the same env run first, unchecked, so its history is the full run's."""
    resume: Optional[Path] = None
    """A checkpoint (``results/robustness/partial/*.json``) to continue; the other settings must match it."""
    leaderboards_dir: Path = field(default_factory=default_leaderboards_dir)
    """Folder with ``robustness.md`` and ``results/robustness/``."""
    write: bool = True
    """Write the result file and the table (False: checkpoints and result are not written)."""
    accept_dirty: bool = False
    """Rebuild the table although a result in its folder (this one included) ran from uncommitted code; such rows
    are marked 'dirty, accepted'. Without it the result file is still written, and the table is left as it was."""

    def __post_init__(self):
        from fixture_bench.cards import resolve_task

        object.__setattr__(self, "env_id", resolve_task(self.env_id, "--task (RobustnessConfig.env_id)").env_id)
        if self.control_mode is not None:
            from mani_skill.utils.registration import REGISTERED_ENVS

            offered = REGISTERED_ENVS[self.env_id].cls.supported_control_modes
            if self.control_mode not in offered:
                raise ValueError(f"--control-mode {self.control_mode!r} is not a mode {self.env_id} offers; allowed: "
                                 f"{', '.join(offered)}")
        self.env_kwargs()  # checked before any work starts
        check_only_episodes(self)
        for k in ("episodes", "max_episode_steps", "memory_baseline_episodes", "checkpoint_every", "max_exceptions",
                  "retreat_interval_steps"):
            v = getattr(self, k)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"RobustnessConfig.{k} must be an int >= 1, got {v!r}")
        check_joint_speed_bounds(self.joint_speed_bounds_rad_s)
        for k in ("hand_speed_bound_m_s", "hand_rotation_bound_rad_s", "max_rss_growth", "retreat_step_m", "retreat_max_m", "retreat_speed_m_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RobustnessConfig.{k} must be a positive number, got {v!r}")
        for k in ("reach_radius_m", "shoulder_height_m", "max_height_m"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RobustnessConfig.{k} must be a positive number, got {v!r}")
        for k in ("table_x_range_m", "table_y_range_m"):
            lo, hi = getattr(self, k)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"RobustnessConfig.{k} must be (low, high) with low < high, got {getattr(self, k)!r}")


    def env_kwargs(self) -> dict:
        """``env_kwargs_json`` parsed: a JSON object whose keys are none of those the run sets itself."""
        try:
            extra = json.loads(self.env_kwargs_json)
        except (TypeError, json.JSONDecodeError) as e:
            raise ValueError(f"--env-kwargs-json is not JSON: {self.env_kwargs_json!r} ({e})") from e
        if not isinstance(extra, dict):
            raise ValueError(f"--env-kwargs-json must be a JSON object, got {self.env_kwargs_json!r}")
        taken = sorted(set(extra) & set(RUN_SETS_KWARGS))
        if taken:
            raise ValueError(f"--env-kwargs-json sets {taken}, which the run sets itself (use --control-mode for the "
                             f"mode); it may not set any of: {', '.join(RUN_SETS_KWARGS)}")
        return extra


ARM_JOINTS = 7
"""The Panda's arm joints (``joint_speed_bounds_rad_s`` has one bound each)."""


def check_joint_speed_bounds(bounds) -> None:
    """``joint_speed_bounds_rad_s``: 7 positive finite numbers (one per arm joint); ValueError naming the value and
    what is allowed."""
    allowed = f"{ARM_JOINTS} positive finite numbers, one per Panda arm joint (joint 1 first), rad/s"
    if not isinstance(bounds, (tuple, list)) or len(bounds) != ARM_JOINTS:
        raise ValueError(f"RobustnessConfig.joint_speed_bounds_rad_s must be {allowed}, got {bounds!r}")
    for b in bounds:
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b <= 0:
            raise ValueError(f"RobustnessConfig.joint_speed_bounds_rad_s must be {allowed}, got {b!r} in {list(bounds)!r}")


def check_only_episodes(cfg: RobustnessConfig) -> None:
    """``only_episodes``: None, or distinct ints in [0, episodes), without ``write`` or ``resume``; ValueError naming
    the value and what is allowed."""
    eps = cfg.only_episodes
    if eps is None:
        return
    allowed = f"a non-empty list of distinct episode indices in [0, {cfg.episodes - 1}] (--episodes {cfg.episodes})"
    if not isinstance(eps, (tuple, list)) or len(eps) == 0:
        raise ValueError(f"--only-episodes must be {allowed}, got {eps!r}")
    for e in eps:
        if not isinstance(e, int) or isinstance(e, bool) or not 0 <= e < cfg.episodes:
            raise ValueError(f"--only-episodes must be {allowed}, got {e!r} in {list(eps)!r}")
    if len(set(eps)) != len(eps):
        raise ValueError(f"--only-episodes must be {allowed}, got a repeated index in {list(eps)!r}")
    if cfg.write:
        raise ValueError("--only-episodes re-runs chosen episodes to trace them and writes no result file or table: "
                         "pass --no-write")
    if cfg.resume is not None:
        raise ValueError(f"--only-episodes and --resume {cfg.resume} exclude each other (a re-run has no checkpoint)")


def episode_plan(cfg: RobustnessConfig, start_episode: int = 0) -> list[tuple[int, bool]]:
    """(episode, checked) in the order they run: every episode from ``start_episode`` on, checked; with
    ``only_episodes`` those, and (without ``rebuild_scene_each_episode``) the earlier episodes of the same env before
    them, unchecked, so each runs after the history it had in the full run."""
    if cfg.only_episodes is None:
        return [(e, True) for e in range(start_episode, cfg.episodes)]
    wanted = set(cfg.only_episodes)
    if cfg.rebuild_scene_each_episode:
        return [(e, True) for e in sorted(wanted)]
    conds = conditions()
    keys = {conds[e % len(conds)].env_key for e in wanted}
    return [(e, e in wanted) for e in range(max(wanted) + 1) if conds[e % len(conds)].env_key in keys]


RUN_SETS_KWARGS = ("control_mode", "fixture", "physical_fixture", "potential_field", "fixture_schedule", "num_envs",
                   "sim_backend", "render_backend", "obs_mode")
"""``gym.make`` kwargs a robustness run sets itself (``make_envs``): ``env_kwargs_json`` may not name them."""


# --------------------------------------------------------------------------------------------- #
# Conditions
# --------------------------------------------------------------------------------------------- #
@dataclass(frozen=True)
class Condition:
    name: str
    fixture: str
    """Fixture mode, passed as a reset option."""
    physical_fixture: bool
    potential_field: bool
    retreat: bool = False
    """Under the removal schedule (the wall retreats during the episode)."""

    @property
    def env_key(self) -> tuple[bool, bool, bool]:
        return (self.physical_fixture, self.potential_field, self.retreat)


def conditions() -> tuple[Condition, ...]:
    out = [Condition("none", "none", True, False)]
    for mode in ("optimal", "suboptimal", "blocking", "custom"):
        out.append(Condition(mode, mode, True, False))
        out.append(Condition(f"{mode}+field", mode, True, True))
        out.append(Condition(f"{mode} field-only", mode, False, True))
    out.append(Condition("optimal+retreat", "optimal", True, False, retreat=True))
    return tuple(out)


def make_envs(cfg: RobustnessConfig) -> dict[tuple[bool, bool, bool], Any]:
    """One env per construction-time setting (physical fixture, field, schedule); modes switch at reset."""
    import gymnasium as gym

    import fixture_bench  # noqa: F401  (registers the tasks)
    from fixture_bench.scene.fixtures import StepwiseRetreat

    envs = {}
    for c in conditions():
        if c.env_key in envs:
            continue
        kw = dict(fixture="optimal", physical_fixture=c.physical_fixture, potential_field=c.potential_field)
        if c.retreat:
            kw["fixture_schedule"] = StepwiseRetreat(step_m=cfg.retreat_step_m, interval_steps=cfg.retreat_interval_steps,
                                                     max_distance_m=cfg.retreat_max_m, speed_m_per_s=cfg.retreat_speed_m_s)
        if cfg.control_mode is not None:
            kw["control_mode"] = cfg.control_mode
        env = gym.make(cfg.env_id, num_envs=1, sim_backend="physx_cpu", render_backend="cpu", obs_mode="state", **kw,
                       **cfg.env_kwargs())
        if not hasattr(env.unwrapped, cfg.held_actor):
            raise ValueError(f"{cfg.env_id} has no attribute {cfg.held_actor!r} to track (held_actor)")
        if not hasattr(env.unwrapped.agent, "is_grasping"):
            raise ValueError(f"{cfg.env_id}'s robot has no is_grasping(): the speed bound needs to know when the peg is held")
        arm_joint_indices(env.unwrapped)  # checked before the first episode
        envs[c.env_key] = env
    return envs


def arm_joint_indices(u) -> list[int]:
    """Positions in the robot's ``get_qpos()`` of its arm joints (``agent.arm_joint_names``, joint 1 first), one per
    ``joint_speed_bounds_rad_s`` entry; ValueError for a robot without 7 of them."""
    names = list(getattr(u.agent, "arm_joint_names", None) or [])
    active = [j.name for j in u.agent.robot.get_active_joints()]
    if len(names) != ARM_JOINTS or any(n not in active for n in names):
        raise ValueError(f"{type(u).__name__}'s robot has arm joints {names!r} (active joints {active!r}): the "
                         f"joint_too_fast diagnostic needs the Panda's {ARM_JOINTS}")
    return [active.index(n) for n in names]


def feasible_custom_pose(env, rng: np.random.Generator, tries: int = 500) -> np.ndarray:
    """A pose drawn uniformly from the pose space until ``fixture_pose_feasible`` accepts it in the current layout."""
    u = env.unwrapped
    space = u.fixture_pose_space
    for _ in range(tries):
        pose = rng.uniform(space.low, space.high).astype(np.float32)
        if bool(u.fixture_pose_feasible(pose)[0]):
            return pose
    raise RuntimeError(f"no feasible fixture pose in {tries} uniform draws from {space}")


# --------------------------------------------------------------------------------------------- #
# Checks
# --------------------------------------------------------------------------------------------- #
TABLE_CONTACT_TOLERANCE_M = 0.002


def workspace_violation(cfg: RobustnessConfig, p: np.ndarray, shoulder: np.ndarray) -> Optional[str]:
    """Why the peg's centre ``p`` is somewhere it should never be, or None. ``shoulder``: the arm's shoulder."""
    on_table_xy = (cfg.table_x_range_m[0] <= p[0] <= cfg.table_x_range_m[1]
                   and cfg.table_y_range_m[0] <= p[1] <= cfg.table_y_range_m[1])
    if on_table_xy and p[2] < cfg.table_top_z_m - TABLE_CONTACT_TOLERANCE_M:
        return "below the table's top"  # through the table: tunnelling
    if p[2] > cfg.max_height_m:
        return "above max_height_m"
    if on_table_xy or float(np.linalg.norm(p - shoulder)) <= cfg.reach_radius_m:
        return None
    if p[2] < cfg.table_top_z_m:
        return "off the table, below its top (fell or was thrown off)"
    return "beyond the arm's reach and off the table"


def rss_bytes() -> int:
    """Resident set size of this process, from /proc/self/statm (Linux)."""
    try:
        with open("/proc/self/statm") as f:
            resident_pages = int(f.read().split()[1])
    except OSError as e:
        raise RuntimeError(f"cannot read /proc/self/statm ({e}); the memory check needs Linux") from e
    return resident_pages * os.sysconf("SC_PAGE_SIZE")


def non_finite_keys(obs, reward, info: dict) -> list[str]:
    """Names of the observation, the reward and the numeric info entries that hold a NaN or inf."""
    bad = []

    def check(name, v):
        if isinstance(v, torch.Tensor):
            if v.is_floating_point() and not bool(torch.isfinite(v).all()):
                bad.append(name)
        elif isinstance(v, np.ndarray):
            if np.issubdtype(v.dtype, np.floating) and not np.isfinite(v).all():
                bad.append(name)
        elif isinstance(v, float):
            if not math.isfinite(v):
                bad.append(name)
        elif isinstance(v, dict):
            for k, x in v.items():
                check(f"{name}.{k}", x)

    check("obs", obs)
    check("reward", reward)
    for k, v in info.items():
        check(f"info.{k}", v)
    return bad


def rotation_angles_rad(q_wxyz: np.ndarray) -> np.ndarray:
    """The angle of the rotation between consecutive orientations, radians in [0, pi]: ``q_wxyz`` is (N, 4) unit
    quaternions (w, x, y, z), the result (N - 1,). ``q`` and ``-q`` are one orientation (angle 0)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    a, b = q[:-1], q[1:]
    # the relative rotation conj(a) * b: its scalar part is <a, b>, its vector part's norm sin(angle / 2)
    w = np.abs(np.sum(a * b, axis=1))
    v = (a[:, :1] * b[:, 1:] - b[:, :1] * a[:, 1:] - np.cross(a[:, 1:], b[:, 1:]))
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=1), w)  # atan2: exact near 0, where arccos(w) is not


CHECKS = ("non_finite", "out_of_workspace", "too_fast", "physics_step_too_fast", "velocity_spike", "hand_too_fast",
          "hand_turns_too_fast", "joint_too_fast", "blocked_success", "exceptions")
DIAGNOSTIC_CHECKS = ("velocity_spike", "hand_turns_too_fast", "joint_too_fast")
"""Counted and listed, but no failure: PhysX's reported velocity is not the peg's motion (the module docstring);
the arm's own speed beyond a real Panda's limits is the simulated controller's, measured, not the task's failure."""
ARM_SPEED_CHECKS = ("hand_turns_too_fast", "joint_too_fast")
"""The diagnostics a result from before them lacks (the tables show – for them)."""


def checks_pass(checks: dict) -> bool:
    """No episode broke a check, the diagnostics (``DIAGNOSTIC_CHECKS``) aside."""
    return all(c["count"] == 0 for k, c in checks.items() if k not in DIAGNOSTIC_CHECKS)


class Tally:
    """Per check: ``count`` = episodes with at least one violation, ``steps`` = violating steps; the first violating
    step of each (episode, check) is listed, up to ``limit`` entries. JSON-ready."""

    def __init__(self, limit: int, state: Optional[dict] = None, episodes_done: int = 0):
        self.limit = limit
        s = state or {}
        self.checks = s.get("checks") or {k: {"count": 0, "steps": 0} for k in CHECKS}
        for k in ARM_SPEED_CHECKS:
            if k not in self.checks:  # a checkpoint from before them: its first episodes_done episodes went unchecked
                self.checks[k] = {"count": 0, "steps": 0, "checked_from_episode": episodes_done}
        for k in CHECKS:
            self.checks.setdefault(k, {"count": 0, "steps": 0})  # a check a checkpoint predates
        for k in ARM_SPEED_CHECKS:
            self.checks[k].setdefault("checked_from_episode", 0)
            self.checks[k].setdefault("physics_steps", 0)  # physics steps over the bound (steps: control steps)
        self.checks["hand_turns_too_fast"].setdefault("max_tcp_angular_speed_rad_s", 0.0)
        self.checks["joint_too_fast"].setdefault("max_joint_speed_rad_s", [0.0] * ARM_JOINTS)
        self.checks["joint_too_fast"].setdefault("episodes_per_joint", [0] * ARM_JOINTS)
        self.checks["physics_step_too_fast"].setdefault("max_displacement_speed_m_s", 0.0)
        self.checks["too_fast"].setdefault("max_speed_m_s", 0.0)
        self.checks["too_fast"].setdefault("max_displacement_speed_m_s", 0.0)
        self.checks["too_fast"].setdefault("max_speed_over_bound", 0.0)
        self.checks["hand_too_fast"].setdefault("max_tcp_speed_m_s", 0.0)
        for k in ("too_fast", "physics_step_too_fast"):
            # None: a checkpoint from before the field, whose episodes' ratio is not known (the tables fall back)
            self.checks[k].setdefault("max_displacement_speed_over_bound", None if s.get("checks") else 0.0)
        self.checks["out_of_workspace"].setdefault("min_xyz_m", None)
        self.checks["out_of_workspace"].setdefault("max_xyz_m", None)
        self.violations: list[dict] = s.get("violations", [])
        self.per_condition: dict[str, dict] = s.get("per_condition", {})
        for name in self.per_condition:
            self.cond(name)  # a condition a checkpoint from before the arm's maxima recorded gets them (0 so far)
        self._seen: set[tuple[int, str]] = set()  # episodes are never repeated, so this need not survive a resume
        self._joint_seen: dict[int, set[int]] = {}  # episode -> arm joints (0-based) already counted in episodes_per_joint

    def violation(self, check: str, where: dict, detail: dict):
        self.checks[check]["steps"] += 1
        key = (where["episode"], check)
        if key in self._seen:
            return
        self._seen.add(key)
        self.checks[check]["count"] += 1
        if len(self.violations) < self.limit:
            self.violations.append(dict(check=check, **where, **detail))

    def joints_over(self, episode: int, joints: list[int]) -> None:
        """Count ``episode`` once for each arm joint (0-based) in ``joints`` in ``joint_too_fast.episodes_per_joint``."""
        seen = self._joint_seen.setdefault(episode, set())
        for j in set(joints) - seen:
            self.checks["joint_too_fast"]["episodes_per_joint"][j] += 1
        seen.update(joints)

    def cond(self, name: str) -> dict:
        c = self.per_condition.setdefault(name, dict(episodes=0, steps=0, successes=0, dropped=0, max_speed_m_s=0.0,
                                                     max_displacement_speed_m_s=0.0, max_tcp_speed_m_s=0.0,
                                                     max_field_magnitude_m=0.0, action_styles={}))
        c.setdefault("max_tcp_angular_speed_rad_s", 0.0)  # a condition a checkpoint from before them recorded
        c.setdefault("max_joint_speed_rad_s", [0.0] * ARM_JOINTS)
        return c

    def state(self) -> dict:
        return dict(checks=self.checks, violations=self.violations, per_condition=self.per_condition)


def arm_speed_checks(cfg: RobustnessConfig, tally: Tally, c: dict, at: dict, path: np.ndarray, sim_dt: float,
                     joint_bounds: np.ndarray, ht: dict, jt: dict) -> None:
    """``hand_turns_too_fast`` and ``joint_too_fast`` over one control step, all its physics steps at once: ``path``
    is (K + 1, 4 + 7), the TCP's orientation (wxyz) and the arm's joint positions before the control step and after
    each of its K physics steps; the speeds are displacements over ``sim_dt``, not PhysX's reported velocities."""
    turn = rotation_angles_rad(path[:, :4]) / sim_dt  # (K,)
    joint = np.abs(np.diff(path[:, 4:], axis=0)) / sim_dt  # (K, 7)
    k = int(np.argmax(turn))
    ht["max_tcp_angular_speed_rad_s"] = max(ht["max_tcp_angular_speed_rad_s"], float(turn[k]))
    c["max_tcp_angular_speed_rad_s"] = max(c["max_tcp_angular_speed_rad_s"], float(turn[k]))
    over = turn > cfg.hand_rotation_bound_rad_s
    if over.any():
        ht["physics_steps"] += int(over.sum())
        tally.violation("hand_turns_too_fast", at, dict(
            physics_step=k, angular_speed_rad_s=round(float(turn[k]), 4), bound_rad_s=cfg.hand_rotation_bound_rad_s,
            physics_steps_over=int(over.sum())))
    top = joint.max(axis=0)
    jt["max_joint_speed_rad_s"] = np.maximum(jt["max_joint_speed_rad_s"], top).tolist()
    c["max_joint_speed_rad_s"] = np.maximum(c["max_joint_speed_rad_s"], top).tolist()
    over = joint > joint_bounds  # (K, 7)
    if over.any():
        jt["physics_steps"] += int(over.any(axis=1).sum())
        ratio = joint / joint_bounds
        kk, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)  # the step and joint furthest over its bound
        tally.violation("joint_too_fast", at, dict(
            physics_step=int(kk), joint=int(j) + 1, speed_rad_s=round(float(joint[kk, j]), 4),
            bound_rad_s=float(joint_bounds[j]), joints_over=[int(i) + 1 for i in np.flatnonzero(over.any(axis=0))],
            physics_steps_over=int(over.any(axis=1).sum())))
        tally.joints_over(at["episode"], [int(i) for i in np.flatnonzero(over.any(axis=0))])


def run_episode(cfg: RobustnessConfig, env, cond: Condition, episode: int, tally: Tally) -> None:
    """One episode with every check; violations and exceptions go to ``tally``."""
    u = env.unwrapped
    seed = cfg.seed + episode
    style = ACTION_STYLES[(episode // len(conditions())) % len(ACTION_STYLES)]
    rng = np.random.default_rng([cfg.seed, episode])
    where = dict(episode=episode, seed=seed, condition=cond.name, style=style)
    c = tally.cond(cond.name)
    c["episodes"] += 1
    c["action_styles"][style] = c["action_styles"].get(style, 0) + 1
    dt = float(u.control_timestep)
    ws, tf = tally.checks["out_of_workspace"], tally.checks["too_fast"]
    step = -1
    hooks = contextlib.ExitStack()  # the physics-step hook, removed in `finally` (also after an exception)
    try:
        if cond.retreat:
            u.set_schedule_steps(0)  # the schedule spans episodes: restart it so every episode sees the wall move
        fresh = {"reconfigure": True} if cfg.rebuild_scene_each_episode else {}
        if cond.fixture == "custom":
            env.reset(seed=seed, options={"fixture": "none", **fresh})  # the layout this seed gives, to check feasibility in
            options = {"fixture": "custom", "fixture_pose": feasible_custom_pose(env, rng)}  # one rebuild is enough
        else:
            options = {"fixture": cond.fixture, **fresh}
        obs, info = env.reset(seed=seed, options=options)
        actor = getattr(u, cfg.held_actor)
        physics_p = []  # the peg's position after each physics step of the current control step
        physics_arm = []  # the TCP's orientation (wxyz) and the arm's joint positions after each physics step
        tcp_link, robot, joints = u.agent.tcp, u.agent.robot, arm_joint_indices(u)

        def record_physics_step(env):
            physics_p.append(actor.pose.p[0].double().cpu().numpy())
            physics_arm.append(torch.cat([tcp_link.pose.q[0], robot.get_qpos()[0, joints]]).double().cpu().numpy())

        hooks.enter_context(u.physics_step_hook(record_physics_step))
        sim_dt = 1.0 / float(u.sim_freq)
        bad = non_finite_keys(obs, None, info)
        if bad:
            tally.violation("non_finite", {**where, "step": step}, dict(keys=bad))
        p_prev = actor.pose.p[0].double().cpu().numpy()
        shoulder = u.agent.robot.pose.p[0].double().cpu().numpy() + np.array([0.0, 0.0, cfg.shoulder_height_m])
        z_free = p_prev[2]  # the reset puts the peg in the grasp
        tcp_prev = u.agent.tcp.pose.p[0].double().cpu().numpy()
        arm_prev = torch.cat([tcp_link.pose.q[0], robot.get_qpos()[0, joints]]).double().cpu().numpy()
        joint_bounds = np.asarray(cfg.joint_speed_bounds_rad_s, dtype=np.float64)
        ht, jt = tally.checks["hand_turns_too_fast"], tally.checks["joint_too_fast"]
        grasp_dist0 = float(np.linalg.norm(p_prev - tcp_prev))
        a = rng.uniform(-1, 1, size=u.single_action_space.shape).astype(np.float32)
        hold = 0
        dropped = False
        for step in range(cfg.max_episode_steps):
            if style == "uniform":
                a = rng.uniform(-1, 1, size=a.shape).astype(np.float32)
            elif hold <= 0:
                a = rng.uniform(-1, 1, size=a.shape).astype(np.float32)
                hold = int(rng.integers(5, 21))
            hold -= 1
            physics_p.clear()
            physics_arm.clear()
            obs, reward, terminated, truncated, info = env.step(torch.from_numpy(a))
            at = {**where, "step": step}
            bad = non_finite_keys(obs, reward, info)
            if bad:
                tally.violation("non_finite", at, dict(keys=bad))
            p = actor.pose.p[0].double().cpu().numpy()
            v = actor.linear_velocity[0].double().cpu().numpy()
            if not (np.isfinite(p).all() and np.isfinite(v).all()):
                tally.violation("non_finite", at, dict(keys=[f"{cfg.held_actor}.pose/velocity"]))
                break
            ws["min_xyz_m"] = p.tolist() if ws["min_xyz_m"] is None else np.minimum(ws["min_xyz_m"], p).tolist()
            ws["max_xyz_m"] = p.tolist() if ws["max_xyz_m"] is None else np.maximum(ws["max_xyz_m"], p).tolist()
            why = workspace_violation(cfg, p, shoulder)
            if why is not None:
                tally.violation("out_of_workspace", at, dict(reason=why, position_m=p.round(4).tolist(),
                                                             shoulder_distance_m=round(float(np.linalg.norm(p - shoulder)), 4)))
            tcp = u.agent.tcp.pose.p[0].double().cpu().numpy()
            tcp_speed = float(np.linalg.norm(tcp - tcp_prev)) / dt
            tcp_prev = tcp
            tally.checks["hand_too_fast"]["max_tcp_speed_m_s"] = max(tally.checks["hand_too_fast"]["max_tcp_speed_m_s"],
                                                                     tcp_speed)
            c["max_tcp_speed_m_s"] = max(c["max_tcp_speed_m_s"], tcp_speed)
            if tcp_speed > cfg.hand_speed_bound_m_s:
                # The arm itself beyond the real Panda's limit (the IK controller can whip the arm near its reach).
                tally.violation("hand_too_fast", at, dict(tcp_speed_m_s=round(tcp_speed, 4), tcp_m=tcp.round(4).tolist(),
                                                          action=a.round(3).tolist()))
            if physics_arm:
                arm_speed_checks(cfg, tally, c, at, np.stack([arm_prev, *physics_arm]), sim_dt, joint_bounds, ht, jt)
                arm_prev = physics_arm[-1]
            held = bool(u.agent.is_grasping(actor)[0])
            z_free = p[2] if held else max(z_free, p[2])
            bound = cfg.hand_speed_bound_m_s + math.sqrt(2 * GRAVITY_M_S2 * max(0.0, z_free - p[2]))
            speed = float(np.linalg.norm(v))
            disp = float(np.linalg.norm(p - p_prev)) / dt
            path = np.stack([p_prev, *physics_p])
            physics_speeds = np.linalg.norm(np.diff(path, axis=0), axis=1) / sim_dt
            k_fast = int(np.argmax(physics_speeds)) if len(physics_speeds) else 0
            physics_disp = float(physics_speeds[k_fast]) if len(physics_speeds) else 0.0
            p_prev = p
            pf = tally.checks["physics_step_too_fast"]
            pf["max_displacement_speed_m_s"] = max(pf["max_displacement_speed_m_s"], physics_disp)
            if physics_disp > bound:
                tally.violation("physics_step_too_fast", at, dict(
                    physics_step=k_fast, displacement_speed_m_s=round(physics_disp, 4), bound_m_s=round(bound, 4),
                    control_step_displacement_speed_m_s=round(disp, 4), speed_m_s=round(speed, 4),
                    position_m=p.round(4).tolist(), held=held, z_free_m=round(float(z_free), 4)))
            tf["max_speed_m_s"] = max(tf["max_speed_m_s"], speed)
            tf["max_displacement_speed_m_s"] = max(tf["max_displacement_speed_m_s"], disp)
            tf["max_speed_over_bound"] = max(tf["max_speed_over_bound"], max(speed, disp) / bound)
            for r, d in ((tf, disp), (pf, physics_disp)):  # the peg's motion alone, not PhysX's reported velocity
                if r["max_displacement_speed_over_bound"] is not None:
                    r["max_displacement_speed_over_bound"] = max(r["max_displacement_speed_over_bound"], d / bound)
            c["max_speed_m_s"] = max(c["max_speed_m_s"], speed)
            c["max_displacement_speed_m_s"] = max(c["max_displacement_speed_m_s"], disp)
            for check, bad in (("too_fast", disp > bound), ("velocity_spike", speed > bound)):
                if bad:
                    tally.violation(check, at, dict(speed_m_s=round(speed, 4), displacement_speed_m_s=round(disp, 4),
                                                    bound_m_s=round(bound, 4), tcp_speed_m_s=round(tcp_speed, 4),
                                                    position_m=p.round(4).tolist(), held=held,
                                                    z_free_m=round(float(z_free), 4)))
            if "field_magnitude" in info:
                c["max_field_magnitude_m"] = max(c["max_field_magnitude_m"], float(info["field_magnitude"].max()))
            # A diagnostic, not a check: random actions may knock the peg out of the fingers.
            dropped = dropped or float(np.linalg.norm(p - tcp)) > grasp_dist0 + 0.05
            c["steps"] += 1
            success = bool(info["success"].any())
            if success:
                c["successes"] += 1
                if cond.fixture == "blocking" and cond.physical_fixture:
                    tally.violation("blocked_success", at, dict(position_m=p.round(4).tolist()))
            if bool(torch.as_tensor(terminated).any()):
                break  # success (or fail with terminate_when_far); truncation is the step limit above
        c["dropped"] += int(dropped)
    except Exception as e:  # noqa: BLE001  (recorded, then the run goes on: an exception is a finding)
        tally.violation("exceptions", {**where, "step": step},
                        dict(error=f"{type(e).__name__}: {e}"[:500], traceback=traceback.format_exc()[-2000:]))
    finally:
        hooks.close()


# --------------------------------------------------------------------------------------------- #
# The run
# --------------------------------------------------------------------------------------------- #
_NOT_COMPARED = ("resume", "write", "leaderboards_dir", "episodes", "only_episodes")


def _config_dict(cfg: RobustnessConfig) -> dict:
    d = asdict(cfg)
    d["resume"] = None if cfg.resume is None else str(cfg.resume)
    d["leaderboards_dir"] = str(cfg.leaderboards_dir)
    return json.loads(json.dumps(d))  # tuples -> lists, as they come back from a checkpoint


def _check_resume(cfg: RobustnessConfig, stored: dict) -> None:
    mine = _config_dict(cfg)
    # a setting a checkpoint predates (control_mode, env_kwargs_json) was its default then
    theirs = {"control_mode": None, "env_kwargs_json": "{}", "rebuild_scene_each_episode": False, **stored["config"]}
    for k in ("hand_rotation_bound_rad_s", "joint_speed_bounds_rad_s"):
        # a checkpoint from before the arm's speed diagnostics: they check the episodes from here on
        # (``checked_from_episode``), under this run's bounds
        theirs.setdefault(k, mine[k])
    diff = [f.name for f in fields(cfg) if f.name not in _NOT_COMPARED and mine[f.name] != theirs[f.name]]
    if diff:
        raise ValueError(f"--resume {cfg.resume}: settings differ from the checkpoint's: "
                         + ", ".join(f"{k}={mine[k]!r} (checkpoint {theirs[k]!r})" for k in diff))
    if cfg.episodes < stored["episodes_done"]:
        raise ValueError(f"--episodes {cfg.episodes} is below the {stored['episodes_done']} the checkpoint already ran")


def _memory_summary(segments: list[dict], cfg: RobustnessConfig) -> dict:
    measured = [s for s in segments if s.get("baseline_rss_bytes") is not None and s.get("end_rss_bytes") is not None]
    for s in measured:
        s["growth_fraction"] = s["end_rss_bytes"] / s["baseline_rss_bytes"] - 1.0
    last = measured[-1] if measured else None
    return dict(
        segments=segments,
        baseline_episodes=cfg.memory_baseline_episodes,
        max_growth_fraction=cfg.max_rss_growth,
        growth_fraction=None if last is None else last["growth_fraction"],
        passed=(all(s["growth_fraction"] <= cfg.max_rss_growth for s in measured) if measured else None),
        note=("measured per process segment (a resumed run starts a new one): RSS after the segment's first "
              "baseline_episodes episodes vs RSS at its end" if measured else
              "not measured: no process segment ran more than baseline_episodes episodes"),
    )


def rerun_episodes(cfg: RobustnessConfig) -> dict:
    """``only_episodes``: run them (after their unchecked history where the scene is not rebuilt: ``episode_plan``)
    with every check, print and return what they found; nothing is written."""
    conds = conditions()
    envs = make_envs(cfg)
    tally, history = Tally(cfg.max_violation_records), Tally(cfg.max_violation_records)
    plan = episode_plan(cfg)
    t0 = time.time()
    try:
        for episode, checked in plan:
            cond = conds[episode % len(conds)]
            run_episode(cfg, envs[cond.env_key], cond, episode, tally if checked else history)
    finally:
        for env in envs.values():
            env.close()
    out = dict(kind="robustness re-run", only_episodes=list(cfg.only_episodes), config=_config_dict(cfg),
               history_episodes=[e for e, checked in plan if not checked], wall_time_s=time.time() - t0,
               checks=tally.checks, per_condition=tally.per_condition, violations=tally.violations)
    print(f"re-ran episodes {list(cfg.only_episodes)} ({len(out['history_episodes'])} unchecked history episodes "
          f"before them) in {out['wall_time_s']:.0f} s")
    for v in out["violations"]:
        print("  " + json.dumps(v))
    if not out["violations"]:
        print("  no violation")
    return out


def run(cfg: RobustnessConfig) -> dict:
    """Run (or resume) the episodes, checkpointing as it goes; write the result and the table. Returns the result.
    With ``only_episodes``: ``rerun_episodes`` (nothing written)."""
    if cfg.only_episodes is not None:
        return rerun_episodes(cfg)
    if cfg.write:
        check_out_dir(cfg.leaderboards_dir, "--leaderboards-dir")  # made when the result is written, as train's and outer's
    results_dir = cfg.leaderboards_dir / "results" / "robustness"
    machine = describe_machine()
    conds = conditions()
    if cfg.resume is not None:
        stored = json.loads(Path(cfg.resume).read_text())
        if stored.get("schema") != SCHEMAS["robustness"].schema + "+partial":
            raise ValueError(f"--resume {cfg.resume} is not a robustness checkpoint (schema {stored.get('schema')!r})")
        _check_resume(cfg, stored)
        run_id, start_episode = stored["run_id"], stored["episodes_done"]
        tally = Tally(cfg.max_violation_records, stored["tally"], episodes_done=start_episode)
        segments, elapsed_before, date = stored["memory_segments"], stored["wall_time_s"], stored["date_utc"]
        checkpoint_path = Path(cfg.resume)
    else:
        run_id, start_episode = f"{utc_timestamp()}_{host_kind(machine)}", 0
        tally = Tally(cfg.max_violation_records)
        segments, elapsed_before = [], 0.0
        date = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        checkpoint_path = results_dir / "partial" / f"{run_id}.json"
    t0 = time.time()
    envs = make_envs(cfg)
    control = next(iter(envs.values())).unwrapped.control_mode_record  # every env is made with the same mode
    task_config = next(iter(envs.values())).unwrapped.task_config_record  # and the same task config
    segment = dict(start_episode=start_episode, baseline_episode=None, baseline_rss_bytes=None, end_episode=None,
                   end_rss_bytes=None, rss_trace=[])
    segments.append(segment)
    aborted = None

    def snapshot(done: int, final: bool) -> dict:
        return dict(
            schema=SCHEMAS["robustness"].schema + ("" if final else "+partial"),
            kind="robustness",
            run_id=run_id,
            date_utc=date,
            wall_time_s=elapsed_before + time.time() - t0,
            config=_config_dict(cfg),
            machine=machine,
            episodes_done=done,
            conditions=[asdict(c) for c in conds],
            tally=tally.state(),
            memory_segments=segments,
        )

    done = start_episode
    bar = progress(cfg.episodes, "robustness", "episodes", initial=start_episode)
    try:
        for episode in range(start_episode, cfg.episodes):
            cond = conds[episode % len(conds)]
            run_episode(cfg, envs[cond.env_key], cond, episode, tally)
            done = episode + 1
            bar.update(1)
            if done - start_episode == cfg.memory_baseline_episodes:
                gc.collect()
                segment["baseline_episode"], segment["baseline_rss_bytes"] = done, rss_bytes()
            if done % cfg.checkpoint_every == 0 or done == cfg.episodes:
                gc.collect()
                segment["rss_trace"].append([done, rss_bytes()])
                # Provisional end of this process segment: an interrupted run is measured up to here.
                segment["end_episode"], segment["end_rss_bytes"] = segment["rss_trace"][-1]
                if cfg.write and done < cfg.episodes:
                    atomic_write_json(checkpoint_path, snapshot(done, final=False), overwrite=True)
                print(f"  {done}/{cfg.episodes} episodes, {tally.checks['exceptions']['count']} exceptions, "
                      f"{sum(v['count'] for v in tally.checks.values())} violations, RSS {rss_bytes() / 2**20:.0f} MiB",
                      flush=True)
            if tally.checks["exceptions"]["count"] >= cfg.max_exceptions:
                aborted = f"stopped after {cfg.max_exceptions} exceptions (episode {episode})"
                break
        bar.close()
        # Measured before the envs close: the check is about growth while they run.
        gc.collect()
        segment["end_episode"], segment["end_rss_bytes"] = done, rss_bytes()
    finally:
        for env in envs.values():
            env.close()

    snap = snapshot(done, final=True)
    memory = _memory_summary(segments, cfg)
    checks = snap["tally"]["checks"]
    violations_ok = checks_pass(checks)
    result = dict(
        schema=SCHEMAS["robustness"].schema,
        kind="robustness",
        run_id=run_id,
        date_utc=date,
        wall_time_s=snap["wall_time_s"],
        config=snap["config"],
        machine=machine,
        **control,
        **task_config,
        episodes_done=done,
        complete=done == cfg.episodes and aborted is None,
        aborted=aborted,
        conditions=snap["conditions"],
        checks=checks,
        diagnostic_checks=list(DIAGNOSTIC_CHECKS),
        per_condition=snap["tally"]["per_condition"],
        violations=snap["tally"]["violations"],
        memory=memory,
        # Passing needs every check but the diagnostics clean, the memory check measured and within bounds, and the
        # run complete.
        passed=bool(violations_ok and memory["passed"] is True and aborted is None and done == cfg.episodes),
    )
    _print_summary(result)
    if cfg.write:
        path = write_result(results_dir, host_kind(machine), result)
        if checkpoint_path.exists():
            checkpoint_path.unlink()  # the result holds everything the checkpoint did
        print(f"wrote {path}")
        md = regenerate_table_after_run("robustness", results_dir, cfg.leaderboards_dir / "robustness.md", path,
                                        cfg.accept_dirty)
        print(f"regenerated {md}")
        result["_path"] = str(path)
    return result


def _print_summary(r: dict):
    print(f"\n{r['episodes_done']} episodes in {r['wall_time_s']:.0f} s; passed: {r['passed']}"
          + (f" ({r['aborted']})" if r["aborted"] else ""))
    for k, v in r["checks"].items():
        print(f"  {k:<17} {v['count']} episodes ({v['steps']} steps)")
    tf, pf = r["checks"]["too_fast"], r["checks"]["physics_step_too_fast"]
    ratio = pf["max_displacement_speed_over_bound"]
    held = r["config"].get("held_actor") or "held object"  # the peg, the wrench, the battery
    print(f"  {held} speed max {tf['max_speed_m_s']:.2f} m/s (reported), {tf['max_displacement_speed_m_s']:.2f} m/s "
          f"(displacement per control step), {pf['max_displacement_speed_m_s']:.2f} m/s (per physics step); max ratio "
          f"to bound {'unknown (resumed from an older checkpoint)' if ratio is None else f'{ratio:.2f}'} (displacement "
          f"per physics step), {tf['max_speed_over_bound']:.2f} (with the reported velocity); TCP speed max "
          f"{r['checks']['hand_too_fast']['max_tcp_speed_m_s']:.2f} m/s")
    ht, jt = r["checks"]["hand_turns_too_fast"], r["checks"]["joint_too_fast"]
    j = int(np.argmax(jt["max_joint_speed_rad_s"]))
    print(f"  arm (diagnostics, displacement per physics step): TCP turn max {ht['max_tcp_angular_speed_rad_s']:.2f} "
          f"rad/s (bound {r['config']['hand_rotation_bound_rad_s']}); joint speed max {jt['max_joint_speed_rad_s'][j]:.2f} "
          f"rad/s (joint {j + 1}); episodes over per joint {jt['episodes_per_joint']}"
          + (f"; checked from episode {ht['checked_from_episode']}" if ht["checked_from_episode"] else ""))
    m = r["memory"]
    g = m["growth_fraction"]
    print(f"  memory: {'growth %+.2f%%' % (100 * g) if g is not None else m['note']}")
    for name, c in r["per_condition"].items():
        print(f"  {name:<22} episodes {c['episodes']:>4}  successes {c['successes']:>3}  dropped {c['dropped']:>3}  "
              f"{held} speed {c['max_displacement_speed_m_s']:.2f} ({c['max_speed_m_s']:.2f} reported)  TCP speed "
              f"{c['max_tcp_speed_m_s']:.2f}  TCP turn {c['max_tcp_angular_speed_rad_s']:.2f}  joint "
              f"{max(c['max_joint_speed_rad_s']):.2f}  max field {c['max_field_magnitude_m'] * 1000:.1f} mm")


def main(cfg: RobustnessConfig) -> dict:
    return run(cfg)


if __name__ == "__main__":
    import sys

    from fixture_bench.cards import renamed_task_flags

    main(tyro.cli(RobustnessConfig, args=renamed_task_flags(sys.argv[1:], "fixture-bench robustness")))
