"""Record evaluation episodes of a policy, scripted or trained: a rerun recording (``.rrd``) and an mp4 video, and on
request a gif or PNG frames with the reference estimate and the truth drawn on them.

An episode runs as the harness evaluates it (``fixture_bench.harness.evaluate``): the card's full episode length,
terminations ignored, the card's reward track, and reports ``success_once`` and ``success_at_end``. The policy is a
scripted one (by name) or a learner checkpoint (``checkpoints/step_*.pt`` of a run, state observations).

The rerun recording has a ``step`` timeline (0 = the state after reset, k = after the k-th action) with:

- the scene as SAPIEN simulates it (``fixture_bench.harness.recording_scene``): ``world/actors/<name>`` for every
  actor but the ground (the table, the box, phone or bolt, the held object, the fixture) and ``world/robot/<link>``
  for every robot link with a collision shape (the arm, the hand, the fingers), each a transform (its pose, logged at
  step 0 and again whenever it moved) with its collision shapes as one mesh in ``<path>/mesh`` (static: logged once);
  the fixture's mesh and pose only while it is present; ``world/render_camera``: the camera of the mp4 and the gif;
- ``camera/<name>/rgb``: each camera of the task (the inner-loop camera, 120x160);
- ``world/<key>``: what the policy sees in ``obs["extra"]``: each ``*_pose`` as a transform (``tcp_pose``,
  ``peg_pose``, ...), each 3-D ``*_pos`` as a point (``hole_pos_estimate``, ``peg_tip_pos``, ...); the truth it may
  not see, from ``info``, under its own name in green (``world/hole_pos_true``);
- ``world/field`` (a transform) and ``world/field/box`` (the field's shape) while the potential field is on;
- scalars, per step: ``info/<key>`` for every number the task's ``info`` holds (``insertion_depth``,
  ``peg_hole_radial_distance``, ``bolt_angle_deg``, ``battery_tilt_deg``, ...), ``held/tilt_deg`` (the held object's
  local z from the vertical), ``contact/<actor>/net_N`` (each actor's net contact force) and
  ``contact/<held>/with_<other>_N`` (the held object against each other actor and each finger), in newtons, from the
  last physics substep's contacts; ``robot/qpos/<joint>``; ``fixture/pose/<dim>`` (the fixture frame; NaN while
  absent), ``fixture/present``, ``field/active``, ``field/magnitude_m`` (the field's displacement of the last step),
  and from step 1 on ``action/<i>``, ``reward`` and ``success``.

The mp4 is ManiSkill's ``RecordEpisode`` video of the env's human render camera (512x512), one frame per step
including the state after reset, at the control frequency. ``--gif`` and ``--frames`` write the same frames with the
reference estimate the policy sees (a magenta cross) and the true reference point (a green ring) drawn on them, as a
gif and as PNGs, for viewing without a display. Rendering happens only here: evaluation envs never render.
Files are written under a temporary name and renamed when complete; an existing file is never overwritten.

    fixture-bench record --task peg_insertion --condition optimal --episodes 3
    fixture-bench record --task peg_insertion --condition none --checkpoint runs/<run>/checkpoints/step_00040000.pt
    fixture-bench record --task wrench --gif
    rerun outputs/record/<time>/FixturePegInsertion-v2_wall_probe_optimal_seed10000.rrd
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench import scripted
from fixture_bench.scene.fixtures import BoxGeometry
from fixture_bench.io import check_out_dir, path_inside
from fixture_bench.io import outputs_dir as default_outputs_dir
from fixture_bench.learners import checkpoint_policy, load_checkpoint
from fixture_bench.scripted import scripted_policies

FORBIDDEN_ENV_KWARGS = ("num_envs", "sim_backend", "obs_mode", "render_mode", "fixture", "reward_mode")
"""Set by ``record_episode`` itself (the fixture and the reward track through its own arguments)."""
REWARD_MODES = ("sparse", "dense", "normalized_dense")
RENDER_BACKENDS = ("cpu", "gpu", "cuda", "sapien_cpu", "sapien_cuda")
"""SAPIEN render backends the recorder takes (the GPU ones also as ``<name>:<device index>``, e.g. ``cuda:1``)."""


def check_render_backend(render_backend: str) -> str:
    """``render_backend`` if SAPIEN can render with it; otherwise ``ValueError`` with the allowed ones (SAPIEN's own
    error is a RuntimeError from inside gym.make)."""
    name, sep, index = render_backend.partition(":") if isinstance(render_backend, str) else (None, "", "")
    if name not in RENDER_BACKENDS or (sep and not (index.isdigit() and name in ("gpu", "cuda", "sapien_cuda"))):
        raise ValueError(f"render_backend {render_backend!r} is not a SAPIEN render backend; allowed: "
                         f"{', '.join(RENDER_BACKENDS)} (a GPU one also as <name>:<device index>, e.g. cuda:1)")
    return render_backend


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
    """Actions taken: the episode's full length (terminations are ignored, as in evaluation)."""
    success_once: bool
    """Whether the episode succeeded at any step (the harness's ``success_once``)."""
    success_at_end: bool
    """Whether it was in success at its last step."""
    seed: int
    """The reset seed."""
    gif: Optional[Path] = None
    """The human render frames with the reference estimate and the truth drawn on them, as a gif (``gif=True``)."""
    frames: Optional[Path] = None
    """The same frames as numbered PNGs (``frame_0000.png`` after reset, then one per step) in this folder
    (``frames=True``)."""


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _first(x) -> np.ndarray:
    """Env 0 of a batched value."""
    a = _np(x)
    return a[0] if a.ndim >= 1 and a.shape[0] == 1 else a


