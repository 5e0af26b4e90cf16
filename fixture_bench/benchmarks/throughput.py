"""Throughput benchmark (not a test): control steps per second of a fixture-bench task (FixturePegInsertion-v2 by
default) against ManiSkill's PegInsertionSide-v1, in the same run.

    fixture-bench bench                                   # CPU: one env, physx_cpu
    fixture-bench bench --task FixtureWrench-v1 --episode-steps 50
    fixture-bench bench --sim-backend physx_cuda --num-envs 1024 4096 --steps 200 --repeats 3
    fixture-bench bench --impedance                       # also ours under the impedance control mode

What is compared
----------------
- ``ours``: ``env_id`` (FixturePegInsertion-v2 by default), ``obs_mode="state"``, its default control mode (the peg's
  ``pd_ee_delta_pos_held``, 3-D; the wrench's ``pd_ee_delta_pose_held``, 6-D), ``reward_mode`` from the config (default ``dense``: the shaped reward costs a little more than the
  paper's sparse one, so the number is the conservative one). Fixture: ``optimal`` on the CPU; on the GPU a
  different feasible pose per env, drawn uniformly from the pose space (``fixture_poses="random_feasible"``).
- ``reference_default``: PegInsertionSide-v1 with ``control_mode="pd_ee_delta_pos"``, ``obs_mode="state"``, its
  default reward (``normalized_dense``) and ManiSkill's default ``reconfiguration_freq``: with one env that is
  1, so *every reset rebuilds the scene* (~0.1 s). This is the task as ManiSkill ships it and the reference
  the target ratio (``target_ratio``, 0.9) is checked against, with resets.
- ``ours_impedance`` (``--impedance``, opt-in): ours with the Cartesian impedance mode of the same action space
  (``IMPEDANCE_MODE_OF``: ``pd_ee_impedance_pos_held`` for the peg) through ``allow_unsupported_control_mode=True``
  (a task that does not offer the mode; the result file records ``control_mode_supported``, True for the peg and the
  wrench, which offer it opt-in); a task with motor noise (the wrench) runs this variant without it
  (``uncertainty={"motor_noise": 0.0}``, as the throughput rows have always run it). Physics at the task's rate on physx_cpu (the
  damping is implicit there), at 1 kHz on physx_cuda (explicit damping; ``docs/impedance.md``). Its ratios to ours
  and to the references are ``impedance_ratios`` of each summary row.
- ``reference_no_reconfig``: the same with ``reconfiguration_freq=0`` (resets only re-place the objects): the
  stricter comparison, reported beside it. With ``num_envs > 1`` ManiSkill's default already is 0, so on the
  GPU backend the two are the same env and only ``reference_default`` is measured.

How
---
Every measurement is ``steps`` control steps of random actions (uniform in [-1, 1], one seeded 6-D sequence per
repeat, shared by all variants: each takes the first components it needs, the peg task three, the wrench six,
the reference four, the fourth its gripper command), either *with resets* (a reset before every ``episode_steps`` control steps, the first one
included, all inside the timed section) or *without resets* (one untimed reset, then ``steps`` steps).
Terminations are ignored (random actions essentially never succeed; a raw ManiSkill env keeps stepping).
On the CPU all envs live in one process and the variants are interleaved, the order rotating from repeat to
repeat, so a noisy machine (other users) slows all of them alike; the figures are medians over repeats, and the
ratio is also given as the median of the per-repeat ratios. On the GPU one env is alive at a time (a
4,096-env scene is large, and the GPU is not shared), each measured ``repeats`` times after a warm-up.

The result, with the machine and the git state, goes to ``leaderboards/results/throughput/<UTC>_<host>.json``
and ``leaderboards/throughput.md`` is regenerated from all results.
"""

from __future__ import annotations

import cProfile
import gc
import io
import math
import pstats
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

import numpy as np
import torch
import tyro

from fixture_bench.results.store import SCHEMAS, write_result
from fixture_bench.results.tables import regenerate_table_after_run
from fixture_bench.results.provenance import describe_machine, host_kind
from fixture_bench.vector.vec_env import freeze_imports_out_of_gc
from fixture_bench.io import check_out_dir
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir

