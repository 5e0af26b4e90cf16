"""The optimal fixture pose plus an offset, placed per reset: the controlled counterpart of the learned placement
(``fixture_bench.outer.placement``) that separates the placement's error from its per-episode variation.

- :class:`PerturbationConfig`: ``fixed`` (one offset in every episode) or ``sampled`` (each episode an offset drawn
  from a placement-errors file's per-episode rows, the (x, y, theta) triple of one row jointly, chosen by the
  episode's seed).
- :class:`PerturbedPlacementEnv`: a gymnasium wrapper of one CPU env made with ``fixture="none"`` and
  ``fixture_frame="table"`` (condition ``learned``'s env, ``harness.evaluate.condition_env_kwargs``). Every reset
  resets the scene without a fixture, reads the scene's optimal pose (``optimal_fixture_pose``), adds the
  episode's offset and resets the same seed again with the fixture there (``fixture="custom"``), as
  ``LearnedPlacementEnv`` does with Q_w's pose. A pose outside the pose space or one that does not fit the scene
  (``fixture_pose_feasible``) runs without a fixture, and the info says so. Info entries every step (each a float):
  ``placement_feasible``, ``perturbation_row`` (the errors file's row, -1 for ``fixed``) and
  ``perturbation_offset_<name>`` per pose axis (task units: metres, radians).
- :class:`PerturbedPlacementWrapper`: the picklable ``env_wrapper`` of the harness and the learners, with the
  ``identity()`` a run folder pins (``env_wrapper.json``).

The errors file is ``studies/learned_placement_errors.py``'s ``--json-out``: rows ``{"seed", "chosen_minus_optimal":
{name: value}}`` in the table frame, in the units its last row names (``mm``, ``deg``), read with
``fixture_bench.io.read_json`` from inside a chosen folder.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import gymnasium as gym
import numpy as np

from fixture_bench.io import leaderboards_dir, path_inside, read_json

KINDS = ("fixed", "sampled")
UNIT_SCALE = {"m": 1.0, "mm": 1e-3, "rad": 1.0, "deg": math.pi / 180.0}
"""Errors-file units the wrapper reads, as factors to the task's units (metres, radians)."""


def experiments_dir() -> Path:
    """``leaderboards/experiments`` under the output root: where the placement-errors files are."""
    return leaderboards_dir() / "experiments"


def info_keys(pose_names: tuple[str, ...]) -> tuple[str, ...]:
    """The per-step info entries :class:`PerturbedPlacementEnv` adds for a task with these pose axes."""
    return ("placement_feasible", "perturbation_row", *(f"perturbation_offset_{n}" for n in pose_names))


def read_error_rows(folder: Path, name: str) -> tuple[tuple[str, ...], np.ndarray]:
    """The errors file ``folder/name``'s pose names and its per-episode offsets ``(rows, d)`` in task units."""
    try:
        path = path_inside(folder, name, what="errors_name")
    except TypeError as e:  # safe_name's for a non-string; a bad value is a ValueError here
        raise ValueError(str(e)) from None
    if not path.is_file():
        raise ValueError(f"errors_name={name!r}: {path} is not a file (a studies/learned_placement_errors.py "
                         f"--json-out file inside {folder})")
    data = read_json(path)
    rows = data.get("rows") if isinstance(data, dict) else None
    if not isinstance(rows, list):
        raise ValueError(f"{path}: no 'rows' list; not a placement-errors file")
    units = next((r["units"] for r in rows if isinstance(r, dict) and isinstance(r.get("units"), dict)), None)
    episodes = [r["chosen_minus_optimal"] for r in rows if isinstance(r, dict) and "chosen_minus_optimal" in r]
    if units is None or not episodes:
        raise ValueError(f"{path}: needs per-episode rows with 'chosen_minus_optimal' and a row with 'units'")
    names = tuple(units)
    bad = sorted({u for u in units.values() if u not in UNIT_SCALE})
    if bad:
        raise ValueError(f"{path}: units {bad} are not known; allowed: {', '.join(UNIT_SCALE)}")
    scale = np.array([UNIT_SCALE[units[n]] for n in names])
    out = []
    for i, e in enumerate(episodes):
        if not isinstance(e, dict) or set(e) != set(names):
            raise ValueError(f"{path}: episode row {i} has axes {sorted(e) if isinstance(e, dict) else e!r}, "
                             f"not the units row's {list(names)}")
        v = np.array([e[n] for n in names], dtype=np.float64)
        if not np.isfinite(v).all():
            raise ValueError(f"{path}: episode row {i} is not finite: {e!r}")
        out.append(v * scale)
    return names, np.stack(out)


