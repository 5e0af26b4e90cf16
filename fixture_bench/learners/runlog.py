"""What PPO and SAC share around the algorithm: the run's common config, its folder, logs, checkpoints, resume.

A run lives in ``<runs_dir>/<run_name>/`` (``run_name`` defaults to ``{env_id}__{exp_name}__{seed}__{time}``):

- ``config.json``: the config it was started with (a resume must match it);
- ``log.jsonl``: one row per ``log_interval_steps`` (``step``, ``steps_per_s``, ``success_rate``, losses, ...);
  a resumed run first drops the rows written after its last checkpoint, so the log continues, never restarts;
- ``tb/``: the same scalars as TensorBoard events (``purge_step`` drops the lost tail on resume);
- ``checkpoints/step_XXXXXXXX.pt``: every ``checkpoint_interval_steps`` env steps, the agent's full state
  (networks, optimisers, observation normaliser, RNG states, step counters), each loadable as a deterministic
  policy with ``fixture_bench.learners.load_policy``;
- ``resume.pt``: the latest checkpoint plus what only a resume needs (SAC's replay buffer, PPO's partial
  rollout, the episode statistics), replaced in place: keeping one buffer per checkpoint would cost GBs;
- ``summary.json``: written when the run completes (the dict ``train`` returns);
- ``run.lock``: the exclusive ``fcntl`` lock of the process training in the folder (its pid inside); the lock
  dies with its holder, so a killed run never leaves the folder locked;
- ``resume_fallbacks.json``: only when a resume found ``resume.pt`` unreadable and continued from the newest
  ``step_*.pt`` that loads instead (what it lost is listed there and in the summary).

Every ``.pt`` file is read with ``torch.load(weights_only=True)`` (:func:`load_torch_file`): tensors and plain
data only, never an arbitrary pickle.

Every file is written atomically (a temporary file in the same folder, then ``os.replace``), so a run killed at
any instant leaves the previous checkpoint intact.
"""

from __future__ import annotations

import collections
import dataclasses
import fcntl
import io
import json
import math
import os
import random
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np
import torch
import tyro

from fixture_bench.io import _json_default, atomic_write_bytes, atomic_write_json, atomic_write_text
from fixture_bench.results.provenance import utc_timestamp
from fixture_bench.learners.tracking import active

RESUME_MAY_DIFFER = ("resume", "run_name", "device", "runs_dir")
"""Config fields a resumed run may change (where it lives and runs: a run folder moved elsewhere resumes there);
any other difference from the stored config is an error."""
_RUN_NAME_OK = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-+")