ACTION_DIM_MAX = 6
"""Components of the shared random action sequence (the widest action space measured)."""
REFERENCE_ID = "PegInsertionSide-v1"
VARIANT_NAMES = ("ours", "ours_impedance", "reference_default", "reference_no_reconfig")
IMPEDANCE_MODE_OF = {"pd_ee_delta_pos_held": "pd_ee_impedance_pos_held", "pd_ee_delta_pose_held": "pd_ee_impedance_pose_held"}
"""The impedance mode with the action space of a task's default IK mode (3-D translation, or 6-D pose)."""
IMPEDANCE_CUDA_SIM_FREQ_HZ = 1000
"""physx_cuda has no mass matrix: the controller's damping is explicit there and needs 1 kHz physics."""
WARMUP_STREAM = 2**31 - 1
"""Action-stream ids (the ``repeat`` slot of the seed) of the warm-up and the profile, apart from the repeats'."""
PROFILE_STREAM = 2**31 - 2


@dataclass(frozen=True)
class BenchConfig:
    """Settings of one throughput run."""

    env_id: Annotated[str, tyro.conf.arg(name="task")] = "FixturePegInsertion-v2"
    """The fixture-bench task measured as ``ours`` (``--task`` on the command line: a card name, a card path or an env ID; kept as the env ID)."""
    steps: int = 1000
    """Control steps per measurement (per variant, repeat and reset mode)."""
    repeats: int = 5
    """Measurements per variant and reset mode; medians are taken over them."""
    episode_steps: int = 100
    """Control steps between two resets in the *with resets* measurements (the peg tasks' episode length; the
    wrench's is 50)."""
    warmup_steps: int = 50
    """Untimed control steps (after one reset) per env before the first measurement."""
    seed: int = 0
    """Seed of the random actions (repeat ``r`` uses ``[seed, r]``) and of the first reset of each measurement."""
    sim_backend: Literal["physx_cpu", "physx_cuda"] = "physx_cpu"
    """Physics backend. ``physx_cpu`` allows one env only."""
    num_envs: tuple[int, ...] = (1,)
    """Env counts to measure, e.g. ``--num-envs 1024 4096`` on the GPU."""
    render_backend: Optional[str] = None
    """SAPIEN render backend; None: ``cpu`` with physx_cpu, ``gpu`` with physx_cuda (state obs render nothing, but
    SAPIEN needs a render device to load the robot)."""
    reward_mode: Literal["sparse", "dense", "normalized_dense"] = "dense"
    """Reward mode of ours (the reference always runs its default, normalized_dense)."""
    fixture_poses: Optional[Literal["optimal", "random_feasible"]] = None
    """Fixture of ours: ``optimal``, or a feasible pose per env drawn uniformly from the pose space;
    None: optimal on physx_cpu, random_feasible on physx_cuda."""
    reset_modes: tuple[Literal["resets", "no_resets"], ...] = ("resets", "no_resets")
    """Which measurements to take."""
    target_ratio: float = 0.9
    """Ours / reference_default steps/s wanted with resets."""
    impedance: bool = False
    """Also measure ``ours_impedance``: ours under the impedance control mode of its action space (opt-in)."""
    profile_steps: int = 0
    """If > 0, also profile ours (cProfile) for this many control steps with resets and store the hot spots."""
    leaderboards_dir: Path = field(default_factory=default_leaderboards_dir)
    """Folder with ``throughput.md`` and ``results/throughput/``."""
    write: bool = True
    """Write the result file and regenerate the table (False: print only)."""
    accept_dirty: bool = False
    """Rebuild the table although a result in its folder (this one included) ran from uncommitted code; such rows
    are marked 'dirty, accepted'. Without it the result file is still written, and the table is left as it was."""

    def __post_init__(self):
        from fixture_bench.cards import resolve_task

        object.__setattr__(self, "env_id", resolve_task(self.env_id, "--task (BenchConfig.env_id)").env_id)
        for k in ("steps", "repeats", "episode_steps"):
            v = getattr(self, k)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"BenchConfig.{k} must be an int >= 1, got {v!r}")
        for k in ("warmup_steps", "profile_steps"):
            v = getattr(self, k)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"BenchConfig.{k} must be an int >= 0, got {v!r}")
        if not self.num_envs or any((not isinstance(n, int)) or n < 1 for n in self.num_envs):
            raise ValueError(f"BenchConfig.num_envs must be one or more ints >= 1, got {self.num_envs!r}")
        if self.sim_backend == "physx_cpu" and any(n != 1 for n in self.num_envs):
            raise ValueError(f"physx_cpu runs one env only; got num_envs={self.num_envs!r} (use --sim-backend physx_cuda)")
        if not self.reset_modes:
            raise ValueError("BenchConfig.reset_modes must name at least one of 'resets', 'no_resets'")
        if "resets" in self.reset_modes and self.steps < self.episode_steps:
            raise ValueError(f"steps ({self.steps}) must be >= episode_steps ({self.episode_steps}) to include a reset")
        for k, allowed in (("sim_backend", ("physx_cpu", "physx_cuda")), ("reward_mode", ("sparse", "dense", "normalized_dense")),
                           ("fixture_poses", (None, "optimal", "random_feasible"))):
            if getattr(self, k) not in allowed:
                raise ValueError(f"BenchConfig.{k}={getattr(self, k)!r}; allowed: {allowed}")
        bad_modes = [m for m in self.reset_modes if m not in ("resets", "no_resets")]
        if bad_modes:
            raise ValueError(f"BenchConfig.reset_modes has {bad_modes}; allowed: 'resets', 'no_resets'")
        if not isinstance(self.impedance, bool):
            raise TypeError(f"BenchConfig.impedance must be a bool, got {self.impedance!r}")
        if self.impedance and _default_control_mode(self.env_id) not in IMPEDANCE_MODE_OF:
            raise ValueError(f"--impedance needs a task whose default control mode is one of {', '.join(IMPEDANCE_MODE_OF)}; "
                             f"{self.env_id} runs {_default_control_mode(self.env_id)!r}")
        if not (math.isfinite(self.target_ratio) and self.target_ratio > 0):
            raise ValueError(f"BenchConfig.target_ratio must be a positive number, got {self.target_ratio!r}")

    @property
    def resolved_render_backend(self) -> str:
        if self.render_backend is not None:
            return self.render_backend
        return "cpu" if self.sim_backend == "physx_cpu" else "gpu"

    @property
    def resolved_fixture_poses(self) -> str:
        if self.fixture_poses is not None:
            return self.fixture_poses
        return "optimal" if self.sim_backend == "physx_cpu" else "random_feasible"