@dataclass(frozen=True)
class PerturbationConfig:
    """Where the fixture goes: the episode's optimal pose plus an offset (table frame, the errors file's)."""

    kind: Literal["fixed", "sampled"]
    """``fixed``: ``offset`` in every episode; ``sampled``: each episode one row of the errors file."""
    offset: tuple[float, ...] = ()
    """``fixed`` only: the offset per pose axis in ``fixture_pose_names`` order, in the task's units (metres for
    x and y, radians for theta)."""
    errors_name: Optional[str] = None
    """``sampled`` only: the errors file's name inside ``errors_dir``."""
    errors_dir: Path = field(default_factory=experiments_dir)
    """``sampled`` only: the folder the errors file is in (a name never leads out of it)."""
    sample_seed: int = 0
    """``sampled`` only: mixed with each episode's seed to choose its row (same seeds, same rows)."""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind={self.kind!r} is not allowed; allowed: {', '.join(KINDS)}")
        if isinstance(self.sample_seed, bool) or not isinstance(self.sample_seed, int) or self.sample_seed < 0:
            raise ValueError(f"sample_seed must be an int >= 0, got {self.sample_seed!r}")
        if self.kind == "fixed":
            if self.errors_name is not None:
                raise ValueError(f"errors_name={self.errors_name!r} is for kind 'sampled'; 'fixed' takes offset")
            vals = tuple(self.offset) if isinstance(self.offset, (tuple, list)) else None
            if not vals or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                   for v in vals):
                raise ValueError(f"offset={self.offset!r} must be a non-empty tuple of finite numbers (metres, "
                                 "radians) for kind 'fixed'")
            object.__setattr__(self, "offset", tuple(float(v) for v in vals))
        else:
            if self.offset:
                raise ValueError(f"offset={self.offset!r} is for kind 'fixed'; 'sampled' draws from errors_name")
            if self.errors_name is None:
                raise ValueError("kind 'sampled' needs errors_name (a placement-errors file inside errors_dir)")
            read_error_rows(self.errors_dir, self.errors_name)  # a bad file is refused before any env starts

    def rows(self) -> tuple[tuple[str, ...], np.ndarray]:
        """``sampled``: the file's pose names and offsets ``(rows, d)`` (task units)."""
        return read_error_rows(self.errors_dir, self.errors_name)

    def errors_sha256(self) -> str:
        return hashlib.sha256(path_inside(self.errors_dir, self.errors_name).read_bytes()).hexdigest()

    def describe(self) -> dict:
        """What a result file and a run folder record: the offset or the file's content hash and rows."""
        if self.kind == "fixed":
            return {"kind": "fixed", "offset": list(self.offset), "units": "task (m, rad)"}
        names, rows = self.rows()
        from fixture_bench.io import shown_path

        return {"kind": "sampled", "errors_file": str(shown_path(path_inside(self.errors_dir, self.errors_name))),
                "errors_sha256": self.errors_sha256(), "sample_seed": self.sample_seed, "pose_names": list(names),
                "rows": rows.tolist(), "units": "task (m, rad)"}


