"""Shared test machinery: task parametrisation, CPU env factories, the GPU skip, and a per-test timeout.

Every test that takes a ``task_id`` argument runs once per registered task (``fixture_bench.tasks.TASK_IDS``),
so a new task is picked up without copying a test. Tests written against one task (the peg: its geometry,
its scripted motions) name it instead.

Envs: creating one costs ~1 s and the first render in a process ~7 s, so ``shared_env`` hands out envs cached
for the whole session, keyed by their construction kwargs. A test using one must start with a seeded
``reset`` and must not leave state behind that a reset does not clear (a fixture schedule's step counter, a
field gain scale, a ``move_fixture`` in flight): such tests build their own env with ``make_env``.
"""

from __future__ import annotations

import importlib.util
import re
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.tasks import FIXTURE_MODES, TASK_IDS
from fixture_bench.vector.vec_env import freeze_imports_out_of_gc

CPU = dict(sim_backend="physx_cpu", render_backend="cpu")
"""The only backend this machine (and CI) has: one env per process."""
DEFAULT_TIMEOUT_S = 600
"""For tests that set no timeout of their own: a hang fails instead of blocking the suite. Generous, since
some modules build minutes-long evidence fixtures on a busy 2-core machine; the foundation modules set
120 s a test (their slowest takes ~15 s, the first render in a process ~7 s of it)."""


def pytest_configure(config):
    # mani_skill 3.0.1 calls np.isnan on torch tensors every step: thousands of numpy 2 deprecation notices
    config.addinivalue_line("filterwarnings", "ignore:__array_wrap__ must accept context:DeprecationWarning")
    freeze_imports_out_of_gc()  # the wrench's and the shallow task's resets: 4x faster (fixture_bench.vector.vec_env)


def pytest_collection_modifyitems(config, items):
    # scripts/test hands whole files to two xdist workers in this order (--dist loadscope --no-loadscope-reorder):
    # the slow-marked evidence files first, so neither is left for the end while the other worker idles; then
    # the files with the most tests, as xdist orders them by default
    files = {}
    for i, item in enumerate(items):
        f = files.setdefault(item.nodeid.split("::")[0], {"first": i, "n": 0, "slow": False})
        f["n"] += 1
        f["slow"] = f["slow"] or item.get_closest_marker("slow") is not None
    rank = {k: (not f["slow"], -f["n"], f["first"]) for k, f in files.items()}
    items.sort(key=lambda item: rank[item.nodeid.split("::")[0]])  # stable: a file keeps its own order
    has_cuda = torch.cuda.is_available()
    skip_gpu = pytest.mark.skip(reason="needs a CUDA GPU for physx_cuda (torch.cuda.is_available() is False)")
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(DEFAULT_TIMEOUT_S))
        if item.get_closest_marker("gpu") is not None and not has_cuda:
            item.add_marker(skip_gpu)


def pytest_generate_tests(metafunc):
    if "task_id" not in metafunc.fixturenames:
        return
    for marker in metafunc.definition.iter_markers("parametrize"):
        names = marker.args[0]
        if "task_id" in (names.replace(" ", "").split(",") if isinstance(names, str) else names):
            return  # the test picks its own tasks
    metafunc.parametrize("task_id", TASK_IDS, ids=list(TASK_IDS))