def _is_position(key: str) -> bool:
    """World positions are named ``*_pos`` or ``*_pos_<qualifier>`` (``hole_pos_estimate``); a ``*_pose`` is not."""
    return key.endswith("_pos") or "_pos_" in key


def _is_pose(key: str) -> bool:
    """World poses (position and wxyz quaternion) are named ``*_pose`` or ``*_pose_<qualifier>``
    (``slot_pose_estimate``); ``fixture_pose`` is the fixture's pose parameters, not a world pose."""
    return (key.endswith("_pose") or "_pose_" in key) and not key.startswith("fixture_pose")


POSE_TOLERANCE = 1e-6
"""A body's pose is logged again once a coordinate (metres, quaternion) moved more than this: PhysX hands a kinematic
body's pose back with float32 rounding changes of its last bit."""


class _EpisodeLogger:
    """Logs one step of a num_envs=1 env into a rerun recording stream."""

    def __init__(self, rec, env):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.base = env.unwrapped
        spec = self.base.fixture_spec
        self.names = tuple(spec.parameterization.names)
        if not isinstance(self.base.field_spec.geometry, BoxGeometry):
            raise ValueError(f"the recorder draws box fields only, got {type(self.base.field_spec.geometry).__name__}")
        self.field_half = self.base.field_spec.geometry.half_size_m

    def log_scene(self) -> None:
        """The bodies' meshes, once (static: they never change shape), but the fixture's, which is drawn only while it
        is present (``log`` does it); and the human render camera, whose frames the gif and the mp4 show. Called
        after the reset: a reset may rebuild the scene (ManiSkill's reconfiguration), and with it every body."""
        import sapien

        from fixture_bench.harness.recording_scene import body_mesh

        # every actor with a drawable collision shape (all but the ground's unbounded plane), and every robot link
        # with one (not the TCP or the finger pads' frames): entity path -> (ManiSkill object, its mesh)
        self.bodies: dict[str, tuple[Any, Any]] = {}
        self.entities: dict[str, Any] = {}  # actor name -> SAPIEN entity, for the contact forces
        for name, actor in self.base.scene.actors.items():
            entity = actor._objs[0]
            mesh = body_mesh(entity.find_component_by_type(sapien.physx.PhysxRigidBaseComponent))
            if mesh is not None:
                self.bodies[f"world/actors/{name}"] = (actor, mesh)
                self.entities[name] = entity
        for link in self.base.agent.robot.links:
            mesh = body_mesh(link._objs[0])
            if mesh is not None:
                self.bodies[f"world/robot/{link.name}"] = (link, mesh)
        self.fixture_path = f"world/actors/{self.base.fixture.name}"
        self.held = self.base.held_actor.name
        # the held object against every other actor and against each finger (the grip: the fingers' forces on a
        # pinched object cancel in its net force)
        fingers = [link for link in (getattr(self.base.agent, a, None) for a in ("finger1_link", "finger2_link")) if link is not None]
        self.contact_bodies = self.entities | {link.name: link._objs[0].entity for link in fingers}
        self.contact_pairs = [(self.held, other) for other in self.contact_bodies if other != self.held]
        self.joints = [j.name for j in self.base.agent.robot.get_active_joints()]
        self._logged_pose: dict[str, np.ndarray] = {}
        self._fixture_shown: Optional[bool] = None
        for path, (_, mesh) in self.bodies.items():
            if path != self.fixture_path:
                self._mesh(path, mesh, static=True)
        name, cam = _render_camera(self.base)
        params = {k: _first(v) for k, v in cam.get_params().items()}
        ext = params["extrinsic_cv"]  # world -> camera (OpenCV axes: x right, y down, z forward; rerun's RDF)
        rot = ext[:3, :3].T
        self.rec.log(f"world/{name}", self.rr.Transform3D(translation=-rot @ ext[:3, 3], mat3x3=rot),
                     self.rr.Pinhole(image_from_camera=params["intrinsic_cv"], resolution=[cam.config.width, cam.config.height],
                                     image_plane_distance=0.05), static=True)

    def _transform(self, path: str, raw_pose, axes: bool = True) -> None:
        rr = self.rr
        p = _first(raw_pose)
        w, x, y, z = p[3:7]
        self.rec.log(path, rr.Transform3D(translation=p[:3], quaternion=rr.Quaternion(xyzw=[x, y, z, w])),
                     *([rr.TransformAxes3D(0.03)] if axes else []))

    def _mesh(self, path: str, mesh, static: bool) -> None:
        self.rec.log(f"{path}/mesh", self.rr.Mesh3D(vertex_positions=mesh.vertices, triangle_indices=mesh.triangles,
                                                     vertex_normals=mesh.normals, albedo_factor=mesh.rgba), static=static)

    def _body_poses(self) -> None:
        """Each body's pose where it changed since it was last logged (the kinematic box, phone, bolt stud and table
        are logged once, at step 0); the fixture's only while it is present, with its mesh."""
        present = bool(_first(self.base.fixture_present))
        for path, (body, mesh) in self.bodies.items():
            pose = np.array(_first(body.pose.raw_pose), dtype=np.float64)  # a copy: the tensor may share a buffer
            if path == self.fixture_path:
                if present != self._fixture_shown:
                    self._fixture_shown = present
                    self._logged_pose.pop(path, None)
                    if present:
                        self._mesh(path, mesh, static=False)
                    else:
                        self.rec.log(path, self.rr.Clear(recursive=True))  # parked under the table: not drawn
                if not present:
                    continue
            last = self._logged_pose.get(path)
            if last is None or not np.allclose(last, pose, rtol=0, atol=POSE_TOLERANCE):
                self._transform(path, pose, axes=path.startswith("world/actors/"))
                self._logged_pose[path] = pose

    def _scalars(self, info: dict) -> None:
        from fixture_bench.harness.recording_scene import contact_forces_n
        from fixture_bench.tasks.base import face_tilt

        rr, rec, base = self.rr, self.rec, self.base
        for key, v in info.items():  # what the task computes of the episode (insertion_depth, bolt_angle_deg, ...)
            a = _np(v) if isinstance(v, (torch.Tensor, np.ndarray, bool, int, float)) else None
            if a is not None and a.size == 1 and (a.dtype == bool or np.issubdtype(a.dtype, np.number)):
                rec.log(f"info/{key}", rr.Scalars(float(a.reshape(()))))
        held = base.held_actor
        rec.log("held/tilt_deg", rr.Scalars(float(torch.rad2deg(face_tilt(held.pose.q, either_face=False))[0])))
        forces = contact_forces_n(base.scene.px.get_contacts(), base.scene.timestep, self.contact_bodies, self.contact_pairs)
        for name in self.entities:
            rec.log(f"contact/{name}/net_N", rr.Scalars(float(np.linalg.norm(forces[name]))))
        for a, b in self.contact_pairs:
            rec.log(f"contact/{a}/with_{b}_N", rr.Scalars(float(np.linalg.norm(forces[f"{a}|{b}"]))))
        for name, q in zip(self.joints, _first(base.agent.robot.get_qpos()).reshape(-1)):
            rec.log(f"robot/qpos/{name}", rr.Scalars(float(q)))

    def log(self, step: int, extras: dict, info: dict, action=None, reward=None):
        rr, rec, base = self.rr, self.rec, self.base
        rec.set_time("step", sequence=step)
        for cam, data in base.get_sensor_images().items():
            if "rgb" in data:
                rec.log(f"camera/{cam}/rgb", rr.Image(_first(data["rgb"])))
        self._body_poses()
        present = bool(_first(base.fixture_present))
        for key, v in extras.items():
            a = _first(v)
            if _is_position(key) and a.shape == (3,):
                rec.log(f"world/{key}", rr.Points3D([a], radii=0.002))
            elif _is_pose(key) and a.shape == (7,):
                self._transform(f"world/{key}", a)
        for key, v in info.items():
            if key.endswith("_true") and _is_position(key) and _first(v).shape == (3,):
                rec.log(f"world/{key}", rr.Points3D([_first(v)], radii=0.002, colors=[[40, 200, 40]]))
        pose = _first(base.fixture_pose)
        for name, value in zip(self.names, pose):
            rec.log(f"fixture/pose/{name}", rr.Scalars(float(value) if present else float("nan")))
        rec.log("fixture/present", rr.Scalars(float(present)))
        active = bool(_first(base.field_active))
        rec.log("field/active", rr.Scalars(float(active)))
        rec.log("field/magnitude_m", rr.Scalars(float(_first(base.field_magnitude_m))))
        if active:
            pos, quat = base.field_world_pose
            self._transform("world/field", torch.cat([pos, quat], -1))
            rec.log("world/field/box", rr.Boxes3D(half_sizes=[self.field_half], colors=[[60, 120, 230, 90]]))
        else:
            rec.log("world/field", rr.Clear(recursive=True))
        self._scalars(info)
        if action is not None:
            for i, a in enumerate(_first(action).reshape(-1)):
                rec.log(f"action/{i}", rr.Scalars(float(a)))
            rec.log("reward", rr.Scalars(float(_first(reward))))
            rec.log("success", rr.Scalars(float(bool(_first(info["success"])))))