@dataclass
class RunConfig:
    """Fields every learner shares (the environment, the budget, the run's folder and logs)."""

    env_id: str = "FixturePegInsertion-v2"
    """Registered task id."""
    exp_name: str = "run"
    """Experiment name, the second part of the run name."""
    seed: int = 1
    """Seed of the networks' initialisation, the exploration noise and the training envs' resets."""
    fixture: str = "optimal"
    """The fixture condition trained with: ``none``, ``optimal``, ``suboptimal``, ``blocking`` or ``custom`` (the
    last needs ``env_kwargs={"fixture_pose": ...}``)."""
    env_kwargs: tyro.conf.Suppress[dict[str, Any]] = field(default_factory=dict)
    """Further gym.make kwargs of every env (a task card's condition minus ``fixture``; Python callers only)."""
    reward_mode: Literal["sparse", "dense", "normalized_dense"] = "sparse"
    """``sparse``: the paper's +5 on success / -1 further than 4 cm / 0 (the headline track); ``dense``:
    the task's shaped reward."""
    ignore_terminations: bool = False
    """Train with terminations ignored: every episode runs to the time limit, a success state keeps paying its
    reward each step it holds, and the critics bootstrap through it (ManiSkill's SAC default, an infinite-horizon
    task). The dense track needs this: when a success ends the episode its 5 is paid once, while hovering just short
    of success pays the shaping every step, up to 3 / (1 - gamma) = 15 at gamma 0.8, so the optimal policy under the
    dense reward is not to succeed. The sparse track (at most 0 short of success) keeps the paper's episode end at success."""
    obs_mode: Literal["state", "rgb"] = "state"
    """``state``: the task's flat state with its noisy estimates (never the truth); ``rgb``: the cameras' images
    plus the same state, through a small CNN (meant for GPU users: rendering on CPU costs ~10x)."""
    backend: Literal["cpu", "gpu", "batched-cpu"] = "cpu"
    """``cpu``: one spawned worker process per env (physx_cpu); ``gpu``: one physx_cuda scene of num_envs;
    ``batched-cpu``: the GPU backend's code over one physx_cpu env (num_envs 1), to check that path without CUDA."""
    num_envs: int = 1
    """Parallel envs (on the CPU backend, worker processes: at most the cores you can spare)."""
    total_timesteps: int = 40_000
    """Training budget in env steps, summed over envs (the paper's 40k for peg insertion)."""
    checkpoint_interval_steps: int = 500
    """A checkpoint every this many env steps (the task card's interval; 500 for peg insertion)."""
    log_interval_steps: int = 1_000
    """A log row (JSONL, TensorBoard) and a progress line every this many env steps."""
    success_window_episodes: int = 20
    """``success_rate`` in the log is over the last this many finished training episodes."""
    runs_dir: Path = Path("runs")
    """Folder holding the run folders."""
    run_name: Optional[str] = None
    """The run's folder name; default ``{env_id}__{exp_name}__{seed}__{UTC time}``. With ``resume``: the run to
    continue (default: the newest unfinished run of this env_id, exp_name and seed under runs_dir)."""
    resume: bool = False
    """Continue a killed run from its last checkpoint (its config must match this one)."""
    device: Optional[str] = None
    """Torch device of the networks; default ``cuda`` for the GPU backend, else ``cpu``."""
    torch_threads: int = 1
    """``torch.set_num_threads`` of the learner process (the CPU backend's workers use one each)."""

    def check(self) -> None:
        """``ValueError`` naming the field and the bad value."""
        from fixture_bench.tasks import FIXTURE_MODES

        if self.fixture not in FIXTURE_MODES:
            raise ValueError(f"fixture={self.fixture!r} is not a fixture mode; allowed: {', '.join(FIXTURE_MODES)}")
        if "fixture" in self.env_kwargs:
            raise ValueError("env_kwargs must not hold 'fixture': set the config's fixture field instead")
        for name in ("num_envs", "total_timesteps", "checkpoint_interval_steps", "log_interval_steps",
                     "success_window_episodes", "torch_threads"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        for name in ("exp_name",) + (("run_name",) if self.run_name is not None else ()):
            v = getattr(self, name)
            if not v or not set(v) <= _RUN_NAME_OK or ".." in v:
                raise ValueError(f"{name}={v!r} must be non-empty letters, digits and _ . - + without '..' (it names a folder)")
        if self.backend == "gpu" and self.device is not None and not self.device.startswith("cuda"):
            raise ValueError(f"backend='gpu' keeps observations on the GPU; device={self.device!r} is not CUDA")
        if self.backend == "batched-cpu":
            if self.num_envs != 1:
                raise ValueError(f"backend='batched-cpu' runs one physx_cpu env; num_envs={self.num_envs} is not "
                                 "allowed (use backend='cpu' for parallel CPU envs)")
            if self.device is not None and self.device != "cpu":
                raise ValueError(f"backend='batched-cpu' keeps observations on the CPU; device={self.device!r} is not 'cpu'")

    @property
    def torch_device(self) -> torch.device:
        return torch.device(self.device or ("cuda" if self.backend == "gpu" else "cpu"))


def _json_safe(o):
    if isinstance(o, Path) or hasattr(o, "tolist"):
        return _json_default(o)
    return repr(o)  # e.g. a FixtureSchedule in env_kwargs: recorded, compared on resume by its repr


def config_to_dict(cfg) -> dict:
    """A JSON-safe dict of a config (paths as strings; objects in env_kwargs as their repr)."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out[f.name] = json.loads(json.dumps(v, default=_json_safe))
    return out


# --------------------------------------------------------------------------------------------- #
# Files
# --------------------------------------------------------------------------------------------- #
def atomic_torch_save(obj: Any, path: Path) -> Path:
    """``torch.save`` through :func:`fixture_bench.io.atomic_write_bytes` (replacing): never a half file."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue(), overwrite=True)


CHECKPOINT_KEYS = ("algo", "config", "global_step", "session", "wall_time_s", "rng", "agent", "shapes", "act_dim",
                   "action_low", "action_high", "updates")
"""What every learner checkpoint (``checkpoints/step_*.pt``) holds."""
RESUME_KEYS = {"sac": ("optimizers", "update_credit", "replay_buffer", "episodes"), "ppo": ("optimizer", "rollout", "episodes")}
"""What ``resume.pt`` holds beyond :data:`CHECKPOINT_KEYS`, per learner."""
STEP_ONLY_LOST = {"sac": ("replay_buffer", "nstep_window", "episodes"), "ppo": ("rollout", "episodes")}
"""What a resume from a ``step_*.pt`` (``resume.pt`` unreadable) does without: only ``resume.pt`` holds it."""


def load_torch_file(path: Path | str, what: str) -> Any:
    """``torch.load(path, weights_only=True)`` onto the CPU: tensors and plain data only, so a file cannot run code.
    Anything that does not load (a pickle of other objects, random bytes, a truncated file) raises one
    ``ValueError`` naming the file and ``what`` it should have been, never the unpickler's traceback."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path} does not exist (or is not a file)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (untrusted bytes: UnpicklingError, RuntimeError, EOFError, OSError, ...)
        text = str(e)
        m = re.search(r"[Uu]nsupported (?:global: )?GLOBAL (\S+)", text)
        # torch's own message (with its advice to retry with the unsafe loader) is replaced by its one relevant line
        detail = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", text)
        first = detail.group(1) if detail else (text.splitlines()[0] if text else "no message")
        if m:
            why = f"it asks to unpickle {m.group(1)}, and fixture-bench loads only tensors and plain data"
        else:
            why = f"it does not load as a torch file ({type(e).__name__}: {first[:160]})"
        raise ValueError(f"{path} is not a fixture-bench {what}: {why}") from None


def check_payload(obj: Any, path: Path | str, what: str, keys: tuple[str, ...]) -> dict:
    """``obj`` (a loaded file) as the dict of a fixture-bench ``what`` holding ``keys``; else a ``ValueError``
    naming the file and what is missing."""
    if not isinstance(obj, dict):
        raise ValueError(f"{path} is not a fixture-bench {what}: it holds a {type(obj).__name__}, not a dict")
    algo = obj.get("algo")
    from fixture_bench.learners import LEARNERS

    if algo not in LEARNERS:
        raise ValueError(f"{path} is not a fixture-bench {what} (algo {algo!r}; allowed: {', '.join(LEARNERS)})")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise ValueError(f"{path} is not a complete fixture-bench {what}: it lacks {', '.join(missing)}")
    config, step = obj["config"], obj["global_step"]
    if not (isinstance(config, dict) and {"env_id", "obs_mode"} <= set(config)) or not (
            isinstance(step, int) and not isinstance(step, bool) and step >= 0):
        raise ValueError(f"{path} is not a fixture-bench {what}: config must be a dict with env_id and obs_mode and "
                         f"global_step an int >= 0, got a {type(config).__name__} config and global_step {step!r}")
    return obj


def load_resume_state(path: Path | str, algo: Optional[str] = None) -> dict:
    """A run's ``resume.pt``, loaded and checked (every key a resume reads); ``algo``: the learner it must be of."""
    state = check_payload(load_torch_file(path, "resume file"), path, "resume file", CHECKPOINT_KEYS)
    check_payload(state, path, "resume file", RESUME_KEYS[state["algo"]])
    if algo is not None and state["algo"] != algo:
        raise ValueError(f"{path} is a {state['algo']} resume file, not {algo}")
    return state


class RunLock:
    """An exclusive ``fcntl.flock`` on ``<run folder>/run.lock`` for as long as one process trains in the folder.
    The kernel drops the lock when its holder exits or dies, so a lock is never stale; the file keeps the last
    holder's pid for the refusal's message."""

    FILE = "run.lock"

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / self.FILE
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ValueError(f"run folder {run_dir} is in use by process {holder} (it holds {self.path}); wait for "
                             "it to end, or stop it, before training in this folder") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd: Optional[int] = fd

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def checkpoint_path(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"step_{step:08d}.pt"


def list_checkpoints(run_dir: Path) -> list[Path]:
    """The run's policy checkpoints, by step."""
    return sorted((Path(run_dir) / "checkpoints").glob("step_*.pt"))


def rng_state() -> dict:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    # numpy's state as plain ints and lists: a checkpoint holding an ndarray would not load with weights_only=True
    numpy_state = {"bit_generator": name, "keys": keys.tolist(), "pos": int(pos), "has_gauss": int(has_gauss),
                   "cached_gaussian": float(cached)}
    s = {"python": random.getstate(), "numpy": numpy_state, "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        s["cuda"] = torch.cuda.get_rng_state_all()
    return s


def set_rng_state(s: dict) -> None:
    random.setstate(s["python"])
    n = s["numpy"]
    np.random.set_state((n["bit_generator"], np.asarray(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    torch.set_rng_state(s["torch"])
    if "cuda" in s and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(s["cuda"])


def start_training(cfg: "RunConfig", algo: str, env_wrapper=None):
    """A learner's start, shared by SAC and PPO: the run folder opened (and locked), then its training envs.
    Returns ``(run, envs, reset_seeds)``; ``envs`` is ``None`` when the run had already finished
    (``run.finished_summary``). Every training reset, autoresets included, draws from the card's
    ``training_reset_seeds`` (never a validation or evaluation seed)."""
    from fixture_bench.cards import load_card
    from fixture_bench.vector.vec_env import make_vec_env

    # looked up before the run folder exists, so an env without a card leaves none behind
    reset_seeds = load_card(cfg.env_id).training_reset_seeds
    run = Run.open(cfg, algo, env_wrapper)  # checks the config first (torch_threads included)
    torch.set_num_threads(cfg.torch_threads)
    if run.finished_summary is not None:
        print(f"[{run.name}] already finished at step {run.finished_summary['env_steps']}; nothing to do", flush=True)
        return run, None, reset_seeds
    seed_everything(cfg.seed)
    try:
        envs = make_vec_env(cfg.env_id, cfg.num_envs, backend=cfg.backend, obs_mode=cfg.obs_mode,
                            reward_mode=cfg.reward_mode, ignore_terminations=cfg.ignore_terminations,
                            env_kwargs={"fixture": cfg.fixture, **cfg.env_kwargs}, device=cfg.torch_device,
                            env_wrapper=env_wrapper, reset_seed_range=(reset_seeds.start, reset_seeds.stop))
    except BaseException:
        run.close()  # the run folder's lock goes with the failed start
        raise
    return run, envs, reset_seeds


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def env_reset_seed(seed: int, session: int) -> int:
    """Seed of the training envs' first reset in a session (0: the run's start; k: its k-th resume). Drawn at
    >= 2**30, so training never replays the task cards' held-out evaluation seeds (small numbers)."""
    return 2**30 + int(np.random.SeedSequence([seed, session]).generate_state(1)[0]) % 2**29


# --------------------------------------------------------------------------------------------- #
# The run: folder, resume, logs
# --------------------------------------------------------------------------------------------- #
class Run:
    """A run's folder and logs. ``Run.open(cfg, algo)`` starts one, or finds the one to resume; then
    ``resume_state`` is the loaded ``resume.pt`` (None when starting at step 0)."""

    def __init__(self, cfg: RunConfig, algo: str, run_dir: Path, resume_state: Optional[dict], finished: Optional[dict],
                 lock: Optional[RunLock] = None):
        self.cfg, self.algo, self.dir = cfg, algo, run_dir
        self.name = run_dir.name
        self.resume_state = resume_state
        self.finished_summary = finished
        self._lock = lock
        self.session = 0 if resume_state is None else resume_state["session"] + 1
        start_step = 0 if resume_state is None else resume_state["global_step"]
        self.wall_time_before = 0.0 if resume_state is None else resume_state["wall_time_s"]
        self._t0 = time.perf_counter()
        self._last_log = (time.perf_counter(), start_step)
        s = None if resume_state is None else resume_state.get("episodes")  # a step_*.pt fallback has none
        self.episodes = collections.deque(s["recent"] if s else [], maxlen=cfg.success_window_episodes)
        self.episodes_total = s["total"] if s else 0
        self.successes_total = s["successes"] if s else 0
        self._writer = None
        if active() is not None:  # --track: the W&B run lives in this folder, opened before the first log row
            active().attach(run_dir, config_to_dict(cfg))
        if finished is None:
            self._open_logs(start_step, resume_state is not None)

    # ---------------------------------------------------------------- opening
    @classmethod
    def open(cls, cfg: RunConfig, algo: str, env_wrapper: Optional[Any] = None) -> "Run":
        """``env_wrapper``: the envs' wrapper (see :func:`wrapper_identity`), recorded in ``env_wrapper.json`` when the
        run starts and checked on ``--resume``: a run continues only in the world it began in. The returned run holds
        the folder's :class:`RunLock` until :meth:`close` (a finished run's, which trains no more, is released here)."""
        cfg.check()
        wrapper = wrapper_identity(env_wrapper)
        runs_dir = Path(cfg.runs_dir)
        if cfg.resume:
            run_dir = runs_dir / cfg.run_name if cfg.run_name else _newest_unfinished(runs_dir, cfg)
            if not (run_dir / "config.json").is_file():
                raise ValueError(f"--resume: {run_dir} is not a run folder (no config.json)")
            lock = RunLock(run_dir)
            try:
                _check_same_config(json.loads((run_dir / "config.json").read_text()), config_to_dict(cfg), run_dir,
                                   config_to_dict(type(cfg)()))
                stored = json.loads((run_dir / WRAPPER_FILE).read_text()) if (run_dir / WRAPPER_FILE).is_file() else None
                if stored != wrapper:
                    raise ValueError(f"--resume: {run_dir} was trained with env wrapper {stored}; this run is given {wrapper}")
                if (run_dir / "summary.json").is_file():
                    lock.release()
                    return cls(cfg, algo, run_dir, None, json.loads((run_dir / "summary.json").read_text()))
                state = _resume_state(run_dir, algo)
                return cls(cfg, algo, run_dir, state, None, lock)
            except BaseException:
                lock.release()
                raise
        name = cfg.run_name or f"{cfg.env_id}__{cfg.exp_name}__{cfg.seed}__{utc_timestamp()}"
        run_dir = runs_dir / name
        if run_dir.exists():
            raise ValueError(f"run folder {run_dir} already exists; pass --resume to continue it or another --run-name")
        try:
            run_dir.mkdir(parents=True)
        except FileExistsError:
            raise ValueError(f"run folder {run_dir} was just created by another process; pass --resume to continue "
                             "it once that process ends, or another --run-name") from None
        lock = RunLock(run_dir)
        try:
            if wrapper is not None:
                atomic_write_json(run_dir / WRAPPER_FILE, wrapper)
            atomic_write_json(run_dir / "config.json", {"algo": algo, **config_to_dict(cfg)})
            return cls(cfg, algo, run_dir, None, None, lock)
        except BaseException:
            lock.release()
            raise

    def _open_logs(self, start_step: int, resumed: bool) -> None:
        from torch.utils.tensorboard import SummaryWriter

        log = self.dir / "log.jsonl"
        if log.exists():
            # keep the rows up to the checkpoint we continue from (none when killed before the first one)
            rows = [ln for ln in log.read_text().splitlines() if ln.strip()]
            if rows and not _parses(rows[-1]):
                rows = rows[:-1]  # a row cut off by the kill
            kept = [ln for ln in rows if json.loads(ln)["step"] <= start_step] if resumed else []
            atomic_write_text(log, "".join(ln + "\n" for ln in kept), overwrite=True)
        if not resumed and (self.dir / "tb").exists():
            shutil.rmtree(self.dir / "tb")  # events of a session killed before its first checkpoint
        self._log = open(log, "a")
        self._writer = SummaryWriter(str(self.dir / "tb"), purge_step=start_step if resumed else None)

    # ---------------------------------------------------------------- episodes and logs
    @property
    def wall_time_s(self) -> float:
        return self.wall_time_before + time.perf_counter() - self._t0

    def record_episodes(self, info: dict) -> None:
        """Add the episodes that ended this step (``info`` from a ``TorchVecEnv.step``)."""
        if "episode" not in info:
            return
        done = info["done"].cpu()
        ep = {k: v.cpu()[done] for k, v in info["episode"].items()}
        for s, r, n in zip(ep["success_once"].tolist(), ep["return"].tolist(), ep["length"].tolist()):
            self.episodes.append((bool(s), float(r), int(n)))
            self.episodes_total += 1
            self.successes_total += int(s)

    def episode_state(self) -> dict:
        return {"recent": list(self.episodes), "total": self.episodes_total, "successes": self.successes_total}

    def log(self, step: int, scalars: dict[str, float]) -> dict:
        """Write one log row (JSONL and TensorBoard) and print the progress line; returns the row."""
        now = time.perf_counter()
        t_prev, s_prev = self._last_log
        sps = (step - s_prev) / max(now - t_prev, 1e-9)
        self._last_log = (now, step)
        eps = list(self.episodes)
        row = {
            "step": step,
            "wall_time_s": round(self.wall_time_s, 3),
            "steps_per_s": round(sps, 2),
            "session": self.session,
            "episodes": self.episodes_total,
            "success_rate": (sum(e[0] for e in eps) / len(eps)) if eps else None,
            "return_mean": (sum(e[1] for e in eps) / len(eps)) if eps else None,
            "episode_length_mean": (sum(e[2] for e in eps) / len(eps)) if eps else None,
            **{k: (None if v is None or not math.isfinite(float(v)) else float(v)) for k, v in scalars.items()},
        }
        self._log.write(json.dumps(row) + "\n")
        self._log.flush()
        scalars = {f"train/{k}": v for k, v in row.items()
                   if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool)}
        for k, v in scalars.items():
            self._writer.add_scalar(k, v, step)
        self._writer.flush()
        if active() is not None:
            active().log(scalars, step)  # the same train/* as TensorBoard (--track)
        sr = "–" if row["success_rate"] is None else f"{row['success_rate']:.2f}"
        print(f"[{self.name}] step {step}/{self.cfg.total_timesteps} | {sps:.0f} steps/s | success {sr} "
              f"(last {len(eps)} episodes, {self.episodes_total} total) | {self.wall_time_s:.0f} s", flush=True)
        return row

    # ---------------------------------------------------------------- checkpoints
    def save_checkpoint(self, step: int, agent_state: dict, resume_extra: dict) -> Path:
        """``checkpoints/step_<step>.pt`` (agent state, loadable as a policy), then ``resume.pt`` (the same plus
        ``resume_extra``); the step file first, so ``resume.pt`` never names a checkpoint that is missing."""
        base = {"algo": self.algo, "config": config_to_dict(self.cfg), "global_step": step, "session": self.session,
                "wall_time_s": self.wall_time_s, "rng": rng_state(), **agent_state}
        path = atomic_torch_save(base, checkpoint_path(self.dir, step))
        atomic_torch_save({**base, "episodes": self.episode_state(), **resume_extra}, self.dir / "resume.pt")
        return path

    def finish(self, summary: dict) -> dict:
        atomic_write_json(self.dir / "summary.json", summary)
        self.close()
        return summary

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._log.close()
            self._writer = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def summary(self, step: int, **extra) -> dict:
        eps = list(self.episodes)
        return {
            "algo": self.algo, "run_name": self.name, "run_dir": str(self.dir), "env_id": self.cfg.env_id,
            "fixture": self.cfg.fixture, "reward_mode": self.cfg.reward_mode, "seed": self.cfg.seed, "env_steps": step,
            "finished": step >= self.cfg.total_timesteps, "sessions": self.session + 1,
            "wall_time_s": round(self.wall_time_s, 3), "episodes": self.episodes_total,
            "success_rate_final_window": (sum(e[0] for e in eps) / len(eps)) if eps else None,
            "checkpoints": [str(p) for p in list_checkpoints(self.dir)], **_fallbacks(self.dir), **extra,
        }


WRAPPER_FILE = "env_wrapper.json"
FALLBACKS_FILE = "resume_fallbacks.json"


def _resume_state(run_dir: Path, algo: str) -> Optional[dict]:
    """What a resume of ``run_dir`` continues from: its ``resume.pt``; if that does not load, the newest
    ``step_*.pt`` that does (said on stderr and recorded in ``resume_fallbacks.json``, with what only
    ``resume.pt`` held); None when the run was killed before its first checkpoint."""
    path = run_dir / "resume.pt"
    if not path.is_file():
        return None
    try:
        return load_resume_state(path, algo)
    except ValueError as bad:
        for ckpt in reversed(list_checkpoints(run_dir)):
            try:
                state = check_payload(load_torch_file(ckpt, "checkpoint"), ckpt, "checkpoint", CHECKPOINT_KEYS)
            except ValueError:
                continue
            if state["algo"] != algo:
                raise ValueError(f"--resume: {ckpt} is a {state['algo']} checkpoint, not {algo}") from None
            lost = STEP_ONLY_LOST[algo]
            print(f"--resume: {bad}; resuming from {ckpt} (step {state['global_step']}), the newest checkpoint that "
                  f"loads, without what only resume.pt held: {', '.join(lost)}", file=sys.stderr, flush=True)
            prior = json.loads((run_dir / FALLBACKS_FILE).read_text()) if (run_dir / FALLBACKS_FILE).is_file() else []
            entry = {"bad_file": str(path), "reason": str(bad), "resumed_from": str(ckpt),
                     "step": state["global_step"], "lost": list(lost)}
            atomic_write_json(run_dir / FALLBACKS_FILE, prior + [entry], overwrite=True)
            return state
        raise ValueError(f"--resume: {bad}; and no checkpoint under {run_dir / 'checkpoints'} loads either, so the "
                         f"run cannot continue: start it again (remove {run_dir} or pass another --run-name)") from None


def _fallbacks(run_dir: Path) -> dict:
    """The summary's record of resumes that continued from a ``step_*.pt`` (none: no entry)."""
    f = Path(run_dir) / FALLBACKS_FILE
    return {"resume_fallbacks": json.loads(f.read_text())} if f.is_file() else {}


def wrapper_identity(env_wrapper: Optional[Any]) -> Optional[dict]:
    """What identifies an env wrapper across sessions: its ``identity()`` dict (JSON data). A wrapper changes the
    world the run trains in (the learned placement chooses each episode's fixture pose), so it must say what it is."""
    if env_wrapper is None:
        return None
    ident = getattr(env_wrapper, "identity", None)
    if not callable(ident):
        raise ValueError(f"env_wrapper {env_wrapper!r} has no identity() method: a training run records what wraps its "
                         "envs, to resume in the same world")
    out = ident()
    json.dumps(out)  # must be JSON data
    return out


def _parses(line: str) -> bool:
    try:
        json.loads(line)
        return True
    except json.JSONDecodeError:
        return False


def _newest_unfinished(runs_dir: Path, cfg: RunConfig) -> Path:
    prefix = f"{cfg.env_id}__{cfg.exp_name}__{cfg.seed}__"
    cands = sorted(p for p in runs_dir.glob(prefix + "*") if p.is_dir() and not (p / "summary.json").exists())
    if not cands:
        raise ValueError(f"--resume: no unfinished run {prefix}* under {runs_dir}; start one without --resume")
    return cands[-1]  # the UTC timestamp in the name sorts by start time


def _check_same_config(stored: dict, given: dict, run_dir: Path, defaults: dict) -> None:
    """A field the stored config lacks was added to the config after the run began: the code then behaved as that
    field's default does (each new field's default keeps the old numbers), so the run resumes only at the default."""
    stored = {**defaults, **stored}
    diff = {k: (stored.get(k), v) for k, v in given.items() if k not in RESUME_MAY_DIFFER and stored.get(k) != v}
    if diff:
        lines = "; ".join(f"{k}: stored {a!r}, given {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"--resume: the config differs from {run_dir / 'config.json'}: {lines}")


EVAL_EVENTS_SUFFIX = ".eval"
"""The file name suffix of the evaluation's TensorBoard event files in a run's ``tb/`` (beside training's)."""


def write_eval_scalars(run_dir: Path | str, points: list[tuple[int, dict[str, float]]]) -> Path:
    """The evaluation of a run's checkpoints as TensorBoard scalars in its ``tb/`` (``eval/<name>`` at each
    ``(env step, {name: value})``), beside the training's ``train/*``. An earlier evaluation's event files are
    replaced (its result file is too), so TensorBoard never shows two evaluations as one curve."""
    from torch.utils.tensorboard import SummaryWriter

    tb = Path(run_dir) / "tb"
    for old in tb.glob(f"events.out.tfevents.*{EVAL_EVENTS_SUFFIX}"):
        old.unlink()
    writer = SummaryWriter(str(tb), filename_suffix=EVAL_EVENTS_SUFFIX)
    try:
        for step, scalars in points:
            for name, value in scalars.items():
                writer.add_scalar(f"eval/{name}", float(value), int(step))
            if active() is not None:
                active().log({f"eval/{name}": value for name, value in scalars.items()}, step)  # --track
    finally:
        writer.close()
    return tb


def crossed(prev_step: int, step: int, interval: int) -> bool:
    """Whether a multiple of ``interval`` lies in ``(prev_step, step]``."""
    return step // interval > prev_step // interval
