"""The outer-loop round driver (paper, Section IV-A, Algorithm 1 with the contextual Q-network).

One round: a context (a scene pinned by ``layout_seed``, drawn from the training layouts, which are disjoint
from the card's evaluation seeds) -> its depth image ``fixture_context()`` -> a fixture pose (table frame) ->
infeasible (``fixture_pose_feasible`` false): R^f = 0, nothing runs; else the inner loop runs ``budget``
episodes on that scene with the fixture there and its performance is R^f -> the bandit is told, the triple
(context, pose, R^f) is appended. Q_w is refitted on all triples every ``refit_every`` rounds.

How bandit and Q-network cooperate (the paper leaves it open; this is our reading, ``QGuidedSmoothedZooming``):
the bandit's covering balls, counts, radii and activation are Algorithm 1's, shared across contexts (they say
where the pose space has been explored and how finely). Until the first fit, a ball's score is its observed
mean plus 2 r(n), plain Smoothed Zooming. After a fit, a ball's mean is replaced by Q_w's prediction for the
*current* context at the ball's centre, plus the same count bonus 2 r(n); the pose is drawn uniformly in the
chosen ball (the smoothing). So the context moves the choice (Q_w knows where the hole is) while the count
bonus keeps exploring balls that were rarely tried.

Rounds are independent: up to ``workers`` run at once in spawned local processes (``workers=0``: in this
process, sharing its env), or as Ray tasks on an existing cluster (``ray_address``; the ``distributed`` extra, see
docs/ray.md). Everything is written as it arrives into the run folder:
``rounds.jsonl`` (one line per finished round, appended and fsynced), ``contexts/<layout_seed>.npz`` (the depth
image, hole position and optimal pose of each scene), ``state.json`` (the bandit's state_dict, the rounds in
flight, the config; atomically replaced) and ``qnet.pt``. A killed run resumes from these when started again
with the same ``--run-dir`` and config; a finished run (``result.json`` present) is never overwritten. ``--track``
logs each round and Q_w fit to a W&B run in the run folder (docs/watching_runs.md).

    fixture-bench outer --task peg_insertion --inner probe --rounds 48 --episodes-per-round 6
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np

from fixture_bench.bandits.algorithms import SmoothedZooming
from fixture_bench.io import atomic_write_json, atomic_write_with, check_out_dir, json_default, path_inside
from fixture_bench.results.provenance import describe_machine, host_kind, utc_timestamp
from fixture_bench.results.store import write_result
from fixture_bench.progress import progress
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir
from fixture_bench.learners.tracking import DEFAULT_MODE, DEFAULT_PROJECT

SCHEMA = "fixture_bench.outer/1"
STATE_FORMAT = "fixture_bench.outer_state/1"
MAX_LOCAL_WORKERS = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
"""Local worker processes beyond the cores this process may run on only thrash (each round is one busy process)."""


@dataclass(frozen=True)
class OuterConfig:
    """One outer-loop run: which task and inner loop, how many rounds, how rounds run and where files go."""

    task: str = "peg_insertion"
    """Task card name (``tasks/<name>.toml``) or env ID."""
    inner: Literal["probe", "sac", "ppo"] = "probe"
    """Inner loop: ``probe`` (the card's scripted probe; R^f = success rate over K episodes) or ``sac`` / ``ppo``
    (trained from scratch for K env steps; R^f = the success rate of its last 20 training episodes)."""
    rounds: int = 48
    """Outer-loop rounds (the bandit's horizon T^f)."""
    episodes_per_round: int = 6
    """K: the probe's budget per round, in episodes (also the spacing of the rounds' seeds)."""
    probe_near_credit: float = 0.0
    """The probe inner loop's partial credit, in [0, 1): a failed episode scores this times max(0, 1 - d / 4 cm), d the
    task's reference distance at its end (``ScriptedProbe.near_credit``); 0: R^f is the probe's success rate."""
    inner_steps: int = 3000
    """The SAC / PPO inner loop's budget per round, in environment steps."""
    refit_every: int = 8
    """N: refit Q_w on all triples after every N finished rounds (and after the last)."""
    workers: int = 2
    """Rounds run at once in spawned local processes (at most 2 here); 0 runs them in this process."""
    ray_address: Optional[str] = None
    """Run rounds as Ray tasks on the Ray cluster at this address (``host:port`` of its head, ``ray://host:10001`` or
    ``auto``) instead of local processes; ``workers`` then bounds the rounds in flight. Needs the ``distributed``
    extra (docs/ray.md)."""
    seed: int = 0
    """Seed of the bandit, the layout draws, the Q-network's initial weights and its fits."""
    train_layout_start: int = 0
    """First training layout seed; round contexts are drawn uniformly from ``train_layout_count`` seeds from here."""
    train_layout_count: int = 1000
    """How many training layout seeds there are."""
    episode_seed_start: int = 1_000_000
    """Reset seed of round r's first inner episode is this + r * episodes_per_round."""
    pose_box_low: Optional[tuple[float, ...]] = None
    """Lower corner of the box the bandit searches (table frame, the pose space's units: m, m, rad); None: the
    whole table-frame pose space. A sub-box must lie inside the pose space."""
    pose_box_high: Optional[tuple[float, ...]] = None
    """Upper corner of that box; given together with ``pose_box_low``."""
    bandit_h: float = 0.2
    """Initial covering-ball radius h in the normalised pose box."""
    fit_epochs: int = 150
    """Adam epochs per Q_w fit (from fresh weights each time, so a resumed run fits the same network)."""
    qnet_strides: tuple[int, int, int] = (2, 2, 1)
    """Q_w's convolution strides (``QNetConfig.strides``; ``1 1 1``: keypoints at the image's resolution)."""
    qnet_relative_pose: bool = False
    """Q_w = head(pose - anchor(image)) (``QNetConfig.relative_pose``); off: head(image features, pose)."""
    qmap: bool = True
    """Draw the Q-map figure (predicted R^f over x, y at theta = -15, 0, 15 degrees) when the run finishes."""
    run_dir: Optional[Path] = None
    """Run folder; default ``<leaderboards_dir>/outer/runs/<UTC time>_<task>_<inner>``. An unfinished run there
    with the same config resumes; a finished one raises."""
    leaderboards_dir: Path = field(default_factory=default_leaderboards_dir)
    """Where ``outer/results/*.json`` and ``outer/qmap_<task>.png`` go."""
    track: bool = False
    """Log the run to Weights & Biases (``pip install 'fixture-bench[track]'``): per round its R^f, pose, layout,
    feasibility and the inner loop's numbers, each Q_w fit's final losses, the config, card and commit, in a W&B run
    whose folder is ``<run_dir>/wandb`` (docs/watching_runs.md)."""
    wandb_project: str = DEFAULT_PROJECT
    """W&B project of ``--track``."""
    wandb_entity: Optional[str] = None
    """W&B entity (user or team) of ``--track``; default your W&B default entity."""
    wandb_mode: Literal["online", "offline", "disabled"] = DEFAULT_MODE
    """``offline`` (the default: ``wandb sync <run_dir>/wandb/offline-run-*`` uploads it later), ``online`` (needs
    ``wandb login``) or ``disabled``."""

    def __post_init__(self):
        def _int(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"--{name.replace('_', '-')} must be an int >= {lo}, got {v!r}")

        _int("rounds", 1)
        _int("episodes_per_round", 1)
        _int("inner_steps", 1)
        _int("refit_every", 1)
        _int("workers", 0)
        _int("seed", 0)
        _int("train_layout_start", 0)
        _int("train_layout_count", 1)
        _int("episode_seed_start", 0)
        _int("fit_epochs", 1)
        self.qnet_config()  # its own checks, before any round runs
        if self.ray_address is None and self.workers > MAX_LOCAL_WORKERS:
            raise ValueError(f"--workers={self.workers}: at most {MAX_LOCAL_WORKERS} local worker processes on this machine "
                             "(0 runs rounds in this process)")
        if self.ray_address is not None:
            check_ray_address(self.ray_address)
        if self.ray_address is not None and self.workers < 1:
            raise ValueError("--ray-address needs --workers >= 1 (the number of rounds in flight on the cluster)")
        v = self.probe_near_credit
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
            raise ValueError(f"--probe-near-credit must be a number in [0, 1), got {v!r}")
        if v and self.inner != "probe":
            raise ValueError(f"--probe-near-credit={v!r} applies to --inner probe, not {self.inner!r}")
        if (self.pose_box_low is None) != (self.pose_box_high is None):
            raise ValueError("--pose-box-low and --pose-box-high go together (or neither: the whole pose space)")
        if not (isinstance(self.bandit_h, (int, float)) and 0 < self.bandit_h <= 1):
            raise ValueError(f"--bandit-h must be in (0, 1], got {self.bandit_h!r}")
        if self.train_layout_start + self.train_layout_count > 2**32:
            raise ValueError("training layout seeds must stay below 2**32")
        if self.episode_seed_start + self.rounds * self.episodes_per_round > 2**32:
            raise ValueError("episode seeds must stay below 2**32")
        self.track_settings()  # W&B options without --track, or --track without wandb: refused here

    def track_settings(self):
        """The ``--track`` options checked (``tracking.check_track_args``): W&B's settings, or None without it."""
        from fixture_bench.learners.tracking import check_track_args

        return check_track_args(self.track, self.wandb_project, self.wandb_entity, self.wandb_mode)

    def qnet_config(self):
        from fixture_bench.outer.qnet import QNetConfig

        return QNetConfig(strides=tuple(self.qnet_strides), relative_pose=self.qnet_relative_pose)

    @property
    def inner_budget(self) -> int:
        """The inner loop's budget per round in its own unit: episodes for the probe, env steps for a learner."""
        return self.episodes_per_round if self.inner == "probe" else self.inner_steps

    def run_signature(self) -> dict:
        """The fields that define the run's results (a resumed run must match them)."""
        d = dataclasses.asdict(self)
        for k in ("workers", "ray_address", "qmap", "run_dir", "leaderboards_dir", "track", "wandb_project",
                  "wandb_entity", "wandb_mode"):
            d.pop(k)
        return json.loads(json.dumps(d))  # as saved: tuples become lists


# --------------------------------------------------------------------------------------------- #
# The bandit, guided by Q_w
# --------------------------------------------------------------------------------------------- #
class QGuidedSmoothedZooming(SmoothedZooming):
    """Smoothed Zooming whose ball means come from Q_w for the current context once a scorer is set
    (``set_scorer``); counts, radii, activation and the smoothing are SmoothedZooming's (see the module
    docstring). The scorer is not part of the state: the driver sets it each round from the saved Q_w."""

    name = "q_guided_smoothed_zooming"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._scorer = None

    def set_scorer(self, scorer) -> None:
        """``scorer(poses (k, d) in the box) -> (k,)`` predicted rewards in the reward range, or None for the
        plain bandit."""
        self._scorer = scorer

    def _index(self) -> np.ndarray:
        if self._scorer is None:
            return super()._index()
        n_eff = self._n.copy()
        for p in self._pending_u:  # as SmoothedZooming: pending asks count for the bonus, so a batch spreads
            n_eff += np.linalg.norm(self._centres - p, axis=1) <= self._radii + 1e-12
        lo, hi = self.reward_range
        q = np.asarray(self._scorer(self.low + self._centres * self._width), dtype=np.float64).reshape(-1)
        if q.shape != (len(self._centres),) or not np.all(np.isfinite(q)):
            raise ValueError(f"scorer must return {len(self._centres)} finite values, got shape {q.shape}")
        return (q - lo) / (hi - lo) + 2.0 * self._r(n_eff)


# --------------------------------------------------------------------------------------------- #
# Files
# --------------------------------------------------------------------------------------------- #
def _append_jsonl(path: Path, obj: dict) -> None:
    line = json.dumps(obj, default=json_default, allow_nan=False) + "\n"
    with open(path, "a", encoding="utf-8") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def read_rounds(path: Path) -> list[dict]:
    """The finished rounds in ``rounds.jsonl``. A last line cut off by a kill mid-write is removed from the
    file (its round reruns); a malformed line elsewhere raises."""
    if not path.exists():
        return []
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    out = []
    for i, ln in enumerate(lines):
        if not ln.strip():
            continue
        try:
            out.append(json.loads(ln))
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # no newline after it: the write was interrupted
                keep = raw[: len(raw) - len(ln)]
                with open(path, "r+b") as f:
                    f.truncate(len(keep))
                    f.flush()
                    os.fsync(f.fileno())
                print(f"outer: dropped a partly written last line of {path} (its round will rerun)", file=sys.stderr)
                break
            raise ValueError(f"{path}: line {i + 1} is not valid JSON") from None
    rounds = [r["round"] for r in out]
    if len(set(rounds)) != len(rounds):
        raise ValueError(f"{path}: duplicated rounds {sorted(r for r in set(rounds) if rounds.count(r) > 1)}")
    return out


def pooled_triples(runs: tuple[Path, ...]):
    """The (context, pose, R^f) triples of finished outer-loop runs pooled, for a Q_w fitted on them all
    (``studies/refit_qnet.py``): contexts ``(C, 60, 80)``, each round's context index, poses, R^f, the layout seeds
    of the contexts, and the pose box of the runs' Q-networks (which must be the same in every run; a layout seed
    rendered by two runs must have the same image in both)."""
    from fixture_bench.outer.qnet import QNet

    if not runs:
        raise ValueError("--runs needs at least one outer-loop run folder")
    box = None
    contexts: dict[int, np.ndarray] = {}
    idx, poses, rewards = [], [], []
    for run in runs:
        run = Path(run)
        if not (run / "rounds.jsonl").is_file() or not (run / "qnet.pt").is_file():
            raise ValueError(f"{run} is not a finished outer-loop run folder (rounds.jsonl and qnet.pt expected)")
        net = QNet.load(run / "qnet.pt")
        run_box = (net.pose_low.numpy(), net.pose_high.numpy())
        if box is None:
            box = run_box
        elif not (np.array_equal(box[0], run_box[0]) and np.array_equal(box[1], run_box[1])):
            raise ValueError(f"{run}'s pose box {run_box[0].tolist()} .. {run_box[1].tolist()} differs from the first "
                             f"run's {box[0].tolist()} .. {box[1].tolist()}: pool runs of one box only")
        for r in sorted(read_rounds(run / "rounds.jsonl"), key=lambda r: r["round"]):
            s = int(r["layout_seed"])
            with np.load(run / "contexts" / f"{s}.npz") as z:
                depth = z["depth_m"]
            if s in contexts and not np.array_equal(contexts[s], depth):
                raise ValueError(f"layout seed {s} has different context images in two runs (last seen in {run}): "
                                 "they are not the same task")
            contexts.setdefault(s, depth)
            idx.append(s)
            poses.append(r["pose"])
            rewards.append(r["reward"])
    seeds = sorted(contexts)
    pos = {s: i for i, s in enumerate(seeds)}
    return (np.stack([contexts[s] for s in seeds]), np.array([pos[s] for s in idx], dtype=np.int64),
            np.array(poses, dtype=np.float64), np.array(rewards, dtype=np.float64), seeds, box)


def _atomic_npz(path: Path, **arrays) -> None:
    # the same scene renders the same image: replacing it changes nothing
    atomic_write_with(path, lambda tmp: np.savez(tmp, **arrays), what="contexts file")


# --------------------------------------------------------------------------------------------- #
# Running rounds
# --------------------------------------------------------------------------------------------- #
def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)


_CARDS: dict[tuple[str, str], Any] = {}


def _card_from_text(name: str, text: str):
    """The card parsed from the TOML text the driver read once (a ``TaskCard`` holds read-only mappings, which
    do not pickle; and a card edited on disk during a run must not change the run's later rounds)."""
    key = (name, text)
    if key not in _CARDS:
        import tomllib

        from fixture_bench.cards import parse_card

        _CARDS[key] = parse_card(tomllib.loads(text), name, f"<{name}.toml as the driver read it>")
    return _CARDS[key]


def run_round(card_name: str, card_text: str, inner_name: str, layout_seed: int, pose: list[float], budget: int,
              seed: int, probe_near_credit: float = 0.0) -> dict:
    """One inner-loop run (in a worker process, a Ray task or here): the inner loop's result as a dict."""
    from fixture_bench.learners.tracking import paused
    from fixture_bench.outer.inner import make_inner

    t0 = time.perf_counter()
    inner = make_inner(inner_name, probe_near_credit)
    with paused():  # a learner's round trains in a temporary run folder: not the outer run's W&B run (--track)
        res = inner(_card_from_text(card_name, card_text), layout_seed, np.asarray(pose), budget, seed)
    return {"performance": float(res.performance), "episodes": res.episodes, "details": res.details,
            "wall_s": time.perf_counter() - t0}


class _LocalPool:
    def __init__(self, workers: int):
        import multiprocessing as mp

        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)

    def submit(self, *args):
        return self.ex.submit(run_round, *args)

    def wait_any(self, handles):
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return [(h, h.result()) for h in done]

    def close(self):
        self.ex.shutdown(wait=True, cancel_futures=True)