def episode_row(sample_seed: int, episode_seed: int, n_rows: int) -> int:
    """The errors file's row of the episode with this seed: a generator seeded by both, so training and evaluation
    episodes are reproducible and no two streams share a draw."""
    return int(np.random.default_rng([int(sample_seed), int(episode_seed)]).integers(n_rows))


class PerturbedPlacementEnv(gym.Wrapper):
    """One CPU env whose fixture stands at every reset at the episode's optimal pose plus its offset (module
    docstring). Made with ``fixture="none"`` and ``fixture_frame="table"``."""

    def __init__(self, env: gym.Env, cfg: PerturbationConfig):
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "num_envs", 1) != 1 or getattr(base, "gpu_sim_enabled", False):
            raise ValueError("PerturbedPlacementEnv wraps one CPU env (num_envs=1, physx_cpu)")
        if base.fixture_frame != "table":
            raise ValueError(f"PerturbedPlacementEnv needs fixture_frame='table' (the errors file's frame), got "
                             f"{base.fixture_frame!r}")
        self.cfg = cfg
        self.names = tuple(base.fixture_pose_names)
        if cfg.kind == "fixed":
            self._rows = np.asarray(cfg.offset, dtype=np.float64)[None]
        else:
            file_names, self._rows = cfg.rows()
            if file_names != self.names:
                raise ValueError(f"errors file {cfg.errors_name!r} has axes {list(file_names)}; the env's fixture poses "
                                 f"are {list(self.names)}")
        if self._rows.shape[1] != len(self.names):
            raise ValueError(f"offset {list(cfg.offset)} has {self._rows.shape[1]} values; the env's fixture poses are "
                             f"{list(self.names)}")
        space = base.fixture_pose_space
        self._low, self._high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        self._rng: Optional[np.random.Generator] = None
        self._last = dict.fromkeys(info_keys(self.names), float("nan"))
        self.last_pose: Optional[np.ndarray] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        opts = dict(options or {})
        owned = sorted(set(opts) & {"fixture", "fixture_pose"})
        if owned:
            raise ValueError(f"reset options {owned} are the perturbed placement's to set")
        if seed is None:
            # both resets must build the same scene, and the row needs a seed: drawn here, as LearnedPlacementEnv does
            if self._rng is None:
                self._rng = np.random.default_rng()
            seed = int(self._rng.integers(2**31 - 1))
        else:
            self._rng = np.random.default_rng(int(seed))
        row = -1 if self.cfg.kind == "fixed" else episode_row(self.cfg.sample_seed, seed, len(self._rows))
        offset = self._rows[max(row, 0)]
        base = self.env.unwrapped
        obs, info = self.env.reset(seed=seed, options={**opts, "fixture": "none"})
        pose = base.optimal_fixture_pose[0].cpu().numpy().astype(np.float64) + offset
        inside = bool(((pose >= self._low) & (pose <= self._high)).all())  # the feasibility check raises outside
        feasible = inside and bool(base.fixture_pose_feasible(pose[None])[0])
        if feasible:
            obs, info = self.env.reset(seed=seed, options={**opts, "fixture": "custom", "fixture_pose": pose})
        self.last_pose = pose
        self._last = {"placement_feasible": float(feasible), "perturbation_row": float(row),
                      **{f"perturbation_offset_{n}": float(v) for n, v in zip(self.names, offset)}}
        return obs, {**info, **self._last}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, **self._last}


@dataclass(frozen=True)
class PerturbedPlacementWrapper:
    """The ``env_wrapper`` the harness's and the learners' envs take (picklable: each spawned worker wraps its env)."""

    cfg: PerturbationConfig

    def __call__(self, env: gym.Env) -> PerturbedPlacementEnv:
        return PerturbedPlacementEnv(env, self.cfg)

    def identity(self) -> dict:
        """What a run folder pins and ``--resume`` checks: the offset, or the errors file's content and the seed."""
        d = self.cfg.describe()
        d.pop("errors_file", None)  # a checkout may move; the hash is the content
        return {"wrapper": "perturbed_placement", **json.loads(json.dumps(d))}
