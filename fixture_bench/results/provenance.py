"""Provenance of a result: when, on what machine, from which commit and with which package versions it ran, and
the rule that a number from uncommitted code is no evidence unless told (``--accept-dirty``).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import subprocess
from pathlib import Path
from typing import Any, Optional

SOURCE_ROOT = Path(__file__).resolve().parents[2]
"""The folder above the package: the checkout whose commit a result records (an installed copy has none)."""


def utc_timestamp(now: Optional[_dt.datetime] = None) -> str:
    """``20250131T142501Z``: sortable, and safe in a file name."""
    now = now or _dt.datetime.now(_dt.timezone.utc)
    return now.astimezone(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def package_version(dist: str) -> Optional[str]:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def git_state(repo: Path = SOURCE_ROOT) -> dict:
    """Commit and dirty flag of the checkout this package runs from; ``commit: None`` with the reason when it is
    not a git checkout (an installed copy)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10)
        if commit.returncode != 0:
            return {"commit": None, "dirty": None, "error": commit.stderr.strip()[:200]}
        status = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True, text=True, timeout=10)
        # Untracked code counts (it ran); result files and generated tables under leaderboards/ do not.
        dirty_files = [ln[3:] for ln in status.stdout.splitlines() if not ln[3:].startswith("leaderboards/")]
        return {"commit": commit.stdout.strip(), "dirty": bool(dirty_files), "dirty_files": dirty_files[:50]}
    except (OSError, subprocess.TimeoutExpired) as e:
        return {"commit": None, "dirty": None, "error": f"{type(e).__name__}: {e}"}


_RUN_START_GIT: Optional[dict] = None


def note_run_start() -> dict:
    """Note the checkout's git state as a harness run begins (train, evaluate, removal): the code a run of hours
    evaluates is what it imported then, so a commit made while it runs must not pass as the code that ran
    (:func:`run_git`, which uses the note once)."""
    global _RUN_START_GIT
    _RUN_START_GIT = git_state()
    return _RUN_START_GIT


def run_git(at_write: dict) -> dict:
    """A result's ``commit`` and ``dirty``: the code that ran, i.e. the state :func:`note_process_start` saw when the
    run began, dirty if it was dirty then or is now; ``commit_at_write`` is added when a commit was made while it
    ran. Without a noted start (a library call outside the harness), the write-time state. The note is used up:
    a later result of the same process never takes an earlier run's start."""
    global _RUN_START_GIT
    start, _RUN_START_GIT = _RUN_START_GIT, None
    if not start or not start.get("commit") or not at_write.get("commit"):
        return {"commit": at_write.get("commit"), "dirty": at_write.get("dirty")}
    out = {"commit": start["commit"], "dirty": bool(start.get("dirty") or at_write.get("dirty"))}
    if start["commit"] != at_write["commit"]:
        out["commit_at_write"] = at_write["commit"]
    if start.get("dirty") and not at_write.get("dirty"):
        out["dirty_files_at_start"] = start.get("dirty_files", [])
    return out


def describe_machine() -> dict:
    """CPU, cores, memory, GPU (if torch sees one), load, library versions and the git state."""
    info: dict[str, Any] = {
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        # Other users of the machine make timings noisy; the load when the run started says how much.
        "load_avg_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        info["memory_gib"] = round(pages / 2**30, 1)
    except (ValueError, OSError):
        info["memory_gib"] = None
    import torch

    info["torch_threads"] = torch.get_num_threads()
    if torch.cuda.is_available():
        p = torch.cuda.get_device_properties(0)
        info["gpu"] = {"name": p.name, "memory_gib": round(p.total_memory / 2**30, 1), "count": torch.cuda.device_count(),
                       "cuda": torch.version.cuda}
    else:
        info["gpu"] = None
    info["versions"] = {d: package_version(d) for d in ("sapien", "mani-skill", "torch", "numpy", "gymnasium", "fixture-bench")}
    info["git"] = git_state()
    return info


def host_kind(machine: dict) -> str:
    """A short name for the kind of machine, for file names: ``cpu-2core`` or the GPU's name."""
    if machine.get("gpu"):
        return re.sub(r"[^a-z0-9]+", "-", machine["gpu"]["name"].lower()).strip("-")
    return f"cpu-{machine.get('cpu_affinity') or machine.get('cpu_count')}core"



_version = package_version  # the name before the structure move (docs/moves.md)


DIRTY_ACCEPTED = "dirty, accepted"
"""How a table marks a row whose result ran from a checkout with uncommitted code, kept with ``--accept-dirty``."""


def result_git(obj: dict) -> dict:
    """The git state a result file recorded: ``machine.git`` (benchmark results) or the harness result's
    ``provenance`` (commit, dirty, and the dirty files from its ``machine.git``); ``{}`` if it recorded none."""
    prov = obj.get("provenance")
    if isinstance(prov, dict) and "dirty" in prov:
        files = ((prov.get("machine") or {}).get("git") or {}).get("dirty_files")
        files = prov.get("dirty_files_at_start") or files  # began from uncommitted code, committed before the write
        return {"commit": prov.get("commit"), "dirty": prov.get("dirty"), "dirty_files": files or []}
    return (obj.get("machine") or {}).get("git") or {}


def commit_label(git: dict, digits: int = 8) -> str:
    """A table's commit cell: the short hash, ``(dirty, accepted)`` after it if the run's code was uncommitted
    (``refuse_dirty`` let it through), ``unknown`` without a commit."""
    c = git.get("commit")
    if not c:
        return "unknown"
    return c[:digits] + (f" ({DIRTY_ACCEPTED})" if git.get("dirty") else "")


def refuse_dirty(results: list[tuple[Path, dict]], accept_dirty: bool, command: str) -> list[tuple[Path, dict]]:
    """The results unchanged unless one ran from a dirty checkout and ``accept_dirty`` is false: then ``ValueError``
    naming every such file and its uncommitted files. A number from code nobody can check out is no evidence, so a
    table shows it only when told to, and marks it."""
    if not isinstance(accept_dirty, bool):
        raise TypeError(f"accept_dirty must be a bool, got {accept_dirty!r}")
    dirty = [(p, result_git(o)) for p, o in results if result_git(o).get("dirty")]
    if dirty and not accept_dirty:
        listed = "; ".join(f"{p} (uncommitted: {', '.join(g.get('dirty_files') or []) or '?'})" for p, g in dirty)
        raise ValueError(f"{len(dirty)} result file(s) ran from a checkout with uncommitted code: {listed}. Rerun them "
                         f"at a clean commit, or pass --accept-dirty to `{command}` to keep them, marked "
                         f"'{DIRTY_ACCEPTED}'")
    return results