RAY_EXTRA = "pip install 'fixture-bench[distributed]'"
"""How to get Ray (pyproject's ``distributed`` extra), quoted by every error that needs it."""


def check_ray_address(address) -> None:
    """A ``--ray-address`` value before any work starts: a non-empty string, and Ray importable here."""
    import importlib.util

    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"--ray-address must be a non-empty address (host:port, ray://host:port or auto), got {address!r}")
    if importlib.util.find_spec("ray") is None:
        raise ValueError(f"--ray-address={address!r} needs the 'ray' package, which is not installed in this environment "
                         f"({RAY_EXTRA}, here and on the cluster's nodes)")


def connect_ray(address: str):
    """The ``ray`` module, connected to the existing cluster at ``address``; a clear error when none answers there."""
    check_ray_address(address)
    import ray

    try:
        # the default would start a throwaway local cluster when none is found; we only join an existing one
        ray.init(address=address, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ValueError(f"--ray-address={address!r}: no Ray cluster could be joined there ({e}); start one with "
                           "`ray start --head` (docs/ray.md)") from None
    return ray


class _RayPool:
    """Rounds as Ray tasks on an existing cluster, one CPU each (tests/test_ray.py runs it on a local head)."""

    def __init__(self, address: str):
        self.ray = connect_ray(address)
        self.remote = self.ray.remote(num_cpus=1)(run_round)

    def submit(self, *args):
        return self.remote.remote(*args)

    def wait_any(self, handles):
        done, _ = self.ray.wait(list(handles), num_returns=1)
        return [(h, self.ray.get(h)) for h in done]

    def close(self):
        self.ray.shutdown()


class OuterRun:
    """A run folder and the state of its loop (see the module docstring)."""

    def __init__(self, cfg: OuterConfig, run_dir: Path, command: str):
        from fixture_bench.cards import resolve_task
        from fixture_bench.outer.inner import INNER_LOOPS, task_env

        self.cfg, self.dir, self.command = cfg, run_dir, command
        self.card = resolve_task(cfg.task)
        self.card_text = Path(self.card.source).read_text(encoding="utf-8")
        if cfg.inner not in INNER_LOOPS:
            raise ValueError(f"unknown inner loop {cfg.inner!r}; allowed: {', '.join(INNER_LOOPS)}")
        self._check_disjoint()
        self._check_existing_run()  # before the env is built: a wrong resume fails at once
        self.env = task_env(self.card)  # contexts and feasibility checks are made here, in the driver's process
        # float64 bounds from the spec (the gym Box is float32: its pi/2 lies above the space's bound)
        space = self.env.unwrapped.fixture_spec.pose_space("table")
        self.low, self.high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        self.pose_names = tuple(space.names)
        if cfg.pose_box_low is not None:
            lo, hi = np.asarray(cfg.pose_box_low, np.float64), np.asarray(cfg.pose_box_high, np.float64)
            if lo.shape != self.low.shape or hi.shape != self.low.shape:
                raise ValueError(f"--pose-box-low/--pose-box-high need {self.low.size} values ({', '.join(self.pose_names)}), "
                                 f"got {cfg.pose_box_low!r} and {cfg.pose_box_high!r}")
            if np.any(lo < self.low) or np.any(hi > self.high) or np.any(lo >= hi):
                raise ValueError(f"pose box [{lo.tolist()}, {hi.tolist()}] must satisfy low < high inside the table-frame "
                                 f"pose space [{self.low.tolist()}, {self.high.tolist()}] ({', '.join(self.pose_names)})")
            self.low, self.high = lo, hi
        self.rounds_path = run_dir / "rounds.jsonl"
        self.state_path = run_dir / "state.json"
        self.qnet_path = run_dir / "qnet.pt"
        (run_dir / "contexts").mkdir(parents=True, exist_ok=True)
        self.qnet = None
        self.contexts: dict[int, np.ndarray] = {}
        self._reward_sum: Optional[float] = None  # --track's running mean R^f
        self._load_or_start()

    def _check_disjoint(self) -> None:
        c = self.cfg
        lay = range(c.train_layout_start, c.train_layout_start + c.train_layout_count)
        eps = range(c.episode_seed_start, c.episode_seed_start + c.rounds * c.episodes_per_round)
        # the validation scenes judge placement variants, so the outer loop must not train on them either
        for kind, held in (("evaluation", self.card.evaluation_seeds), ("validation", self.card.validation_seeds)):
            for what, r in (("training layout seeds", lay), ("inner-loop episode seeds", eps)):
                if r.start < max(held) + 1 and min(held) < r.stop:
                    raise ValueError(f"{what} [{r.start}, {r.stop}) overlap the card's {kind} seeds "
                                     f"[{min(held)}, {max(held)}]: training must not see {kind} scenes")

    # -- state -------------------------------------------------------------------------------- #
    def _new_bandit(self) -> QGuidedSmoothedZooming:
        return QGuidedSmoothedZooming(self.low, self.high, self.cfg.rounds, self.cfg.seed, h=self.cfg.bandit_h)

    def _check_existing_run(self) -> None:
        if (self.dir / "result.json").exists():
            raise FileExistsError(f"run {self.dir} is finished (result.json exists); choose a new --run-dir")
        state_path = self.dir / "state.json"
        if state_path.exists():
            st = json.loads(state_path.read_text())
            if st.get("format") != STATE_FORMAT:
                raise ValueError(f"{state_path}: not an outer-loop state (format {st.get('format')!r})")
            mine, theirs = self.cfg.run_signature(), dict(st["config"])
            # a run saved before a field existed ran with that field's default
            defaults = OuterConfig(task=self.cfg.task).run_signature()
            theirs.update({k: defaults[k] for k in mine if k not in theirs})
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            if diff:
                raise ValueError(f"run {self.dir} was started with a different config; resume it with the same values: "
                                 + "; ".join(f"{k}: saved {theirs.get(k)!r}, given {mine.get(k)!r}" for k in diff))

    def _load_or_start(self) -> None:
        self.bandit = self._new_bandit()
        if not self.state_path.exists():
            if self.rounds_path.exists():
                raise ValueError(f"{self.rounds_path} exists without {self.state_path.name}: not a run this driver can resume")
            self.in_flight: dict[int, dict] = {}
            self.next_round = 0
            self.sessions = []
            self.qnet_fitted_at = 0
            self.resumed = False
            self._save_state()
            return
        st = json.loads(self.state_path.read_text())
        self.bandit.load_state_dict(st["bandit"])
        self.in_flight = {int(k): v for k, v in st["in_flight"].items()}
        self.next_round = st["next_round"]
        self.sessions = st["sessions"]
        self.qnet_fitted_at = st["qnet_fitted_at"]
        self.resumed = True
        done = {r["round"]: r for r in read_rounds(self.rounds_path)}
        # A round appended but killed before the state was saved: tell the bandit now, do not rerun it.
        for r in sorted(set(done) & set(self.in_flight)):
            self.bandit.update(np.asarray(done[r]["pose"]), float(done[r]["reward"]))
            del self.in_flight[r]
        told = self.bandit.n_told
        if told != len(done):
            raise ValueError(f"run {self.dir}: the bandit was told {told} rewards but {self.rounds_path.name} holds "
                             f"{len(done)} rounds")
        if self.qnet_fitted_at and self.qnet_path.exists():
            from fixture_bench.outer.qnet import QNet

            self.qnet = QNet.load(self.qnet_path)
        print(f"outer: resuming {self.dir} at {told} finished rounds, {len(self.in_flight)} to rerun", file=sys.stderr)
        self._save_state()

    def _save_state(self) -> None:
        if getattr(self, "_t0", None) is not None:  # this session's wall time so far: a killed session keeps its share
            self.sessions[-1]["wall_time_s"] = time.time() - self._t0
        atomic_write_json(self.state_path, {
            "format": STATE_FORMAT, "config": self.cfg.run_signature(), "bandit": self.bandit.state_dict(),
            "in_flight": {str(k): v for k, v in self.in_flight.items()}, "next_round": self.next_round,
            "sessions": self.sessions, "qnet_fitted_at": self.qnet_fitted_at}, overwrite=True)

    # -- contexts ----------------------------------------------------------------------------- #
    def layout_of(self, r: int) -> int:
        rng = np.random.default_rng([self.cfg.seed, r])
        return self.cfg.train_layout_start + int(rng.integers(self.cfg.train_layout_count))

    def episode_seed_of(self, r: int) -> int:
        return self.cfg.episode_seed_start + r * self.cfg.episodes_per_round

    def context(self, layout_seed: int, episode_seed: int) -> np.ndarray:
        """Reset this process's env to the scene (no fixture) and return its depth image, saved once per scene."""
        from fixture_bench.outer.inner import reset_scene

        reset_scene(self.env, layout_seed, episode_seed)
        if layout_seed not in self.contexts:
            base = self.env.unwrapped
            depth = base.fixture_context()[0].cpu().numpy().astype(np.float32)
            path = self.dir / "contexts" / f"{layout_seed}.npz"
            _atomic_npz(path, depth_m=depth, layout_seed=np.int64(layout_seed),
                        reference_pos_true=base.reference_pos_true()[0].cpu().numpy(),
                        optimal_pose_table=base.optimal_fixture_pose[0].cpu().numpy())
            self.contexts[layout_seed] = depth
        return self.contexts[layout_seed]

    # -- one round ---------------------------------------------------------------------------- #
    def ask(self, r: int) -> dict:
        """Choose round ``r``'s context and pose; returns the round's plan (also kept in ``in_flight``)."""
        from fixture_bench.outer.inner import pose_feasible

        lay, eps = self.layout_of(r), self.episode_seed_of(r)
        depth = self.context(lay, eps)
        if self.qnet is not None:
            import torch

            with torch.no_grad():
                feats = self.qnet.encode(self.qnet.check_contexts(depth))

                def scorer(poses):
                    p = self.qnet.check_poses(poses)
                    return self.qnet.q_from_features(feats.expand(len(p), -1), p).double().numpy()

            self.bandit.set_scorer(lambda poses: _no_grad(scorer, poses))
            how = "q_w+bonus"
        else:
            self.bandit.set_scorer(None)
            how = "bandit_mean+bonus"
        pose = self.bandit.select()
        self.bandit.set_scorer(None)
        # the scene is still this round's (context() just reset it), so feasibility is judged in it
        plan = {"round": r, "layout_seed": lay, "episode_seed": eps, "pose": pose.tolist(), "selected_by": how,
                "feasible": pose_feasible(self.env, pose)}
        self.in_flight[r] = plan
        self.next_round = max(self.next_round, r + 1)
        return plan

    def finish(self, plan: dict, result: Optional[dict]) -> dict:
        """Record a round: append its line, tell the bandit, save the state, refit Q_w when due."""
        rec = dict(plan)
        if result is None:  # infeasible: R^f = 0 without a run
            rec.update({"ran": False, "reward": 0.0, "episodes": 0, "details": {}, "wall_s": 0.0})
        else:
            rec.update({"ran": True, "reward": result["performance"], "episodes": result["episodes"],
                        "details": result["details"], "wall_s": result["wall_s"]})
        rec["inner"] = self.cfg.inner
        rec["budget"] = self.cfg.inner_budget
        rec["context_file"] = f"contexts/{plan['layout_seed']}.npz"
        rec["finished_utc"] = utc_timestamp()
        _append_jsonl(self.rounds_path, rec)
        self.bandit.update(np.asarray(plan["pose"]), float(rec["reward"]))
        del self.in_flight[plan["round"]]
        self._save_state()
        told = self.bandit.n_told
        self._track_round(rec, told)
        if told % self.cfg.refit_every == 0 or told == self.cfg.rounds:
            self.refit()
        print(f"outer: round {plan['round']:3d} layout {plan['layout_seed']:4d} pose {np.round(plan['pose'], 3).tolist()} "
              f"{'infeasible' if not plan['feasible'] else 'R^f'} {rec['reward']:.2f} ({told}/{self.cfg.rounds})",
              file=sys.stderr)
        return rec

    def triples(self):
        recs = sorted(read_rounds(self.rounds_path), key=lambda r: r["round"])
        seeds = sorted({r["layout_seed"] for r in recs})
        ctx = np.stack([self._load_context(s) for s in seeds])
        idx = np.array([seeds.index(r["layout_seed"]) for r in recs], dtype=np.int64)
        poses = np.array([r["pose"] for r in recs], dtype=np.float64)
        rew = np.array([r["reward"] for r in recs], dtype=np.float64)
        return ctx, idx, poses, rew, seeds

    def _load_context(self, s: int) -> np.ndarray:
        if s not in self.contexts:
            with np.load(self.dir / "contexts" / f"{s}.npz") as z:
                self.contexts[s] = z["depth_m"]
        return self.contexts[s]

    def refit(self) -> None:
        """Fit a fresh Q_w on every triple so far (fresh weights: a resumed run refits the same network)."""
        from fixture_bench.outer.qnet import FitConfig, QNet

        ctx, idx, poses, rew, _ = self.triples()
        net = QNet(self.low, self.high, self.cfg.qnet_config(), seed=self.cfg.seed)
        hist = net.fit(ctx, idx, poses, rew, FitConfig(epochs=self.cfg.fit_epochs, seed=self.cfg.seed))
        net.save(self.qnet_path, overwrite=True)  # a checkpoint of the loop, derived from the triples
        self.qnet = net
        self.qnet_fitted_at = len(rew)
        self._save_state()
        print(f"outer: Q_w refitted on {len(rew)} triples ({len(ctx)} contexts), final cross-entropy {hist[-1]['bce']:.4f}, mse {hist[-1]['mse']:.4f}",
              file=sys.stderr)
        from fixture_bench.learners.tracking import active

        if active() is not None:  # --track: the fit's final losses, at the number of rounds it was fitted on
            active().log({"qnet/bce": hist[-1]["bce"], "qnet/mse": hist[-1]["mse"], "qnet/triples": len(rew),
                          "qnet/contexts": len(ctx), "qnet/epochs": len(hist)}, len(rew), axis="rounds_told")

    def _track_round(self, rec: dict, told: int) -> None:
        """``--track``: a finished round's numbers from its ``rounds.jsonl`` line, at its round index: R^f, the pose
        (one key per coordinate), layout and episode seeds, feasibility, whether Q_w chose it, the inner loop's
        numeric details, its wall time, the pose's (x, y) distance to the scene's optimal pose (``summarise``'s) and
        the rounds told so far with their mean R^f."""
        from fixture_bench.learners.tracking import active

        if active() is None:
            return
        row = {"outer/reward": rec["reward"], "outer/layout_seed": rec["layout_seed"],
               "outer/episode_seed": rec["episode_seed"], "outer/feasible": float(rec["feasible"]),
               "outer/ran": float(rec["ran"]), "outer/selected_by_qnet": float(rec["selected_by"] == "q_w+bonus"),
               "outer/episodes": rec["episodes"], "outer/wall_s": rec["wall_s"],
               "outer/xy_distance_to_optimal_m": xy_distance_to_optimal(self.dir, rec), "outer/rounds_told": told,
               "outer/mean_reward_so_far": self._mean_reward_so_far(rec)}
        row.update({f"outer/pose/{n}": float(v) for n, v in zip(self.pose_names, rec["pose"])})
        row.update({f"outer/inner/{k}": v for k, v in rec["details"].items() if isinstance(v, (int, float))})
        active().log(row, rec["round"], axis="round")

    def _mean_reward_so_far(self, rec: dict) -> float:
        """The mean R^f of the rounds told so far, ``rec`` the last (``summarise``'s ``mean_reward``, as the run goes);
        the file is read once, at the first round this session tracks (a resumed run's earlier rounds)."""
        if self._reward_sum is None:
            self._reward_sum = sum(float(r["reward"]) for r in read_rounds(self.rounds_path))
        else:
            self._reward_sum += float(rec["reward"])
        return self._reward_sum / max(1, self.bandit.n_told)

    # -- the loop ----------------------------------------------------------------------------- #
    def run(self) -> None:
        cfg = self.cfg
        self._t0 = time.time()
        self.sessions.append({"started_utc": utc_timestamp(), "wall_time_s": 0.0, "command": self.command})
        pool = None
        if cfg.ray_address is not None:
            pool = _RayPool(cfg.ray_address)
        elif cfg.workers > 0:
            pool = _LocalPool(cfg.workers)
        capacity = max(cfg.workers, 1)
        handles: dict[Any, dict] = {}

        def dispatch(plan):
            if not plan["feasible"]:
                self.finish(plan, None)
            elif pool is None:
                self.finish(plan, run_round(self.card.name, self.card_text, cfg.inner, plan["layout_seed"], plan["pose"],
                                            cfg.inner_budget, plan["episode_seed"], cfg.probe_near_credit))
            else:
                h = pool.submit(self.card.name, self.card_text, cfg.inner, plan["layout_seed"], plan["pose"], cfg.inner_budget,
                                plan["episode_seed"], cfg.probe_near_credit)
                handles[h] = plan

        bar = progress(cfg.rounds, f"outer {self.card.name} {cfg.inner}", "rounds", initial=self.bandit.n_told)
        try:
            for r in sorted(self.in_flight):  # rounds lost with a killed run: the same context and pose again
                dispatch(self.in_flight[r])
            while self.bandit.n_told < cfg.rounds:
                while len(handles) < capacity and self.next_round < cfg.rounds:
                    plan = self.ask(self.next_round)
                    self._save_state()
                    dispatch(plan)
                if handles:
                    for h, res in pool.wait_any(list(handles)):
                        self.finish(handles.pop(h), res)
                bar.update(self.bandit.n_told - bar.n)  # rounds told this pass, in process or from the pool
            bar.update(self.bandit.n_told - bar.n)  # reruns of a resumed run that were its last rounds
            bar.close()
        finally:
            if pool is not None:
                pool.close()
            self._save_state()
            self._t0 = None


def _no_grad(fn, *args):
    import torch

    with torch.no_grad():
        return fn(*args)


# --------------------------------------------------------------------------------------------- #
# Results and the Q-map
# --------------------------------------------------------------------------------------------- #
QMAP_THETAS_DEG = (-15.0, 0.0, 15.0)
"""The paper's Q-map slices of a yaw-valued third pose coordinate (its Fig. 5)."""
QMAP_OFFSETS_M = (-0.01, 0.0, 0.01)
"""Slices of a length-valued third coordinate (the wrench support's height): the optimal value and the paper's
1 cm either side."""


def qmap_slices(names: tuple[str, ...], optimal_third: float) -> list[tuple[float, str, float]]:
    """(value, panel title, tolerance of the tried poses drawn on it) of each Q-map panel for a pose space whose
    coordinates are ``names`` (x, y, then theta or z)."""
    if len(names) != 3:
        raise ValueError(f"the Q-map draws 3-D pose spaces (x, y, one more); got coordinates {names}")
    if names[2] == "theta":
        return [(math.radians(t), f"θ = {t:g}°", math.radians(10.0)) for t in QMAP_THETAS_DEG]
    return [(optimal_third + d, f"{names[2]} = {optimal_third + d:+.3f} m (optimal {d * 100:+.0f} cm)", 0.005)
            for d in QMAP_OFFSETS_M]


def qmap_figure(run_dir: Path, out_png: Path, names: tuple[str, ...] = ("x", "y", "theta"),
                layout_seed: Optional[int] = None, grid: int = 61, qnet: Optional[Path] = None) -> dict:
    """The paper's Q-map: Q_w's predicted R^f over the table-frame (x, y) plane at three values of the pose's third
    coordinate (``qmap_slices``), for one context of the run (the most used one by default), with the task's
    reference (hole, bolt, slot) and the optimal pose marked. ``qnet``: the network to draw (default the run's own
    ``qnet.pt``), e.g. a refit one (``studies/refit_qnet.py``) that the leaderboard's learned rows use, over this run's
    rounds and contexts. Returns what it drew."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from fixture_bench.outer.qnet import QNet

    qnet = Path(qnet) if qnet is not None else run_dir / "qnet.pt"
    if not qnet.is_file():
        raise ValueError(f"qmap_figure: no Q-network file {qnet}")
    net = QNet.load(qnet)
    recs = read_rounds(run_dir / "rounds.jsonl")
    if layout_seed is None:
        seeds = [r["layout_seed"] for r in recs]
        layout_seed = max(set(seeds), key=lambda s: (seeds.count(s), -s))
    with np.load(run_dir / "contexts" / f"{layout_seed}.npz") as z:
        depth, opt, ref = z["depth_m"], z["optimal_pose_table"], z["reference_pos_true"]
    lo, hi = net.pose_low.numpy(), net.pose_high.numpy()
    xs, ys = np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    slices = qmap_slices(tuple(names), float(opt[2]))
    fig, axes = plt.subplots(1, len(slices), figsize=(4.2 * len(slices), 4.0), constrained_layout=True)
    maps = {}
    with torch.no_grad():
        feats = net.encode(net.check_contexts(depth))
        for ax, (value, title, tol) in zip(np.atleast_1d(axes), slices):
            P = np.stack([X.ravel(), Y.ravel(), np.full(X.size, value)], axis=1)
            q = net.q_from_features(feats.expand(len(P), -1), net.check_poses(P)).numpy().reshape(X.shape)
            maps[title] = q
            im = ax.imshow(q, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), cmap="Greys", vmin=0, vmax=1)
            ax.plot(ref[0], ref[1], "o", mfc="none", mec="tab:blue", ms=8, label="reference (true)")
            ax.plot(opt[0], opt[1], "x", color="tab:red", ms=8, label=f"optimal pose ({names[2]} {opt[2]:+.3f})")
            # the poses tried on this scene whose third coordinate lies near the panel's
            here = [r for r in recs if r["layout_seed"] == layout_seed and abs(r["pose"][2] - value) <= tol]
            if here:
                pp = np.array([r["pose"] for r in here])
                ax.scatter(pp[:, 0], pp[:, 1], c=[r["reward"] for r in here], cmap="cool", vmin=0, vmax=1, s=14,
                           edgecolors="k", linewidths=0.3, label="tried on this scene, near this slice (colour: R^f)")
            ax.set_title(title)
            ax.set_xlabel("x, table frame (m)")
            ax.set_ylabel("y, table frame (m)")
        fig.colorbar(im, ax=axes, shrink=0.8, label="predicted R^f (darker = higher)")
        np.atleast_1d(axes)[0].legend(loc="lower left", fontsize=7)
    fitted = f"{run_dir.name}" if qnet == run_dir / "qnet.pt" else f"{qnet.parent.name}, drawn over {run_dir.name}"
    fig.suptitle(f"Q_w for layout {layout_seed}, {len(recs)} rounds ({fitted})")
    try:  # a figure is derived from the run's files: the newest run's replaces it
        atomic_write_with(out_png, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), what="Q-map figure")
    finally:
        plt.close(fig)
    best = {t: (float(q.max()), float(xs[np.unravel_index(q.argmax(), q.shape)[1]]),
                float(ys[np.unravel_index(q.argmax(), q.shape)[0]])) for t, q in maps.items()}
    return {"layout_seed": int(layout_seed), "qnet": str(qnet), "reference_xy_table": ref[:2].tolist(), "optimal_pose_table": opt.tolist(),
            "argmax_per_slice": {k: {"q": v[0], "x": v[1], "y": v[2]} for k, v in best.items()}}


def xy_distance_to_optimal(run_dir: Path, rec: dict) -> float:
    """A round's chosen pose's (x, y) distance to its scene's optimal pose (table frame), from its context file."""
    with np.load(Path(run_dir) / rec["context_file"]) as z:
        return float(np.linalg.norm(np.asarray(rec["pose"][:2]) - z["optimal_pose_table"][:2]))


def summarise(run: OuterRun) -> dict:
    recs = sorted(read_rounds(run.rounds_path), key=lambda r: r["round"])
    rew = np.array([r["reward"] for r in recs])
    half = len(rew) // 2
    opt_err = [xy_distance_to_optimal(run.dir, r) for r in recs]
    return {"rounds": len(recs), "infeasible_rounds": sum(not r["feasible"] for r in recs),
            "mean_reward": float(rew.mean()), "mean_reward_first_half": float(rew[:half].mean()) if half else None,
            "mean_reward_second_half": float(rew[half:].mean()),
            "rounds_with_reward_gt_0": int((rew > 0).sum()),
            "median_xy_distance_to_optimal_m": float(np.median(opt_err)),
            "contexts": len({r["layout_seed"] for r in recs}),
            "inner_wall_s_total": float(sum(r["wall_s"] for r in recs))}


OUTER_AXES = {"round": ("outer/*",), "rounds_told": ("qnet/*",)}
"""``--track``'s x-axes of an outer run: a round's numbers at its round index; a Q_w fit's at the rounds it was fitted on."""


def main(cfg: OuterConfig) -> dict:
    import torch

    from fixture_bench.learners.tracking import harness_config, tracking
    from fixture_bench.tasks.base import default_control_mode_record

    torch.set_num_threads(1)
    command = " ".join(shlex.quote(a) for a in sys.argv)
    # --task is part of the default folder's name: a path given there must not lead it out of outer/runs
    run_dir = cfg.run_dir or path_inside(cfg.leaderboards_dir / "outer" / "runs", f"{utc_timestamp()}_{cfg.task}_{cfg.inner}",
                                         what="--task in the run folder's name (pass --run-dir)")
    from fixture_bench.cards import resolve_task

    resolve_task(cfg.task)  # an unknown task is refused before any folder is made
    check_out_dir(cfg.leaderboards_dir, "--leaderboards-dir")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    machine = describe_machine()
    track = cfg.track_settings()
    run = OuterRun(cfg, run_dir, command)
    with tracking(None if track is None else dataclasses.replace(track, config=harness_config(cfg, run.card))) as tracker:
        if tracker is not None:  # before the first round: a W&B run that fails to open stops the run here
            tracker.attach(run_dir, axes=OUTER_AXES)
        run.run()
        summary = summarise(run)
        qmap = None
        if cfg.qmap:
            png = Path(cfg.leaderboards_dir) / "outer" / f"qmap_{run.card.name}.png"
            qmap = qmap_figure(run_dir, png, names=tuple(run.card.fixture_pose_space.names))
            qmap["png"] = str(png)
        result = {
            "schema": SCHEMA, "kind": "outer", "date_utc": utc_timestamp(),
            "wall_time_s": float(sum(s["wall_time_s"] for s in run.sessions)), "sessions": run.sessions,
            "command": command, "config": {**dataclasses.asdict(cfg), "run_dir": str(run_dir)},
            "machine": machine, "run_dir": str(run_dir), "pose_box_table": {"low": run.low.tolist(), "high": run.high.tolist()},
            "bandit": run.bandit.config(), "summary": summary, "qmap": qmap,
            **default_control_mode_record(run.card.env_id),
        }
        atomic_write_json(run_dir / "result.json", result)  # the run's "finished" mark: never replaced
        path = write_result(Path(cfg.leaderboards_dir) / "outer" / "results", host_kind(machine), result)
        if tracker is not None:
            tracker.set_summary({f"summary/{k}": v for k, v in summary.items()})
    print(f"wrote {path}\n{json.dumps(summary, indent=1)}")
    return result


if __name__ == "__main__":
    import tyro

    main(tyro.cli(OuterConfig))