def _render_camera(base) -> tuple[str, Any]:
    """The env's one human render camera (name, ManiSkill Camera): the mp4's and the gif's."""
    cams = base.scene.human_render_cameras
    if len(cams) != 1:
        raise ValueError(f"the recorder draws on one human render camera's frames; {type(base).__name__} has {sorted(cams)}")
    return next(iter(cams.items()))


ESTIMATE_RGB = (255, 0, 255)
"""The reference estimate the policy sees, drawn as a magenta cross on the frames."""
TRUE_RGB = (0, 255, 0)
"""The true reference point (the hole, the bolt, the slot), drawn as a green ring on the frames."""


class _FrameOverlay:
    """Draws what the policy sees of the task's reference point (``<ref>_pos_estimate``) and where it truly is
    (``<ref>_pos_true``) on each human render frame, and writes the frames as a gif and/or numbered PNGs."""

    def __init__(self, base, gif_tmp: Optional[Path], frames_tmp: Optional[Path]):
        from PIL import Image

        self.Image = Image
        self.ref = base.reference_name
        _, cam = _render_camera(base)
        params = {k: _first(v) for k, v in cam.get_params().items()}
        self.extrinsic, self.intrinsic = params["extrinsic_cv"], params["intrinsic_cv"]
        self.size = (cam.config.height, cam.config.width)
        self.gif_tmp, self.frames_tmp = gif_tmp, frames_tmp
        self.gif_frames: list = []
        self.count = 0
        if frames_tmp is not None:
            frames_tmp.mkdir()

    def add(self, frame: np.ndarray, extras: dict, info: dict) -> None:
        from fixture_bench.harness.recording_scene import draw_marker, project_points

        raw = np.ascontiguousarray(_np(frame), dtype=np.uint8)
        if raw.shape[:2] != self.size:
            raise ValueError(f"a render frame is {raw.shape[:2]}, the render camera's image {self.size}")
        est = _first(extras[f"{self.ref}_pos_estimate"]).reshape(3)
        true = _first(info[f"{self.ref}_pos_true"]).reshape(3)
        xy, depth = project_points(np.stack([est, true]), self.extrinsic, self.intrinsic)
        # the estimate's cross over the truth's ring; a point behind the camera is not drawn
        markers = [(xy[i], kind, i) for i, kind in ((1, "ring"), (0, "cross")) if depth[i] > 0]
        colors = (ESTIMATE_RGB, TRUE_RGB)
        if self.frames_tmp is not None:
            img = raw.copy()
            for at, kind, i in markers:
                draw_marker(img, at, colors[i], kind)
            self.Image.fromarray(img).save(self.frames_tmp / f"frame_{self.count:04d}.png")
        if self.gif_tmp is not None:
            # the scene in 254 colours, the markers in two palette entries of their own, so that they keep their colours
            q = self.Image.fromarray(raw).quantize(colors=254, method=self.Image.Quantize.FASTOCTREE)
            palette = (q.getpalette() or [])[:254 * 3]
            palette += [0] * (254 * 3 - len(palette)) + list(ESTIMATE_RGB) + list(TRUE_RGB)
            index = np.array(q, dtype=np.uint8)
            for at, kind, i in markers:
                draw_marker(index, at, 254 + i, kind)
            frame_p = self.Image.fromarray(index, mode="P")
            frame_p.putpalette(palette)
            self.gif_frames.append(frame_p)
        self.count += 1

    def finish(self, fps: float) -> None:
        if self.gif_tmp is not None and self.gif_frames:
            first, *rest = self.gif_frames
            first.save(self.gif_tmp, format="GIF", save_all=True, append_images=rest, duration=round(1000 / fps), loop=0)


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


