"""Record one episode of a scripted policy: a rerun recording (``.rrd``) and an mp4 video.

The rerun recording has a ``step`` timeline (0 = the state after reset, k = after the k-th action) with, per
step:

- ``camera/<name>/rgb``: each RGB camera of the observation (the inner-loop camera, 120x160 for the peg task);
- ``world/<key>``: every 3-D point the policy may see in ``obs["extra"]`` (``peg_tip_pos``,
  ``hole_pos_estimate``, ...) and the TCP (``world/tcp``); the truth it may not see, from ``info``, under
  its own name (``world/hole_pos_true``); the fixture as a box (``world/fixture``) while one is present;
- ``fixture/pose/<dim>`` (the fixture pose in the env's fixture frame, one series per named dimension) and
  ``fixture/present``; ``action/<i>``, ``reward`` and ``success`` as scalars (from step 1 on).

The mp4 is the env's human render camera (``render_mode="rgb_array"``, 512x512), one frame per step including
the state after reset, at the control frequency. Rendering happens only here: evaluation envs never render.
Files are written under a temporary name and renamed when complete; an existing file is never overwritten.

    fixture-bench record --card peg_insertion --condition optimal --seed 10000
    rerun outputs/record/<time>/FixturePegInsertion-v1_wall_probe_optimal_seed10000.rrd
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import gymnasium as gym
import numpy as np
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench import scripted
from fixture_bench.scripted import scripted_policies
from fixture_bench.fixtures import BoxGeometry

FORBIDDEN_ENV_KWARGS = ("num_envs", "sim_backend", "obs_mode", "render_mode", "fixture")
"""Set by ``record_episode`` itself (the fixture through its own argument)."""


def make_scripted_policy(name: str, num_envs: int, device: str | torch.device = "cpu"):
    """An instance of the scripted policy ``name``; an unknown name raises ``ValueError`` listing the known."""
    reg = scripted_policies()
    if name not in reg:
        raise ValueError(f"unknown scripted policy {name!r}; known: {', '.join(sorted(reg))}")
    return reg[name](num_envs=num_envs, device=device)


@dataclass(frozen=True)
class RecordingPaths:
    """What ``record_episode`` wrote and what happened."""

    rrd: Path
    """The rerun recording (open with ``rerun FILE``)."""
    mp4: Path
    """The video of the human render camera."""
    steps: int
    """Actions taken (the episode ended on success or at the step limit)."""
    success: bool
    """Whether the episode ended in success."""
    seed: int
    """The reset seed."""


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _first(x) -> np.ndarray:
    """Env 0 of a batched value."""
    a = _np(x)
    return a[0] if a.ndim >= 1 and a.shape[0] == 1 else a


def _is_position(key: str) -> bool:
    """World positions are named ``*_pos`` or ``*_pos_<qualifier>`` (``hole_pos_estimate``); a ``*_pose`` is not."""
    return key.endswith("_pos") or "_pos_" in key


class _EpisodeLogger:
    """Logs one step of a num_envs=1 env into a rerun recording stream."""

    def __init__(self, rec, env):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.base = env.unwrapped
        spec = self.base.fixture_spec
        self.names = tuple(spec.parameterization.names)
        self.half = spec.geometry.half_size_m if isinstance(spec.geometry, BoxGeometry) else None

    def log(self, step: int, obs: dict, info: dict, action=None, reward=None):
        rr, rec, base = self.rr, self.rec, self.base
        rec.set_time("step", sequence=step)
        for cam, data in obs.get("sensor_data", {}).items():
            if "rgb" in data:
                rec.log(f"camera/{cam}/rgb", rr.Image(_first(data["rgb"])))
        extra = scripted.observation_extras(base)
        for key, v in extra.items():
            a = _first(v)
            if _is_position(key) and a.shape == (3,):
                rec.log(f"world/{key}", rr.Points3D([a], radii=0.002))
        rec.log("world/tcp", rr.Points3D([_first(extra["tcp_pose"])[:3]], radii=0.003))
        for key, v in info.items():
            if key.endswith("_true") and _is_position(key) and _first(v).shape == (3,):
                rec.log(f"world/{key}", rr.Points3D([_first(v)], radii=0.002, colors=[[40, 200, 40]]))
        present = bool(_first(base.fixture_present))
        pose = _first(base.fixture_pose)
        for name, value in zip(self.names, pose):
            rec.log(f"fixture/pose/{name}", rr.Scalars(float(value) if present else float("nan")))
        rec.log("fixture/present", rr.Scalars(float(present)))
        if present and self.half is not None:
            raw = _first(base.fixture.pose.raw_pose)  # world centre and wxyz quaternion
            w, x, y, z = raw[3:]
            rec.log("world/fixture", rr.Boxes3D(centers=[raw[:3]], half_sizes=[self.half],
                                               quaternions=[rr.Quaternion(xyzw=[x, y, z, w])], colors=[[217, 38, 38]]))
        elif self.half is not None:
            rec.log("world/fixture", rr.Clear(recursive=False))
        if action is not None:
            for i, a in enumerate(_first(action).reshape(-1)):
                rec.log(f"action/{i}", rr.Scalars(float(a)))
            rec.log("reward", rr.Scalars(float(_first(reward))))
            rec.log("success", rr.Scalars(float(bool(_first(info["success"])))))


def rerun_command() -> str:
    """How to start the rerun viewer here: ``rerun`` if it is on PATH, else the one installed beside this
    interpreter (the venv's ``bin/``), relative to the current directory when below it."""
    if shutil.which("rerun"):
        return "rerun"
    here = Path(sys.executable).with_name("rerun")
    if not here.exists():
        return "rerun"
    rel = os.path.relpath(here)
    return rel if not rel.startswith("..") else str(here)


def _registered_episode_length(env_id: str) -> int:
    from mani_skill.utils.registration import REGISTERED_ENVS

    steps = REGISTERED_ENVS[env_id].max_episode_steps
    if steps is None:
        raise ValueError(f"{env_id} is registered without an episode length; pass max_steps")
    return int(steps)


def _unused(path: Path) -> Path:
    if path.exists():
        raise FileExistsError(f"{path} exists; fixture-bench never overwrites a recording (choose another out_dir or name)")
    return path


def record_episode(
    env_id: str,
    policy_name: str,
    fixture: str,
    seed: int,
    out_dir: str | Path,
    *,
    env_kwargs: Optional[dict[str, Any]] = None,
    max_steps: Optional[int] = None,
    name: Optional[str] = None,
    render_backend: str = "cpu",
) -> RecordingPaths:
    """Run the scripted policy ``policy_name`` for one episode of ``env_id`` with fixture mode ``fixture``,
    reset with ``seed``, and write ``<name>.rrd`` and ``<name>.mp4`` into ``out_dir`` (created if needed).

    ``env_kwargs`` go to gym.make (not ``num_envs``, ``sim_backend``, ``obs_mode``, ``render_mode`` or
    ``fixture``, which this function sets); ``max_steps`` (control steps) defaults to the env's episode
    length; ``name`` defaults to ``<env_id>_<policy>_<fixture>_seed<seed>``. Either file existing already
    raises ``FileExistsError``. The episode stops at termination (success) or truncation.
    """
    import imageio.v2 as imageio
    import rerun as rr

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps <= 0):
        raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
    env_kwargs = dict(env_kwargs or {})
    bad = [k for k in FORBIDDEN_ENV_KWARGS if k in env_kwargs]
    if bad:
        raise ValueError(f"env_kwargs must not set {bad}: record_episode sets them (the fixture through fixture=)")
    policy = make_scripted_policy(policy_name, num_envs=1)
    stem = name or f"{env_id}_{policy_name}_{fixture}_seed{int(seed)}"
    if not stem or "/" in stem or stem.startswith("."):
        raise ValueError(f"name must be a plain file name without extension, got {stem!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rrd, mp4 = _unused(out / f"{stem}.rrd"), _unused(out / f"{stem}.mp4")
    rrd_tmp, mp4_tmp = out / f".{stem}.partial.rrd", out / f".{stem}.partial.mp4"

    if max_steps is not None:
        env_kwargs["max_episode_steps"] = max_steps
    # obs_mode "rgb" carries the inner-loop camera; the scripted policy reads the state extras itself.
    env = gym.make(env_id, num_envs=1, obs_mode="rgb", render_mode="rgb_array", sim_backend="physx_cpu",
                   render_backend=render_backend, fixture=fixture, **env_kwargs)
    rec = rr.RecordingStream("fixture-bench", recording_id=f"{stem}-{time.time_ns()}")
    writer = None
    try:
        base = env.unwrapped
        horizon = max_steps or _registered_episode_length(env_id)
        rec.save(str(rrd_tmp))
        rec.send_recording_name(stem)
        rec.log("description", rr.TextDocument(
            f"{env_id}, policy {policy_name}, fixture {fixture}, seed {int(seed)}, env kwargs {env_kwargs}"), static=True)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        logger = _EpisodeLogger(rec, env)
        writer = imageio.get_writer(str(mp4_tmp), fps=base.control_freq, codec="libx264", quality=7,
                                    macro_block_size=16)
        obs, info = env.reset(seed=int(seed))
        policy.reset()
        logger.log(0, obs, info)
        writer.append_data(_first(env.render()).astype(np.uint8))
        steps, success = 0, False
        for t in range(1, horizon + 1):
            action = policy(scripted.observation_extras(base))
            obs, reward, terminated, truncated, info = env.step(action)
            steps = t
            success = bool(_first(info["success"]))
            logger.log(t, obs, info, action=action, reward=reward)
            writer.append_data(_first(env.render()).astype(np.uint8))
            if bool(_first(terminated)) or bool(_first(truncated)):
                break
        writer.close()
        writer = None
        rec.flush()
        rec.disconnect()
        for tmp, final in ((mp4_tmp, mp4), (rrd_tmp, rrd)):
            _unused(final)  # checked again: another run may have written it meanwhile
            os.replace(tmp, final)
    finally:
        if writer is not None:
            writer.close()
        rec.disconnect()  # stop writing before a partial file is removed (a no-op after a clean finish)
        env.close()
        for p in (rrd_tmp, mp4_tmp):
            if p.exists():
                p.unlink()
    return RecordingPaths(rrd=rrd, mp4=mp4, steps=steps, success=success, seed=int(seed))


# --------------------------------------------------------------------------------------------- #
# ``fixture-bench record``
# --------------------------------------------------------------------------------------------- #
@dataclass(frozen=True)
class RecordConfig:
    """Record one scripted episode of a task card's condition to a rerun recording and an mp4."""

    card: str = "peg_insertion"
    """Task card: name, env ID or .toml path."""
    condition: str = "optimal"
    """Evaluation condition of the card (its gym.make kwargs)."""
    seed: Optional[int] = None
    """Reset seed; default: the card's first evaluation seed."""
    policy: Optional[str] = None
    """Scripted policy name; default: the card's scripted probe."""
    max_steps: Optional[int] = None
    """Control steps at most; default: the card's max episode steps."""
    out_dir: Optional[Path] = None
    """Output folder; default: outputs/record/<local time>/ under the current directory."""
    render_backend: str = "cpu"
    """SAPIEN render backend: "cpu" (lavapipe, no GPU) or "gpu"."""


def main(argv: list[str] | None = None) -> int:
    import tyro

    from fixture_bench.cards import load_card

    cfg = tyro.cli(RecordConfig, args=argv, prog=Path(sys.argv[0]).name)
    out = cfg.out_dir or Path("outputs") / "record" / time.strftime("%Y%m%d-%H%M%S")
    try:
        card = load_card(cfg.card)
        kwargs = card.condition_kwargs(cfg.condition)
        fixture = kwargs.pop("fixture")  # every card condition names its fixture mode
        seed = card.evaluation_seeds[0] if cfg.seed is None else cfg.seed
        paths = record_episode(card.env_id, cfg.policy or card.scripted_probe, fixture, seed, out, env_kwargs=kwargs,
                               max_steps=cfg.max_steps or card.max_episode_steps, render_backend=cfg.render_backend)
    except (ValueError, FileExistsError) as e:
        print(f"fixture-bench record: {e}", file=sys.stderr)
        return 2
    outcome = "success" if paths.success else "no success"
    print(f"{card.env_id}, {cfg.condition}, seed {seed}: {outcome} after {paths.steps} steps")
    print(f"  rerun recording: {paths.rrd}   (open: {rerun_command()} {paths.rrd})")
    print(f"  video:           {paths.mp4}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