def _freeze(value):
    """A hashable key for construction kwargs (dicts, lists, arrays; frozen dataclasses hash themselves)."""
    if isinstance(value, dict):
        return tuple(sorted((k, _freeze(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, (np.ndarray, torch.Tensor)):
        return ("array", tuple(np.asarray(value).reshape(-1).tolist()), tuple(np.asarray(value).shape))
    return value


def _make(env_id: str, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ManiSkill's notices about the CPU backend and the env's wrappers
        return gym.make(env_id, **CPU, **kwargs)


class _EnvCache:
    def __init__(self):
        self._envs = {}

    def __call__(self, env_id: str, **kwargs):
        key = (env_id, _freeze(kwargs))
        if key not in self._envs:
            self._envs[key] = _make(env_id, **kwargs)
        return self._envs[key]

    def close(self):
        for env in self._envs.values():
            env.close()
        self._envs.clear()


@pytest.fixture(scope="session")
def shared_env():
    """``shared_env(env_id, **kwargs)``: a CPU env cached for the session (see the module docstring)."""
    cache = _EnvCache()
    yield cache
    cache.close()


@pytest.fixture
def load_script(monkeypatch):
    """``load_script(name)``: ``studies/<name>.py`` (a one-off study) or ``scripts/<name>.py`` (``gpu_check``) imported
    as module ``name`` (registered in ``sys.modules`` for the test only: a script's dataclasses look their module up
    there)."""

    def load(name: str):
        root = Path(__file__).resolve().parents[1]
        path = next((p for p in (root / "studies" / f"{name}.py", root / "scripts" / f"{name}.py") if p.is_file()), None)
        assert path is not None, f"no studies/{name}.py or scripts/{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, name, mod)
        spec.loader.exec_module(mod)
        return mod

    return load


@pytest.fixture
def tiny_sac_checkpoint(tmp_path, capsys) -> Path:
    """The 40-step checkpoint of a 40-step SAC run on the peg task (state observations, 20-step episodes): an
    untrained policy for the scripts that read checkpoints. The run's progress lines are swallowed."""
    from fixture_bench.learners.sac import SACConfig
    from fixture_bench.learners.sac import train as sac_train

    sac_train(SACConfig(num_envs=1, total_timesteps=40, learning_starts=30, batch_size=8, utd_ratio=1.0,
                        checkpoint_interval_steps=40, log_interval_steps=20, runs_dir=tmp_path, run_name="tiny",
                        env_kwargs={"max_episode_steps": 20}))
    capsys.readouterr()
    return tmp_path / "tiny" / "checkpoints" / "step_00000040.pt"


TINY_PROFILE = "\n[profiles.tiny]\ncheckpoint_stride = 1\nevaluation_episodes = 2\ncross_evaluation = \"final\"\n"
"""A ``tiny`` profile (2 episodes per checkpoint) appended to a card."""


@pytest.fixture
def tiny_peg_card(tmp_path) -> Path:
    """The peg card with one training seed and a ``tiny`` profile, under its own name in ``tmp_path/cards``."""
    text = (Path(__file__).resolve().parents[1] / "tasks" / "peg_insertion.toml").read_text()
    text, n = re.subn(r"(?m)^training_seeds = \[.*\]$", "training_seeds = [0]", text)
    assert n == 1
    p = tmp_path / "cards" / "peg_insertion.toml"
    p.parent.mkdir()
    p.write_text(text + TINY_PROFILE)
    return p


@pytest.fixture
def make_env():
    """``make_env(env_id, **kwargs)``: a fresh CPU env, closed when the test ends."""
    made = []

    def factory(env_id: str, **kwargs):
        env = _make(env_id, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


@pytest.fixture(scope="session")
def task_poses(shared_env):
    """Per task: task-frame ``optimal``, ``suboptimal``, ``blocking`` and a ``custom`` pose (the midpoint of
    optimal and suboptimal: a pose no named mode uses), as ``(d,)`` float tensors read from a reset env."""
    out = {}
    for task_id in TASK_IDS:
        env = shared_env(task_id, obs_mode="state", fixture="optimal")
        env.reset(seed=0)
        u = env.unwrapped
        poses = {k: getattr(u, f"{k}_fixture_pose")[0].clone() for k in ("optimal", "suboptimal", "blocking")}
        poses["custom"] = 0.5 * (poses["optimal"] + poses["suboptimal"])
        feasible = u.fixture_pose_feasible(poses["custom"])
        assert bool(feasible.all()), f"{task_id}: the custom test pose {poses['custom'].tolist()} is infeasible"
        out[task_id] = poses
    return out


def mode_kwargs(task_poses, task_id: str, mode: str) -> dict:
    """Construction kwargs for a fixture mode (``custom`` gets the task's custom test pose)."""
    assert mode in FIXTURE_MODES
    if mode == "custom":
        return dict(fixture="custom", fixture_pose=tuple(task_poses[task_id]["custom"].tolist()))
    return dict(fixture=mode)


@pytest.fixture(scope="session")
def fixture_mode_kwargs(task_poses):
    """``fixture_mode_kwargs(task_id, mode)`` -> construction kwargs for that fixture mode."""
    return lambda task_id, mode: mode_kwargs(task_poses, task_id, mode)


@pytest.fixture
def no_sim(monkeypatch):
    """Every env factory a command reaches fails the test: what it refuses, it refuses before one (the bad-input
    tests of the run, outside-method and watch commands)."""

    def started(*args, **kwargs):
        raise AssertionError("a simulation started before the bad input was refused")

    import gymnasium as gym

    import fixture_bench.vector.vec_env as vec

    # the learners reach it through fixture_bench.learners.runlog.start_training, which looks it up at each start
    monkeypatch.setattr(vec, "make_vec_env", started)
    monkeypatch.setattr(gym, "make", started)
