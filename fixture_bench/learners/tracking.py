"""``--track``: a training run logged to Weights & Biases, beside its TensorBoard log (the optional extra
``pip install 'fixture-bench[track]'``).

The W&B run lives inside the training run's folder (``<run_dir>/wandb/``); its id is kept in
``<run_dir>/wandb_run_id``, so ``--resume`` and a later ``fixture-bench evaluate --track`` continue the same W&B run.
It gets the same scalars as TensorBoard, each at its env step (W&B's x-axis ``global_step``): ``train/*`` from
:meth:`fixture_bench.learners.runlog.Run.log` and ``eval/*`` from :func:`fixture_bench.learners.runlog.write_eval_scalars`;
with ``--capture-video`` also the videos (``video/<condition>/seed<seed>``); its config holds the harness's options,
the learner's config, the task card and the commit.

Only the harness opens a tracker (:func:`tracking`); the learners' code reaches it through :func:`active`, so a run
without ``--track`` never imports wandb. The outer loop (``fixture_bench.outer.driver``) opens one on its run folder
with its own axes (rounds, not env steps) and :func:`paused` keeps its in-process inner loops off it.
"""

from __future__ import annotations

import contextlib
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Optional

WANDB_MODES = ("online", "offline", "disabled")
DEFAULT_MODE = "offline"
"""Offline by default: a run here takes hours, often on a machine without network or a W&B login; offline never
fails or stalls a run at its start or midway and keeps everything in the run folder (``wandb sync`` uploads it
later). ``--wandb-mode online`` streams it live (after ``wandb login``)."""
DEFAULT_PROJECT = "fixture-bench"
EXTRA = "track"
ID_FILE = "wandb_run_id"
_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")
TRAINING_AXES = {"global_step": ("train/*", "eval/*", "video/*")}
"""A training run's step metric (env steps, TensorBoard's step) and the keys plotted against it."""


@dataclass
class TrackSettings:
    """Where a tracked run goes, and the harness's part of its config."""

    project: str = DEFAULT_PROJECT
    entity: Optional[str] = None
    mode: str = DEFAULT_MODE
    config: dict = field(default_factory=dict)


def check_track_args(track: bool, project: str, entity: Optional[str], mode: str,
                     config: Optional[dict] = None) -> Optional[TrackSettings]:
    """The ``--track`` options, checked before any work starts: ``None`` without ``--track`` (W&B options given
    without it are an error, not silently ignored); with it, wandb must be importable."""
    if mode not in WANDB_MODES:
        raise ValueError(f"--wandb-mode={mode!r} is not allowed; allowed: {', '.join(WANDB_MODES)}")
    for flag, value in (("--wandb-project", project), ("--wandb-entity", entity)):
        if value is not None and not (isinstance(value, str) and _NAME_OK.match(value)):
            raise ValueError(f"{flag}={value!r} is not allowed; it must be 1-128 letters, digits, '_', '.' or '-', "
                             "starting with a letter or digit")
    if not track:
        given = [f for f, v, d in (("--wandb-project", project, DEFAULT_PROJECT), ("--wandb-entity", entity, None),
                                   ("--wandb-mode", mode, DEFAULT_MODE)) if v != d]
        if given:
            raise ValueError(f"{', '.join(given)} given without --track: add --track to log the run to W&B")
        return None
    try:
        import wandb  # noqa: F401
    except ImportError as e:
        raise ValueError(f"--track needs the wandb package, which is not installed ({e}): "
                         f"pip install 'fixture-bench[{EXTRA}]'") from None
    return TrackSettings(project=project, entity=entity, mode=mode, config=dict(config or {}))


class Tracker:
    """One W&B run, opened on the training run's folder when that folder is known (:meth:`attach`)."""

    def __init__(self, settings: TrackSettings):
        self.settings = settings
        self.run = None
        self.run_dir: Optional[Path] = None

    def attach(self, run_dir: Path | str, learner_config: Optional[dict] = None, *,
               axes: dict[str, tuple[str, ...]] = TRAINING_AXES) -> None:
        """Open (or, for the same folder, keep) the W&B run of ``run_dir``: its folder ``run_dir/wandb``, its id
        the one the folder recorded (a resumed run continues its W&B run). ``axes``: each step metric and the keys
        plotted against it (a training run's env steps; an outer run's rounds)."""
        import wandb

        from fixture_bench.io import atomic_write_text

        run_dir = Path(run_dir).resolve()
        if self.run is not None:
            if run_dir != self.run_dir:
                raise RuntimeError(f"this tracker logs {self.run_dir}; {run_dir} is another training run")
            return
        id_file = run_dir / ID_FILE
        run_id = id_file.read_text().strip() if id_file.is_file() else _new_run_id()
        s = self.settings
        config = dict(s.config) if learner_config is None else {**s.config, "learner": learner_config}
        self.run = wandb.init(project=s.project, entity=s.entity, mode=s.mode, dir=str(run_dir), id=run_id,
                              resume="allow", name=run_dir.name, config=config, settings=wandb.Settings(console="off"))
        self.run_dir = run_dir
        if not id_file.is_file():
            atomic_write_text(id_file, run_id + "\n")
        # each key against its own step (env steps for train/* and eval/*): eval/* arrive after training, at earlier steps
        for axis, prefixes in axes.items():
            self.run.define_metric(axis)
            for prefix in prefixes:
                self.run.define_metric(prefix, step_metric=axis)
        where = Path(self.run.dir).parent
        hint = f"; upload it with: wandb sync {where}" if s.mode == "offline" else ""
        print(f"[track] W&B run {run_id} ({s.mode}, project {s.project}) in {where}{hint}", flush=True)

    def log(self, scalars: dict[str, Any], step: int, axis: str = "global_step") -> None:
        """``scalars`` (already prefixed ``train/`` or ``eval/``) at env step ``step`` (or at ``step`` of another
        ``axis`` of :meth:`attach`); non-numbers and non-finite values (TensorBoard's gaps) are left out."""
        if self.run is None:
            return
        row = {k: float(v) for k, v in scalars.items()
               if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))}
        if row:
            self.run.log({**row, axis: int(step)})

    def set_summary(self, values: dict[str, Any]) -> None:
        """The W&B run's summary (its table row): ``values``' numbers (an outer run's ``summary``)."""
        if self.run is None:
            return
        for k, v in values.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v)):
                self.run.summary[k] = float(v)

    def log_video(self, key: str, path: Path | str, step: int) -> None:
        """An mp4 of ``--capture-video`` (``video/<condition>/seed<seed>``) at env step ``step``."""
        import wandb

        if self.run is not None:
            self.run.log({key: wandb.Video(str(path), format="mp4"), "global_step": int(step)})

    def finish(self, exit_code: int = 0) -> None:
        if self.run is not None:
            self.run.finish(exit_code=exit_code)
            self.run = None