# --------------------------------------------------------------------------------------------- #
# Envs
# --------------------------------------------------------------------------------------------- #
def _default_control_mode(env_id: str) -> str:
    from fixture_bench.tasks.base import default_control_mode_record

    return default_control_mode_record(env_id)["control_mode"]


def variant_kwargs(cfg: BenchConfig, name: str) -> tuple[str, dict]:
    """(env id, gym.make kwargs without num_envs / backends) of a variant."""
    if name == "ours":
        return cfg.env_id, dict(obs_mode="state", reward_mode=cfg.reward_mode, fixture="optimal")
    if name == "ours_impedance":
        kw = dict(obs_mode="state", reward_mode=cfg.reward_mode, fixture="optimal",
                  control_mode=IMPEDANCE_MODE_OF[_default_control_mode(cfg.env_id)], allow_unsupported_control_mode=True)
        from mani_skill.utils.registration import REGISTERED_ENVS

        if REGISTERED_ENVS[cfg.env_id].cls.default_uncertainty.motor_noise > 0:
            # the task's motor noise perturbs its own IK modes' commands only, and it refuses other modes with it on
            kw["uncertainty"] = {"motor_noise": 0.0}
        if cfg.sim_backend == "physx_cuda":
            kw["sim_config"] = dict(sim_freq=IMPEDANCE_CUDA_SIM_FREQ_HZ)
        return cfg.env_id, kw
    if name == "reference_default":
        return REFERENCE_ID, dict(obs_mode="state", control_mode="pd_ee_delta_pos")
    if name == "reference_no_reconfig":
        return REFERENCE_ID, dict(obs_mode="state", control_mode="pd_ee_delta_pos", reconfiguration_freq=0)
    raise ValueError(f"unknown variant {name!r}; allowed: {', '.join(VARIANT_NAMES)}")