RUN_ENV_KEYS = ("control_mode", "task_config")
"""The gym.make kwargs of a checkpoint's run that its policy must run under again: the control mode its actions
command and the task variant it learned (a policy trained under the impedance mode drives its accumulated target)."""


def checkpoint_env_kwargs(checkpoint: Path, env_id: str, env_kwargs: Optional[dict[str, Any]] = None) -> dict[str, Any]:
    """``env_kwargs`` with the control mode and task variant the checkpoint's run trained under (its config's
    ``env_kwargs``; left out there: the task's default mode, the task as it ships). A different value given for either
    is refused with a ``ValueError`` naming both, before any env is made."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    stored = load_checkpoint(checkpoint)["config"].get("env_kwargs") or {}
    trained = {"control_mode": stored.get("control_mode") or REGISTERED_ENVS[env_id].cls.default_control_mode,
               "task_config": dict(stored.get("task_config") or {})}
    out = dict(env_kwargs or {})
    for key in RUN_ENV_KEYS:
        given = out.get(key)
        if key in out and (dict(given or {}) if key == "task_config" else given) != trained[key]:
            raise ValueError(f"checkpoint {checkpoint} was trained with {key}={trained[key]!r}, not {given!r}: its "
                             f"policy runs under its own (leave {key} out)")
        if key == "control_mode" or trained[key]:
            out[key] = trained[key]
    return out


def state_checkpoint_policy(checkpoint: Path, env_id: str) -> tuple[Callable, str]:
    """A learner checkpoint of ``env_id`` with state observations as a policy of the flat state, and its label
    (``<algo>-step<N>``)."""
    ckpt = load_checkpoint(checkpoint)
    config = ckpt["config"]
    if config["env_id"] != env_id:
        raise ValueError(f"checkpoint {checkpoint} was trained on {config['env_id']!r}, not {env_id!r}")
    if config["obs_mode"] != "state":
        raise ValueError(f"checkpoint {checkpoint} takes {config['obs_mode']!r} observations; the recorder runs state policies")
    return checkpoint_policy(ckpt, source=checkpoint), f"{ckpt['algo']}-step{ckpt['global_step']}"


def record_episode(
    env_id: str,
    policy_name: Optional[str],
    fixture: str,
    seed: int,
    out_dir: str | Path,
    *,
    checkpoint: Optional[str | Path] = None,
    env_kwargs: Optional[dict[str, Any]] = None,
    max_steps: Optional[int] = None,
    name: Optional[str] = None,
    render_backend: str = "cpu",
    reward_mode: str = "sparse",
    gif: bool = False,
    frames: bool = False,
) -> RecordingPaths:
    """Run one evaluation episode of ``env_id`` with fixture mode ``fixture``, reset with ``seed``, and write
    ``<name>.rrd`` and ``<name>.mp4`` into ``out_dir`` (created if needed). The policy is the scripted policy
    ``policy_name`` or, with ``policy_name=None``, the learner ``checkpoint``.

    ``env_kwargs`` go to gym.make (not ``num_envs``, ``sim_backend``, ``obs_mode``, ``render_mode``, ``fixture`` or
    ``reward_mode``, which this function sets); ``max_steps`` (control steps) defaults to the env's episode length;
    ``name`` defaults to ``<env_id>_<policy>_<fixture>_seed<seed>``. Either file existing already raises
    ``FileExistsError``. The episode runs its full length: terminations are ignored, as the harness evaluates.
    ``gif``: also write ``<name>.gif``; ``frames``: also write the folder ``<name>_frames/`` of PNGs; both are the mp4's
    frames with the reference estimate the policy sees (a magenta cross) and the true reference point (a green ring)
    drawn on them, projected with the render camera's intrinsics and extrinsics.
    """
    import rerun as rr
    from mani_skill.utils.wrappers import RecordEpisode

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps <= 0):
        raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
    if reward_mode not in REWARD_MODES:
        raise ValueError(f"unknown reward_mode {reward_mode!r}; allowed: {', '.join(REWARD_MODES)}")
    check_render_backend(render_backend)
    for flag, value in (("gif", gif), ("frames", frames)):
        if not isinstance(value, bool):
            raise ValueError(f"{flag} must be True or False, got {value!r}")
    out = check_out_dir(out_dir, "out_dir")
    if (policy_name is None) == (checkpoint is None):
        raise ValueError(f"give exactly one of policy_name and checkpoint, got {policy_name!r} and {checkpoint!r}")
    env_kwargs = dict(env_kwargs or {})
    bad = [k for k in FORBIDDEN_ENV_KWARGS if k in env_kwargs]
    if bad:
        raise ValueError(f"env_kwargs must not set {bad}: record_episode sets them (the fixture through fixture=)")
    if checkpoint is None:
        scripted_policy = make_scripted_policy(policy_name, num_envs=1)
        label = policy_name
    else:
        scripted_policy = None
        learned, label = state_checkpoint_policy(Path(checkpoint), env_id)
        env_kwargs = checkpoint_env_kwargs(Path(checkpoint), env_id, env_kwargs)  # under the control it learned
    stem = name or f"{env_id}_{label}_{fixture}_seed{int(seed)}"
    if not stem or "/" in stem or stem.startswith("."):
        raise ValueError(f"name must be a plain file name without extension, got {stem!r}")
    rrd = _unused(path_inside(out, f"{stem}.rrd", what="recording name"))
    mp4 = _unused(path_inside(out, f"{stem}.mp4", what="recording name"))
    gif_path = _unused(path_inside(out, f"{stem}.gif", what="recording name")) if gif else None
    frames_dir = _unused(path_inside(out, f"{stem}_frames", what="recording name")) if frames else None
    rrd_tmp, video_tmp = out / f".{stem}.partial.rrd", out / f".{stem}.partial-video"
    gif_tmp = out / f".{stem}.partial.gif" if gif else None
    frames_tmp = out / f".{stem}.partial-frames" if frames else None

    if max_steps is not None:
        env_kwargs["max_episode_steps"] = max_steps
    env = gym.make(env_id, num_envs=1, obs_mode="state", render_mode="rgb_array", sim_backend="physx_cpu",
                   render_backend=render_backend, fixture=fixture, reward_mode=reward_mode, **env_kwargs)
    out.mkdir(parents=True, exist_ok=True)  # only once the env is made: a refused one leaves no empty folder behind
    base = env.unwrapped
    env = RecordEpisode(env, str(video_tmp), save_trajectory=False, save_video=True, save_on_reset=False,
                        video_fps=base.control_freq)
    rec = rr.RecordingStream("fixture-bench", recording_id=f"{stem}-{time.time_ns()}")
    try:
        horizon = max_steps or _registered_episode_length(env_id)
        rec.save(str(rrd_tmp))
        rec.send_recording_name(stem)
        rec.log("description", rr.TextDocument(
            f"{env_id}, policy {label}, fixture {fixture}, seed {int(seed)}, reward {reward_mode}, env kwargs {env_kwargs}"),
            static=True)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        logger = _EpisodeLogger(rec, env)
        obs, info = env.reset(seed=int(seed))
        logger.log_scene()
        overlay = _FrameOverlay(base, gif_tmp, frames_tmp) if (gif or frames) else None
        if scripted_policy is not None:
            scripted_policy.reset()
        extras = scripted.observation_extras(base)  # what the policy sees: logged, and the scripted policy's input
        logger.log(0, extras, info)
        first = (extras, info)  # RecordEpisode renders the state after reset at the first step
        success_once = success = False
        for t in range(1, horizon + 1):
            action = scripted_policy(extras) if scripted_policy is not None else learned(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            extras = scripted.observation_extras(base)
            success = bool(_first(info["success"]))
            success_once |= success
            logger.log(t, extras, info, action=action, reward=reward)
            if overlay is not None:  # RecordEpisode's frames (rendered once, for the mp4 and these)
                if len(env.render_images) != t + 1:
                    raise RuntimeError(f"RecordEpisode holds {len(env.render_images)} frames after {t} steps, not {t + 1}")
                if t == 1:
                    overlay.add(env.render_images[0], *first)
                overlay.add(env.render_images[-1], extras, info)
        if overlay is not None:
            overlay.finish(base.control_freq)
        env.flush_video(name=stem)
        rec.flush()
        rec.disconnect()
        moves = [(video_tmp / f"{stem}.mp4", mp4), (rrd_tmp, rrd)]
        moves += [(gif_tmp, gif_path)] if gif else []
        moves += [(frames_tmp, frames_dir)] if frames else []
        for tmp, final in moves:
            _unused(final)  # checked again: another run may have written it meanwhile
            os.replace(tmp, final)
    finally:
        rec.disconnect()  # stop writing before a partial file is removed (a no-op after a clean finish)
        env.close()
        for tmp in (rrd_tmp, gif_tmp):
            if tmp is not None and tmp.exists():
                tmp.unlink()
        shutil.rmtree(video_tmp, ignore_errors=True)
        if frames_tmp is not None:
            shutil.rmtree(frames_tmp, ignore_errors=True)
    return RecordingPaths(rrd=rrd, mp4=mp4, steps=horizon, success_once=success_once, success_at_end=success,
                          seed=int(seed), gif=gif_path, frames=frames_dir)


# --------------------------------------------------------------------------------------------- #
# ``fixture-bench record``
# --------------------------------------------------------------------------------------------- #
@dataclass(frozen=True)
class RecordConfig:
    """Record evaluation episodes of a task card's condition, scripted or from a learner checkpoint, to rerun
    recordings and mp4s."""

    task: str = "peg_insertion"
    """Task card: name, env ID or .toml path."""
    condition: str = "optimal"
    """Evaluation condition of the card (its gym.make kwargs)."""
    seed: Optional[int] = None
    """Reset seed of the first episode; default: the card's first evaluation seed. Episode k uses seed + k."""
    episodes: int = 1
    """How many episodes to record (one .rrd and one .mp4 each)."""
    policy: Optional[str] = None
    """Scripted policy name; default: the card's scripted probe (unless --checkpoint is given)."""
    checkpoint: Optional[Path] = None
    """A learner checkpoint (a run's checkpoints/step_*.pt) to record instead of a scripted policy."""
    reward_mode: str = "sparse"
    """The reward track recorded as ``reward`` (the card's headline track is the paper's sparse one)."""
    max_steps: Optional[int] = None
    """Control steps per episode; default: the card's max episode steps."""
    out_dir: Optional[Path] = None
    """Output folder; default: ``outputs/record/<local time>/`` under the output root (``$FIXTURE_BENCH_HOME``, else the
    working directory)."""
    render_backend: str = "cpu"
    """SAPIEN render backend: "cpu" (lavapipe, no GPU) or "gpu"."""
    gif: bool = False
    """Also write <name>.gif: the video's frames with the reference estimate (magenta cross) and the true reference
    point (green ring) drawn on them, for viewing without a display or a video player."""
    frames: bool = False
    """Also write the same frames as PNGs into <name>_frames/ (frame_0000.png after reset, then one per step)."""