def _new_run_id() -> str:
    """A W&B run id (8 lowercase letters and digits, as W&B's own)."""
    import secrets
    import string

    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


_active: Optional[Tracker] = None


def active() -> Optional[Tracker]:
    """The tracker of the run in progress (``None`` without ``--track``)."""
    return _active


@contextlib.contextmanager
def paused() -> Iterator[None]:
    """No tracker :func:`active` inside the block: an outer run's in-process inner-loop training (a temporary run
    folder per round, not the outer run's W&B run) must not attach to it."""
    global _active
    previous, _active = _active, None
    try:
        yield
    finally:
        _active = previous


@contextlib.contextmanager
def tracking(settings: Optional[TrackSettings]) -> Iterator[Optional[Tracker]]:
    """Make a tracker :func:`active` for the block (nothing without ``settings``); the W&B run ends with it, marked
    failed (exit code 1) when the block raised."""
    global _active
    if settings is None:
        yield None
        return
    tracker, previous = Tracker(settings), _active
    _active = tracker
    code = 1
    try:
        yield tracker
        code = 0
    finally:
        _active = previous
        try:
            tracker.finish(code)
        except Exception as e:  # a failed upload must not hide the run's own outcome
            print(f"[track] W&B run did not finish cleanly: {e}", file=sys.stderr, flush=True)


def read_offline_run(path: Path | str) -> dict:
    """What an offline W&B run holds, read back from its ``.wandb`` file (``path``: the file or its
    ``offline-run-*`` folder) without uploading it: ``{"id", "project", "config", "history", "summary", "exit_code"}``,
    ``history`` one dict per logged row, ``summary`` the values set in the run's summary (:meth:`Tracker.set_summary`),
    ``exit_code`` the one the run finished with (``None`` if it never finished). The file is W&B's LevelDB-style log of its own protobuf records (``wandb.proto``, wandb 0.32): a
    7-byte header (``:W&B``, magic, version), then 32 KiB blocks of chunks, each a 7-byte header (CRC32C, length,
    type: full / first / middle / last) and its bytes."""
    import json
    import struct

    from wandb.proto import wandb_internal_pb2

    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("run-*.wandb"))
        if len(files) != 1:
            raise ValueError(f"{path} holds {len(files)} run-*.wandb files, not one")
        path = files[0]
    data = path.read_bytes()
    if data[:4] != b":W&B":
        raise ValueError(f"{path} is not a .wandb file")
    records, pos, block, pending = [], 7, 32768, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a chunk header is padding
            pos += block - pos % block
            continue
        _crc, n, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0 and n == 0:
            break
        chunk, pos = data[pos + 7:pos + 7 + n], pos + 7 + n
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            records.append(wandb_internal_pb2.Record.FromString(pending))
            pending = b""

    def items(update) -> dict:
        # a key with a "/" ("train/x") is stored as its nested parts
        return {(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in update}

    out: dict = {"id": None, "project": None, "config": {}, "history": [], "summary": {}, "exit_code": None}
    for r in records:
        kind = r.WhichOneof("record_type")
        if kind == "run":
            out.update(id=r.run.run_id, project=r.run.project)
            out["config"].update(items(r.run.config.update))
        elif kind == "config":
            out["config"].update(items(r.config.update))
        elif kind == "history":
            out["history"].append(items(r.history.item))
        elif kind == "summary":
            out["summary"].update(items(r.summary.update))
        elif kind == "exit":
            out["exit_code"] = r.exit.exit_code
    return out


def harness_config(cfg: Any, card: Any) -> dict:
    """The tracked run's config besides the learner's: the harness options, the task card (name, file, SHA-256 and
    its tables) and the checkout's commit."""
    import dataclasses
    import json
    import tomllib

    from fixture_bench.results.store import card_sha256
    from fixture_bench.results.provenance import git_state
    from fixture_bench.learners.runlog import _json_safe

    options = json.loads(json.dumps(dataclasses.asdict(cfg), default=_json_safe))
    source = Path(card.source)
    git = git_state()
    return {"harness": options,
            "card": {"name": card.name, "env_id": card.env_id, "source": str(source), "sha256": card_sha256(card),
                     "tables": tomllib.loads(source.read_text())},
            "commit": git.get("commit"), "dirty": git.get("dirty")}