def variants_for(cfg: BenchConfig, num_envs: int) -> tuple[str, ...]:
    # With num_envs > 1 ManiSkill's default reconfiguration_freq is 0: "no_reconfig" would be the same env.
    names = VARIANT_NAMES if num_envs == 1 else ("ours", "ours_impedance", "reference_default")
    return tuple(n for n in names if cfg.impedance or n != "ours_impedance")


def make_env(cfg: BenchConfig, name: str, num_envs: int):
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers PegInsertionSide-v1)

    import fixture_bench  # noqa: F401  (registers ours)

    env_id, kw = variant_kwargs(cfg, name)
    env = gym.make(env_id, num_envs=num_envs, sim_backend=cfg.sim_backend, render_backend=cfg.resolved_render_backend, **kw)
    if name == "reference_default" and num_envs > 1 and env.unwrapped.reconfiguration_freq != 0:
        raise RuntimeError(f"expected ManiSkill's default reconfiguration_freq=0 for {num_envs} envs, got "
                           f"{env.unwrapped.reconfiguration_freq}; measure reference_no_reconfig separately")
    return env


def random_feasible_poses(env, generator: torch.Generator, max_rounds: int = 200) -> torch.Tensor:
    """One fixture pose per env, uniform over the pose space (this env's fixture frame), rejection-sampled until
    ``fixture_pose_feasible`` accepts every env's in the current layout. ``(num_envs, d)`` on the CPU.

    For FixturePegInsertion-v2 in the task frame feasibility does not depend on the layout (the wall must stand
    on the box's top face, which moves with the hole; the peg starts 5-10 cm above that face, higher than the
    1.5 cm wall), so poses drawn once stay valid at every later reset; a reset that finds one infeasible raises.
    """
    u = env.unwrapped
    space = u.fixture_pose_space
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)
    n = u.num_envs
    poses = low + (high - low) * torch.rand(n, low.numel(), generator=generator)
    for _ in range(max_rounds):
        ok = u.fixture_pose_feasible(poses).cpu()
        if bool(ok.all()):
            return poses
        bad = int((~ok).sum())
        poses[~ok] = low + (high - low) * torch.rand(bad, low.numel(), generator=generator)
    raise RuntimeError(f"{int((~ok).sum())} of {n} envs found no feasible fixture pose in {max_rounds} draws each")


class Runner:
    """One live env of one variant, with what its resets need."""

    def __init__(self, cfg: BenchConfig, name: str, num_envs: int):
        self.cfg, self.name, self.num_envs = cfg, name, num_envs
        self.env = make_env(cfg, name, num_envs)
        u = self.env.unwrapped
        self.device = u.device
        self.action_dim = int(u.single_action_space.shape[0])
        self.reset_options: Optional[dict] = None
        self.env.reset(seed=cfg.seed)
        if name in ("ours", "ours_impedance") and cfg.resolved_fixture_poses == "random_feasible":
            g = torch.Generator().manual_seed(cfg.seed)
            poses = random_feasible_poses(self.env, g)
            self.reset_options = {"fixture": "custom", "fixture_pose": poses}
            self.env.reset(seed=cfg.seed, options=self.reset_options)
            self.pose_summary = {"min": poses.min(0).values.tolist(), "max": poses.max(0).values.tolist(),
                                 "distinct": int(torch.unique(poses, dim=0).shape[0])}
        else:
            self.pose_summary = None
        self.is_cuda = self.device.type == "cuda"

    def sync(self):
        if self.is_cuda:
            torch.cuda.synchronize()

    def reset(self, seed=None):
        self.env.reset(seed=seed, options=self.reset_options)

    def warmup(self, actions: torch.Tensor):
        self.reset(self.cfg.seed)
        for a in actions:
            self.env.step(a[..., : self.action_dim])
        self.sync()

    def measure(self, actions: torch.Tensor, resets: bool) -> dict:
        """Time ``len(actions)`` control steps; with resets, one before every ``episode_steps`` steps (timed)."""
        ep = self.cfg.episode_steps
        acts = actions[..., : self.action_dim]
        reset_s = 0.0
        n_resets = 0
        if not resets:
            self.reset(self.cfg.seed)
        self.sync()
        t0 = time.perf_counter()
        for i in range(acts.shape[0]):
            if resets and i % ep == 0:
                tr = time.perf_counter()
                self.reset(self.cfg.seed if i == 0 else None)
                self.sync()
                reset_s += time.perf_counter() - tr
                n_resets += 1
            self.env.step(acts[i])
        self.sync()
        total = time.perf_counter() - t0
        steps = int(acts.shape[0])
        return dict(
            steps=steps,
            seconds=total,
            steps_per_s=steps / total,
            env_steps_per_s=steps * self.num_envs / total,
            reset_count=n_resets,
            reset_ms_mean=1000 * reset_s / n_resets if n_resets else None,
            step_ms_mean=1000 * (total - reset_s) / steps,
        )

    def close(self):
        self.env.close()
        del self.env
        gc.collect()
        if self.is_cuda:
            torch.cuda.empty_cache()


