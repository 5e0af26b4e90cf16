"""``--capture-video``: evaluation episodes recorded as mp4s with ManiSkill's ``RecordEpisode``, at chosen checkpoints.

The videos are of the evaluated episodes themselves, not of a replay: with ``record_video=True`` each evaluation env
(:class:`~fixture_bench.harness.evaluate.Evaluator`) is made with ``render_mode="rgb_array"`` and wrapped in
:class:`EpisodeRecorder`, which renders only the episodes whose reset seed it is told to record (:func:`capture`)
and writes each as ``<folder>/seed<seed>.mp4`` (``max_episode_steps + 1`` frames: the reset state, then one per
step). Rendering reads the scene and never steps it, so the evaluation's numbers do not change
(``tests/test_watch.py`` compares them with and without).

A run's videos: ``<run_dir>/videos/step_<n>/<condition>/seed<seed>.mp4``, with ``episodes.json`` beside them (each
video's seed and its episode's outcome, from the same evaluation as the result file).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence

import gymnasium as gym

PARTIAL = ".partial"


class EpisodeRecorder(gym.Wrapper):
    """One evaluation env inside ManiSkill's ``RecordEpisode`` (video only), recording the episodes whose reset seed
    is in the set given by :meth:`set_capture`; every other episode (the SAME_STEP autoreset's included) is not
    rendered. ``inner``: a further wrapper applied first (the learned placement's)."""

    def __init__(self, env: gym.Env, inner: Optional[Callable[[gym.Env], gym.Env]] = None):
        from mani_skill.utils.wrappers.record import RecordEpisode

        if inner is not None:
            env = inner(env)
        self._recording = False
        self._seed: Optional[int] = None
        self._folder: Optional[Path] = None
        self._seeds: frozenset[int] = frozenset()
        # save_on_reset=False: this wrapper decides when a video ends (at the next reset) and what it is named
        rec = RecordEpisode(env, output_dir=str(Path.cwd()), save_trajectory=False, save_video=True,
                            save_on_reset=False, save_video_trigger=lambda _steps: self._recording,
                            video_fps=max(1, round(env.unwrapped.control_freq)))  # one frame per control step: real time
        super().__init__(rec)
        self.rec = rec

    def set_capture(self, folder: Optional[str], seeds: Sequence[int]) -> None:
        """Record the following episodes reset with one of ``seeds`` into ``folder`` (``None``: record none)."""
        self._flush()
        self._folder = None if folder is None else Path(folder)
        self._seeds = frozenset(int(s) for s in seeds) if folder is not None else frozenset()

    def reset(self, *, seed=None, options=None):
        self._flush()
        self._recording = seed is not None and int(seed) in self._seeds
        self._seed = int(seed) if self._recording else None
        if self._recording:
            self._folder.mkdir(parents=True, exist_ok=True)
            self.rec.output_dir = self._folder
        return self.env.reset(seed=seed, options=options)

    def _flush(self) -> None:
        if self._seed is not None:
            self.rec.flush_video(name=f"seed{self._seed}")
        self.rec.render_images, self.rec._video_steps = [], 0
        self._recording, self._seed = False, None

    def close(self):
        self._flush()
        return super().close()


class RecorderWrapper:
    """The picklable ``env_wrapper`` of a recording evaluation (it runs in each CPU worker)."""

    def __init__(self, inner: Optional[Callable[[gym.Env], gym.Env]] = None):
        self.inner = inner

    def __call__(self, env: gym.Env) -> gym.Env:
        return EpisodeRecorder(env, self.inner)


def capture(evaluator, folder: Optional[Path], seeds: Iterable[int]) -> None:
    """Tell every env of a recording ``evaluator`` which episodes of its next run to record, into ``folder``."""
    if not getattr(evaluator, "record_video", False):
        raise ValueError("this Evaluator was not made with record_video=True")
    evaluator.envs.env.call("set_capture", None if folder is None else str(folder), [int(s) for s in seeds])


# --------------------------------------------------------------------------------------------- #
# Arguments (checked before any env starts)
# --------------------------------------------------------------------------------------------- #
def check_render_backend() -> None:
    """That a video can be rendered and written here: SAPIEN finds a Vulkan device (a GPU's, or Mesa's lavapipe for
    the CPU render backend) and imageio finds its ffmpeg. A ``ValueError`` saying which is missing."""
    from fixture_bench.scene.vulkan_check import probe

    ok, detail = probe()
    if not ok:
        raise ValueError(f"--capture-video needs a render backend that works, and SAPIEN found none ({detail}): a GPU "
                         "driver, or Mesa lavapipe >= 24.3 for render_backend='cpu' (see docs/gpu.md)")
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as e:  # ImportError, or RuntimeError when it finds no binary
        raise ValueError(f"--capture-video writes mp4s with imageio's ffmpeg, which is missing ({e}): "
                         "pip install 'imageio[ffmpeg]'") from None


def check_capture_episodes(capture_video: bool, steps: Sequence[int], episodes: int, evaluation_episodes: int) -> None:
    """``--capture-video-episodes`` is 1 .. the profile's ``evaluation_episodes`` (the videos are of evaluated
    episodes); the capture options given without ``--capture-video`` are an error, not ignored."""
    from fixture_bench.harness.train import check_count

    if not capture_video:
        if tuple(steps) or episodes != 1:
            raise ValueError("--capture-video-steps / --capture-video-episodes given without --capture-video")
        return
    check_count("capture_video_episodes", episodes)
    if episodes > evaluation_episodes:
        raise ValueError(f"--capture-video-episodes={episodes} is more than the profile's {evaluation_episodes} "
                         "evaluation episodes (the videos are of evaluated episodes)")


def capture_steps(steps: Sequence[int], evaluated: Sequence[int]) -> tuple[int, ...]:
    """The checkpoint steps to record: ``steps``, each one of the ``evaluated`` ones; none given, the first and the
    last evaluated (the policy before and after learning)."""
    steps = tuple(steps)
    bad = [s for s in steps if isinstance(s, bool) or not isinstance(s, int) or s not in evaluated]
    if bad:
        raise ValueError(f"--capture-video-steps {bad} are not checkpoints this evaluation evaluates; allowed: "
                         f"{list(evaluated)}")
    if len(set(steps)) != len(steps):
        raise ValueError(f"--capture-video-steps {list(steps)} names a step twice")
    return tuple(sorted(steps)) if steps else tuple(sorted({evaluated[0], evaluated[-1]}))


def check_videos_free(run_dir: Path, steps: Iterable[int], overwrite: bool) -> None:
    """No earlier videos of these steps are replaced silently: they are an error unless ``overwrite``."""
    taken = [str(video_dir(run_dir, s)) for s in steps if video_dir(run_dir, s).exists()]
    if taken and not overwrite:
        raise ValueError(f"videos already exist in {', '.join(taken)}; pass --overwrite to replace them")


def expected_checkpoints(total_steps: int, interval: int, num_envs: int) -> tuple[int, ...]:
    """The steps a learner checkpoints at (``runlog.crossed`` of the interval, and the last step), with ``num_envs``
    env steps per loop step: what ``--capture-video-steps`` may name before training has made any."""
    out, step = [], 0
    while step < total_steps:
        prev, step = step, step + num_envs
        if step // interval > prev // interval or step >= total_steps:
            out.append(step)
    return tuple(out)


def video_dir(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / "videos" / f"step_{int(step)}"


def finish_videos(partial: Path, final: Path, row: dict, seeds: Sequence[int]) -> Path:
    """Move a step's finished videos from ``partial`` to ``final`` (replacing an earlier one, which
    :func:`check_videos_free` allowed) with ``episodes.json``: each video's seed and its episode's outcome in
    ``row`` (the curve row of the same evaluation). A missing video is an error."""
    from fixture_bench.io import atomic_write_json

    entries = []
    for i, seed in enumerate(seeds):
        f = partial / f"seed{seed}.mp4"
        if not f.is_file():
            raise RuntimeError(f"the recording of evaluation episode seed {seed} is missing ({f})")
        entries.append({"file": f.name, "seed": int(seed), "episode": i,
                        "success_once": row["episode_success_once"][i], "success_at_end": row["episode_success_at_end"][i]})
    atomic_write_json(partial / "episodes.json", {"step": row["step"], "episodes": entries})
    if final.exists():
        shutil.rmtree(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    partial.rename(final)
    return final