def main(argv: list[str] | None = None) -> int:
    import tyro

    from fixture_bench.cards import resolve_task
    from fixture_bench.cards import renamed_task_flags

    prog = Path(sys.argv[0]).name
    cfg = tyro.cli(RecordConfig, args=renamed_task_flags(sys.argv[1:] if argv is None else argv, prog), prog=prog)
    out = cfg.out_dir or default_outputs_dir() / "record" / time.strftime("%Y%m%d-%H%M%S")
    try:
        card = resolve_task(cfg.task)
        if isinstance(cfg.episodes, bool) or not isinstance(cfg.episodes, int) or cfg.episodes < 1:
            raise ValueError(f"--episodes must be an integer >= 1, got {cfg.episodes!r}")
        if cfg.max_steps is not None and (isinstance(cfg.max_steps, bool) or not isinstance(cfg.max_steps, int)
                                          or cfg.max_steps < 1):
            raise ValueError(f"--max-steps must be an integer >= 1, or left out for the card's max episode steps; "
                             f"got {cfg.max_steps!r}")
        if cfg.policy is not None and cfg.checkpoint is not None:
            raise ValueError(f"give --policy or --checkpoint, not both (got {cfg.policy!r} and {str(cfg.checkpoint)!r})")
        if cfg.policy is not None and not cfg.policy.strip():
            raise ValueError(f"--policy={cfg.policy!r} names no scripted policy; leave it out for the task card's probe")
        check_render_backend(cfg.render_backend)
        check_out_dir(out)
        kwargs = card.condition_kwargs(cfg.condition)
        fixture = kwargs.pop("fixture")  # every card condition names its fixture mode
        first = card.evaluation_seeds[0] if cfg.seed is None else cfg.seed
        policy = None if cfg.checkpoint is not None else (card.scripted_probe if cfg.policy is None else cfg.policy)
        for k in range(cfg.episodes):
            paths = record_episode(card.env_id, policy, fixture, first + k, out, checkpoint=cfg.checkpoint,
                                   env_kwargs=kwargs, max_steps=card.max_episode_steps if cfg.max_steps is None else cfg.max_steps,
                                   render_backend=cfg.render_backend, reward_mode=cfg.reward_mode, gif=cfg.gif,
                                   frames=cfg.frames)
            outcome = f"success_once {int(paths.success_once)}, success_at_end {int(paths.success_at_end)}"
            print(f"{card.env_id}, {cfg.condition}, seed {paths.seed}: {outcome} over {paths.steps} steps")
            print(f"  rerun recording: {paths.rrd}   (open: {rerun_command()} {paths.rrd})")
            print(f"  video:           {paths.mp4}", flush=paths.gif is None and paths.frames is None)
            if paths.gif is not None:
                print(f"  gif:             {paths.gif}", flush=paths.frames is None)
            if paths.frames is not None:
                print(f"  frames:          {paths.frames}/", flush=True)
    except (ValueError, FileExistsError) as e:
        print(f"fixture-bench record: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