def action_sequence(cfg: BenchConfig, repeat: int, steps: int, num_envs: int, device) -> torch.Tensor:
    """``(steps, num_envs, ACTION_DIM_MAX)`` uniform in [-1, 1], seeded by ``[seed, repeat]``; generated before timing."""
    rng = np.random.default_rng([cfg.seed, repeat])
    a = rng.uniform(-1.0, 1.0, size=(steps, num_envs, ACTION_DIM_MAX)).astype(np.float32)
    return torch.from_numpy(a).to(device)


# --------------------------------------------------------------------------------------------- #
# Profiling
# --------------------------------------------------------------------------------------------- #
def _bucket(filename: str) -> str:
    f = filename.replace("\\", "/")
    for key in ("fixture_bench/tasks/base.py", "fixture_bench/tasks/peg_insertion.py", "fixture_bench/tasks/wrench.py",
                "fixture_bench/potential_field.py",
                "fixture_bench/fixtures.py", "fixture_bench/agents.py"):
        if f.endswith(key):
            return key
    if "/mani_skill/" in f:
        return "mani_skill/" + f.split("/mani_skill/", 1)[1].split("/", 1)[0]
    if "/torch/" in f:
        return "torch (python)"
    if "/gymnasium/" in f:
        return "gymnasium"
    return "other"


def profile_ours(cfg: BenchConfig, runner: Runner, actions: torch.Tensor) -> dict:
    """cProfile ours for ``len(actions)`` steps with resets. Returns self time per source bucket (physics is the
    ``sapien.pysapien.step`` builtin) and the top functions by self time, both in ms per control step."""
    prof = cProfile.Profile()
    prof.enable()
    runner.measure(actions, resets=True)
    prof.disable()
    st = pstats.Stats(prof, stream=io.StringIO())
    steps = int(actions.shape[0])
    buckets: dict[str, float] = {}
    funcs = []
    for (filename, line, fn), (cc, nc, tt, ct, callers) in st.stats.items():
        if filename == "~":
            key = "physx step (sapien.pysapien.step)" if "sapien.pysapien.step" in fn else "builtins (torch ops, sapien getters)"
        else:
            key = _bucket(filename)
        buckets[key] = buckets.get(key, 0.0) + tt
        funcs.append((tt, ct, nc, f"{Path(filename).name}:{line}({fn})" if filename != "~" else fn))
    funcs.sort(reverse=True)
    return dict(
        steps=steps,
        total_ms_per_step=1000 * st.total_tt / steps,
        self_ms_per_step_by_source={k: 1000 * v / steps for k, v in sorted(buckets.items(), key=lambda kv: -kv[1])},
        top_functions=[dict(function=name, self_ms_per_step=1000 * tt / steps, cumulative_ms_per_step=1000 * ct / steps,
                            calls_per_step=nc / steps) for tt, ct, nc, name in funcs[:25]],
        note="cProfile slows Python code more than the physics builtin; read the shares, not the absolute speed",
    )


# --------------------------------------------------------------------------------------------- #
# The run
# --------------------------------------------------------------------------------------------- #
def _median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def _record_control(info: dict, runner: Runner) -> None:
    u = runner.env.unwrapped
    info["control_mode"] = u.control_mode
    info["sim_freq_hz"] = int(u.sim_freq)
    if hasattr(u, "control_mode_record"):  # ours: whether the task lists the mode (the impedance variant's opt-in)
        info["control_mode_supported"] = u.control_mode_record["control_mode_supported"]


def _ratios_of(sel: list[dict], med: dict, num: str, dens: tuple[str, ...]) -> tuple[dict, dict]:
    """``num``'s median steps/s over each of ``dens``', and the median of the per-repeat ratios (None if unmeasured)."""
    ratios, paired = {}, {}
    for ref in dens:
        if ref not in med or num not in med:
            ratios[ref], paired[ref] = None, None
            continue
        ratios[ref] = med[num] / med[ref]
        by_rep: dict = {}
        for r in sel:
            by_rep.setdefault(r["repeat"], {})[r["variant"]] = r["steps_per_s"]
        paired[ref] = _median([d[num] / d[ref] for d in by_rep.values() if num in d and ref in d])
    return ratios, paired


def summarize(runs: list[dict], cfg: BenchConfig) -> list[dict]:
    out = []
    for n in cfg.num_envs:
        for mode in cfg.reset_modes:
            resets = mode == "resets"
            sel = [r for r in runs if r["num_envs"] == n and r["resets"] == resets]
            names = [v for v in VARIANT_NAMES if any(r["variant"] == v for r in sel)]
            med = {v: _median([r["steps_per_s"] for r in sel if r["variant"] == v]) for v in names}
            med_reset = {v: (_median([r["reset_ms_mean"] for r in sel if r["variant"] == v]) if resets else None) for v in names}
            med_step = {v: _median([r["step_ms_mean"] for r in sel if r["variant"] == v]) for v in names}
            refs = ("reference_default", "reference_no_reconfig")
            ratios, paired = _ratios_of(sel, med, "ours", refs)
            row = dict(num_envs=n, resets=resets, median_steps_per_s=med,
                       median_env_steps_per_s={v: s * n for v, s in med.items()},
                       median_reset_ms=med_reset, median_step_ms=med_step, ratios=ratios,
                       median_paired_ratios=paired)
            if "ours_impedance" in med:
                # ours_impedance over ours (the IK mode, same task) and over the references
                row["impedance_ratios"], row["impedance_median_paired_ratios"] = _ratios_of(sel, med, "ours_impedance",
                                                                                            ("ours", *refs))
            out.append(row)
    return out


def run(cfg: BenchConfig) -> dict:
    """Measure, and (``cfg.write``) write the result and regenerate the table. Returns the result dict."""
    if cfg.write:
        check_out_dir(cfg.leaderboards_dir, "--leaderboards-dir")  # made when the result is written, as train's and outer's
    if cfg.sim_backend == "physx_cuda" and not torch.cuda.is_available():
        raise RuntimeError("--sim-backend physx_cuda needs a CUDA GPU and a CUDA build of torch; none is visible")
    # as `fixture-bench bench` does (the CLI freezes its imports): both entry points time the same resets, which
    # for PegInsertionSide-v1, rebuilding its scene each CPU reset, include ManiSkill's full gc.collect
    freeze_imports_out_of_gc()
    t_start = time.time()
    date = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    machine = describe_machine()
    runs: list[dict] = []
    variants_info: dict[str, Any] = {}
    profile = None
    for n in cfg.num_envs:
        names = variants_for(cfg, n)
        for name in names:
            env_id, kw = variant_kwargs(cfg, name)
            variants_info[name] = dict(env_id=env_id, kwargs=kw)
            if name in ("ours", "ours_impedance") and cfg.resolved_fixture_poses == "random_feasible":
                variants_info[name]["reset_options"] = "fixture='custom', one feasible pose per env (uniform over the pose space)"
        if cfg.sim_backend == "physx_cpu":
            # All envs alive at once, interleaved, so slow phases of a shared machine hit every variant.
            runners = {name: Runner(cfg, name, n) for name in names}
            for name, r in runners.items():
                variants_info[name]["fixture_poses"] = r.pose_summary
                _record_control(variants_info[name], r)
                if cfg.warmup_steps:
                    r.warmup(action_sequence(cfg, WARMUP_STREAM, cfg.warmup_steps, n, r.device))
            for rep in range(cfg.repeats):
                order = names[rep % len(names):] + names[: rep % len(names)]
                acts = action_sequence(cfg, rep, cfg.steps, n, "cpu")
                for mode in cfg.reset_modes:
                    for name in order:
                        m = runners[name].measure(acts, resets=mode == "resets")
                        runs.append(dict(num_envs=n, variant=name, repeat=rep, resets=mode == "resets", **m))
                        _print_run(runs[-1])
            if cfg.profile_steps:
                profile = profile_ours(cfg, runners["ours"], action_sequence(cfg, PROFILE_STREAM, cfg.profile_steps, n, "cpu"))
            for r in runners.values():
                r.close()
        else:
            # One env at a time on the GPU: a 4096-env scene is large and the GPU is not shared.
            for name in names:
                r = Runner(cfg, name, n)
                variants_info[name][f"fixture_poses_{n}"] = r.pose_summary
                _record_control(variants_info[name], r)
                if cfg.warmup_steps:
                    r.warmup(action_sequence(cfg, WARMUP_STREAM, cfg.warmup_steps, n, r.device))
                for rep in range(cfg.repeats):
                    acts = action_sequence(cfg, rep, cfg.steps, n, r.device)
                    for mode in cfg.reset_modes:
                        m = r.measure(acts, resets=mode == "resets")
                        runs.append(dict(num_envs=n, variant=name, repeat=rep, resets=mode == "resets", **m))
                        _print_run(runs[-1])
                if cfg.profile_steps and name == "ours" and profile is None:
                    profile = profile_ours(cfg, r, action_sequence(cfg, PROFILE_STREAM, cfg.profile_steps, n, r.device))
                r.close()
    summary = summarize(runs, cfg)
    with_resets = [s for s in summary if s["resets"]]
    result = dict(
        schema=SCHEMAS["throughput"].schema,
        kind="throughput",
        date_utc=date,
        wall_time_s=time.time() - t_start,
        config={**asdict(cfg), "render_backend": cfg.resolved_render_backend, "fixture_poses": cfg.resolved_fixture_poses,
                "leaderboards_dir": str(cfg.leaderboards_dir)},
        machine=machine,
        variants=variants_info,
        reference_for_ratio="reference_default",
        target_ratio=cfg.target_ratio,
        meets_target=(all(s["ratios"]["reference_default"] >= cfg.target_ratio for s in with_resets) if with_resets else None),
        runs=runs,
        summary=summary,
        profile=profile,
    )
    _print_summary(result)
    if cfg.write:
        path = write_result(cfg.leaderboards_dir / "results" / "throughput", host_kind(machine), result)
        print(f"wrote {path}")
        md = regenerate_table_after_run("throughput", cfg.leaderboards_dir / "results" / "throughput",
                                        cfg.leaderboards_dir / "throughput.md", path, cfg.accept_dirty)
        print(f"regenerated {md}")
        result["_path"] = str(path)
    return result


def _print_run(r: dict):
    extra = f", reset {r['reset_ms_mean']:.1f} ms" if r["reset_ms_mean"] is not None else ""
    print(f"  envs={r['num_envs']:<5} {'resets' if r['resets'] else 'no resets':<9} rep {r['repeat']} {r['variant']:<22} "
          f"{r['steps_per_s']:8.1f} steps/s (step {r['step_ms_mean']:.2f} ms{extra})", flush=True)


def _print_summary(result: dict):
    print("\nmedian control steps/s (whole batch)")
    for s in result["summary"]:
        med = "  ".join(f"{k}={v:.1f}" for k, v in s["median_steps_per_s"].items())
        rat = "  ".join(f"ours/{k}={v:.3f}" for k, v in s["ratios"].items() if v is not None)
        print(f"  envs={s['num_envs']:<5} {'resets' if s['resets'] else 'no resets':<9} {med}\n      {rat}")
    print(f"target ours/reference_default >= {result['target_ratio']} with resets: "
          f"{'met' if result['meets_target'] else 'NOT met' if result['meets_target'] is not None else 'not measured'}")
    if result.get("profile"):
        p = result["profile"]
        print(f"\nprofile of ours ({p['steps']} steps with resets, {p['total_ms_per_step']:.2f} ms/step under cProfile), self time:")
        for k, v in list(p["self_ms_per_step_by_source"].items())[:10]:
            print(f"  {v:6.3f} ms/step  {k}")


def main(cfg: BenchConfig) -> dict:
    return run(cfg)


if __name__ == "__main__":
    import sys

    from fixture_bench.cards import renamed_task_flags

    main(tyro.cli(BenchConfig, args=renamed_task_flags(sys.argv[1:], "fixture-bench bench")))
