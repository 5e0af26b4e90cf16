"""Result files and the leaderboard tables generated from them.

A benchmark writes one JSON result file per run under ``leaderboards/results/<kind>/``; the markdown tables in
``leaderboards/<kind>.md`` are generated from all of them and never edited by hand:

    python -m fixture_bench.leaderboard_io throughput     # or: robustness

Rules kept here, once: a result file is written atomically (a temporary file in the same folder, then a
hard link to the final name, which fails instead of replacing an existing file), and an existing result is
never overwritten (``write_result`` picks a new timestamped name instead). Only run *checkpoints* (partial
progress of a resumable run) are replaced in place, and only when the caller says so.

Pure JSON and markdown: this module imports no simulator, so rendering a table is instant.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import numbers
import os
import platform
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal, Optional

import tyro

RESULT_KINDS = ("throughput", "robustness")
SCHEMAS = {"throughput": "fixture_bench.throughput/1", "robustness": "fixture_bench.robustness/1"}
REQUIRED_KEYS = {
    "throughput": ("schema", "kind", "date_utc", "wall_time_s", "config", "machine", "variants", "runs", "summary",
                   "reference_for_ratio", "target_ratio"),
    "robustness": ("schema", "kind", "date_utc", "wall_time_s", "config", "machine", "episodes_done", "conditions",
                   "checks", "passed", "violations", "memory"),
}
REPO_ROOT = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------------------------- #
# Writing
# --------------------------------------------------------------------------------------------- #
def _json_default(obj):
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):  # numpy / torch scalars and arrays
        return obj.tolist()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__} {obj!r}")


def atomic_write_bytes(path: Path | str, data: bytes, *, overwrite: bool = False, what: str = "file") -> Path:
    """Write ``data`` to ``path`` atomically: readers see the old file or the whole new one, never half (a
    temporary file beside it, fsync'd, then put in place).

    ``overwrite=False`` (results): fails with ``FileExistsError`` naming the ``what`` if ``path`` exists, also when
    another process creates it at the same moment (the final step is a hard link, which never replaces).
    ``overwrite=True`` (checkpoints, derived files): ``os.replace``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise FileExistsError(f"refusing to overwrite the existing {what} {path}") from None
            os.unlink(tmp)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: Path | str, text: str, *, overwrite: bool = False, what: str = "file") -> Path:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"), overwrite=overwrite, what=what)


def atomic_write_json(path: Path | str, obj: Any, *, overwrite: bool = False) -> Path:
    """``obj`` as JSON (NaN refused), written by :func:`atomic_write_bytes`; ``overwrite=False`` for results."""
    text = json.dumps(obj, indent=2, sort_keys=False, default=_json_default, allow_nan=False) + "\n"
    return atomic_write_text(path, text, overwrite=overwrite, what="result file")

def utc_timestamp(now: Optional[_dt.datetime] = None) -> str:
    """``20250131T142501Z``: sortable, and safe in a file name."""
    now = now or _dt.datetime.now(_dt.timezone.utc)
    return now.astimezone(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def write_result(results_dir: Path | str, host_kind: str, obj: dict, now: Optional[_dt.datetime] = None) -> Path:
    """Write a result as ``<results_dir>/<UTC timestamp>_<host_kind>.json``. If that name is taken (two runs in
    the same second), a suffix ``-2``, ``-3``, ... makes a new name: an existing result is never replaced."""
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", host_kind):
        raise ValueError(f"host_kind {host_kind!r} must be letters, digits, '_', '.', '-' (it goes in a file name)")
    results_dir = Path(results_dir)
    stem = f"{utc_timestamp(now)}_{host_kind}"
    for k in range(1, 1000):
        path = results_dir / (f"{stem}.json" if k == 1 else f"{stem}-{k}.json")
        try:
            return atomic_write_json(path, obj, overwrite=False)
        except FileExistsError:
            continue
    raise FileExistsError(f"999 result files named {stem}*.json already exist in {results_dir}")


# --------------------------------------------------------------------------------------------- #
# Names and folders taken from the user
# --------------------------------------------------------------------------------------------- #
def safe_name(value: Any, what: str) -> str:
    """``value`` if it can be one component of a path (a file or folder name): a non-empty string without a path
    separator, ``..``, NUL or another control character. ``TypeError``/``ValueError`` naming ``what`` otherwise."""
    if not isinstance(value, str):
        raise TypeError(f"{what} must be a string (it names a file or folder), got {type(value).__name__} {value!r}")
    seps = {"/", "\\"} | ({os.altsep} if os.altsep else set())
    problem = ("it is empty" if not value
               else "it holds a path separator" if any(c in seps for c in value)
               else "it holds a NUL or control character" if any(ord(c) < 32 or ord(c) == 127 for c in value)
               else "it is '.' or holds '..'" if value == "." or ".." in value
               else None)
    if problem:
        raise ValueError(f"{what}={value!r} cannot name a file or folder: {problem} (allowed: one plain name, "
                         "no '/', '\\', '..', NUL or control characters)")
    return value


def path_inside(folder: Path | str, *names: str, what: str = "name") -> Path:
    """``folder / names[0] / names[1] ...``, each name checked by :func:`safe_name`, and refused (``ValueError``) if
    the resolved path (symbolic links followed) does not lie inside the resolved ``folder``."""
    if not names:
        raise ValueError(f"path_inside({str(folder)!r}) needs at least one name")
    for n in names:
        safe_name(n, what)
    path = Path(folder).joinpath(*names)
    base, resolved = Path(folder).resolve(), path.resolve()
    if resolved == base or not resolved.is_relative_to(base):
        raise ValueError(f"{what} {'/'.join(names)!r} resolves to {resolved}, outside the chosen folder {base}")
    return path


def check_out_dir(path: Path | str, what: str = "--out-dir") -> Path:
    """Refuse (``ValueError``) an output folder that is a file, lies under a file, or cannot be created or written
    there, before any work; it is not created here: a run that fails its later checks leaves nothing behind."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is a file, not a folder")
    existing = path
    while not existing.exists():  # the nearest ancestor that exists decides whether the folder can be made
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise ValueError(f"{what} {path} cannot be created: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {path} cannot be {'written' if existing == path else 'created'}: "
                         f"{existing} is not writable")
    return path


def check_results_folder(folder: Path | str, pattern: str = "*.json", what: str = "results folder") -> list[Path]:
    """The files matching ``pattern`` in ``folder``; a missing folder, or one without any, is a ``ValueError``
    (a typo in ``--results-dir`` must not regenerate every table as empty)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{what} {folder} does not exist (or is not a folder); nothing was regenerated, every "
                         "existing table is left as it was")
    files = sorted(p for p in folder.glob(pattern) if p.is_file())
    if not files:
        raise ValueError(f"{what} {folder} holds no result files ({pattern}); nothing was regenerated, every "
                         "existing table is left as it was")
    return files


# --------------------------------------------------------------------------------------------- #
# Typed fields of result files
# --------------------------------------------------------------------------------------------- #
def field_of(obj: Any, field: str, source: str) -> Any:
    """``obj["a"]["b"]`` for ``field="a.b"``; ``ValueError`` naming the file and the field when a level is missing."""
    cur = obj
    for part in field.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise ValueError(f"{source}: missing field {field!r}")
        cur = cur[part]
    return cur


def check_int(value: Any, field: str, source: str, minimum: Optional[int] = 0, maximum: Optional[int] = None) -> int:
    """An integer (not a bool) in ``[minimum, maximum]``; ``ValueError`` naming the file, the field and the value."""
    lo = "" if minimum is None else f" >= {minimum}"
    hi = "" if maximum is None else f" <= {maximum}"
    # numbers.Integral: a result is also checked in memory, before it is written, where a step may be a numpy int
    if (isinstance(value, bool) or not isinstance(value, numbers.Integral) or (minimum is not None and value < minimum)
            or (maximum is not None and value > maximum)):
        raise ValueError(f"{source}: {field}={value!r} must be an integer{lo}{' and' if lo and hi else ''}{hi}")
    return value


def check_number(value: Any, field: str, source: str, minimum: Optional[float] = None,
                 maximum: Optional[float] = None, none_ok: bool = False) -> Optional[float]:
    """A finite number (not a bool) in ``[minimum, maximum]``, or None where ``none_ok``; ``ValueError`` naming the
    file, the field and the value."""
    if value is None and none_ok:
        return None
    rng = (f" in [{minimum}, {maximum}]" if minimum is not None and maximum is not None
           else f" >= {minimum}" if minimum is not None else f" <= {maximum}" if maximum is not None else "")
    if (isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value)
            or (minimum is not None and value < minimum) or (maximum is not None and value > maximum)):
        raise ValueError(f"{source}: {field}={value!r} must be a finite number{rng}{' or null' if none_ok else ''}")
    return value


def check_rate(value: Any, field: str, source: str, none_ok: bool = False) -> Optional[float]:
    """A rate: a number in [0, 1] (or None where ``none_ok``)."""
    return check_number(value, field, source, 0.0, 1.0, none_ok)


def check_type(value: Any, field: str, source: str, types: type | tuple[type, ...]) -> Any:
    """``value`` if it is an instance of ``types`` (a bool is not an int here); ``ValueError`` naming the file, the
    field and the value otherwise."""
    types = types if isinstance(types, tuple) else (types,)
    if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
        names = " or ".join({dict: "an object", list: "a list", str: "a string", bool: "true/false",
                             type(None): "null"}.get(t, t.__name__) for t in types)
        raise ValueError(f"{source}: {field}={value!r} must be {names}")
    return value


# --------------------------------------------------------------------------------------------- #
# Describing the machine and the code
# --------------------------------------------------------------------------------------------- #
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> Optional[str]:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def git_state(repo: Path = REPO_ROOT) -> dict:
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
    info["versions"] = {d: _version(d) for d in ("sapien", "mani-skill", "torch", "numpy", "gymnasium", "fixture-bench")}
    info["git"] = git_state()
    return info


def host_kind(machine: dict) -> str:
    """A short name for the kind of machine, for file names: ``cpu-2core`` or the GPU's name."""
    if machine.get("gpu"):
        return re.sub(r"[^a-z0-9]+", "-", machine["gpu"]["name"].lower()).strip("-")
    return f"cpu-{machine.get('cpu_affinity') or machine.get('cpu_count')}core"


# --------------------------------------------------------------------------------------------- #
# Reading and validating
# --------------------------------------------------------------------------------------------- #
def validate_result(obj: Any, kind: str, source: str = "result") -> dict:
    """Check a result's schema tag and top-level keys; ``ValueError`` naming the file and what is wrong."""
    if kind not in RESULT_KINDS:
        raise ValueError(f"unknown result kind {kind!r}; allowed: {', '.join(RESULT_KINDS)}")
    if not isinstance(obj, dict):
        raise ValueError(f"{source}: a result must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in REQUIRED_KEYS[kind] if k not in obj]
    if missing:
        raise ValueError(f"{source}: missing key(s) {missing} of a {kind} result")
    if obj["schema"] != SCHEMAS[kind]:
        raise ValueError(f"{source}: schema {obj['schema']!r}, expected {SCHEMAS[kind]!r}")
    if obj["kind"] != kind:
        raise ValueError(f"{source}: kind {obj['kind']!r}, expected {kind!r}")
    check_type(obj["date_utc"], "date_utc", source, str)
    check_number(obj["wall_time_s"], "wall_time_s", source, minimum=0.0)
    for k in ("config", "machine"):
        check_type(obj[k], k, source, dict)
    if kind == "throughput":
        check_type(obj["variants"], "variants", source, dict)
        check_type(obj["runs"], "runs", source, list)
        check_type(obj["reference_for_ratio"], "reference_for_ratio", source, str)
        check_number(obj["target_ratio"], "target_ratio", source, minimum=0.0)
        for i, row in enumerate(check_type(obj["summary"], "summary", source, list)):
            f = f"summary[{i}]"
            check_type(row, f, source, dict)
            check_int(field_of(row, "num_envs", f"{source}: {f}"), f"{f}.num_envs", source, minimum=1)
            check_type(field_of(row, "resets", f"{source}: {f}"), f"{f}.resets", source, bool)
            for table in ("median_steps_per_s", "ratios"):
                for name, v in check_type(field_of(row, table, f"{source}: {f}"), f"{f}.{table}", source, dict).items():
                    check_number(v, f"{f}.{table}.{name}", source, minimum=0.0, none_ok=True)
            if "impedance_ratios" in row:  # only runs with bench's --impedance variant
                for name, v in check_type(row["impedance_ratios"], f"{f}.impedance_ratios", source, dict).items():
                    check_number(v, f"{f}.impedance_ratios.{name}", source, minimum=0.0, none_ok=True)
    else:
        check_int(obj["episodes_done"], "episodes_done", source)
        check_type(obj["conditions"], "conditions", source, list)
        check_type(obj["passed"], "passed", source, bool)
        check_type(obj["violations"], "violations", source, list)
        check_type(obj["memory"], "memory", source, dict)
        check_number(obj["memory"].get("growth_fraction"), "memory.growth_fraction", source, none_ok=True)
        for name, c in check_type(obj["checks"], "checks", source, dict).items():
            check_int(field_of(c, "count", f"{source}: checks.{name}"), f"checks.{name}.count", source,
                      maximum=obj["episodes_done"])
    return obj


def read_json(path: Path | str) -> Any:
    """A result file's JSON; ``ValueError`` naming the file when it is not UTF-8 JSON (a binary or truncated file)."""
    path = Path(path)
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start}); a result file is JSON") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def load_results(results_dir: Path | str, kind: str) -> list[tuple[Path, dict]]:
    """All ``*.json`` results of one kind in ``results_dir`` (not its subfolders: checkpoints live in
    ``partial/``), oldest first. A malformed file raises: a table must not silently drop a run."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        return []
    out = []
    for p in sorted(results_dir.glob("*.json")):
        out.append((p, validate_result(read_json(p), kind, str(p))))
    out.sort(key=lambda t: (t[1]["date_utc"], t[0].name))
    return out


# --------------------------------------------------------------------------------------------- #
# Markdown
# --------------------------------------------------------------------------------------------- #
def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v).replace("|", "\\|")


def markdown_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A GitHub markdown table; cells are formatted with ``_fmt`` (3 significant digits, ``–`` for None)."""
    for r in rows:
        if len(r) != len(headers):
            raise ValueError(f"row {r!r} has {len(r)} cells, the table has {len(headers)} columns")
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _machine_cell(m: dict) -> str:
    gpu = m.get("gpu")
    cores = m.get("cpu_affinity") or m.get("cpu_count")
    s = f"{m.get('cpu_model', '?')}, {cores} cores"
    if gpu:
        s = f"{gpu['name']}; " + s
    load = m.get("load_avg_1_5_15")
    if load:
        s += f", load {load[0]:.1f}"
    return s


DIRTY_ACCEPTED = "dirty, accepted"
"""How a table marks a row whose result ran from a checkout with uncommitted code, kept with ``--accept-dirty``."""


def result_git(obj: dict) -> dict:
    """The git state a result file recorded: ``machine.git`` (benchmark results) or the harness result's
    ``provenance`` (commit, dirty, and the dirty files from its ``machine.git``); ``{}`` if it recorded none."""
    prov = obj.get("provenance")
    if isinstance(prov, dict) and "dirty" in prov:
        files = ((prov.get("machine") or {}).get("git") or {}).get("dirty_files")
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


def _commit_cell(m: dict) -> str:
    return commit_label(m.get("git") or {})


def _throughput_rows(results: list[tuple[Path, dict]]) -> tuple[list[str], list[list[Any]], list[str], list[list[Any]]]:
    h_resets = ["date (UTC)", "machine", "commit", "backend", "envs", "ours", "ours fixture", "ours steps/s", "PegInsertionSide default",
                "PegInsertionSide reconf=0", "ratio vs default", "ratio vs reconf=0", "meets target", "file"]
    h_free = ["date (UTC)", "machine", "commit", "backend", "envs", "ours", "ours fixture", "ours steps/s", "PegInsertionSide",
              "ratio", "file"]
    with_resets, without = [], []
    for path, r in results:
        m = r["machine"]
        backend = r["config"].get("sim_backend")
        for s in r["summary"]:
            med = s["median_steps_per_s"]
            # results from before env_id was a setting measured the peg task
            base = [r["date_utc"], _machine_cell(m), _commit_cell(m), backend, s["num_envs"],
                    r["config"].get("env_id", "FixturePegInsertion-v1"), r["config"].get("fixture_poses"), med.get("ours")]
            if s["resets"]:
                ratio_ref = s["ratios"].get(r["reference_for_ratio"])
                with_resets.append(base + [med.get("reference_default"), med.get("reference_no_reconfig"),
                                           s["ratios"].get("reference_default"), s["ratios"].get("reference_no_reconfig"),
                                           None if ratio_ref is None else ratio_ref >= r["target_ratio"], path.name])
            else:
                without.append(base + [med.get("reference_default"), s["ratios"].get("reference_default"), path.name])
    return h_resets, with_resets, h_free, without


def _impedance_rows(results: list[tuple[Path, dict]]) -> tuple[list[str], list[list[Any]]]:
    """One row per summary row of the runs that measured bench's opt-in ``ours_impedance`` variant."""
    headers = ["date (UTC)", "machine", "commit", "backend", "envs", "ours", "resets", "IK mode", "IK physics Hz",
               "IK steps/s", "impedance mode", "impedance physics Hz", "impedance steps/s", "impedance / IK",
               "impedance / PegInsertionSide default", "file"]
    rows = []
    for path, r in results:
        imp, ours = r["variants"].get("ours_impedance"), r["variants"].get("ours", {})
        if imp is None:
            continue
        m = r["machine"]
        for s in r["summary"]:
            med, rat = s["median_steps_per_s"], s.get("impedance_ratios", {})
            rows.append([r["date_utc"], _machine_cell(m), _commit_cell(m), r["config"].get("sim_backend"), s["num_envs"],
                         r["config"].get("env_id"), "yes" if s["resets"] else "no", ours.get("control_mode"),
                         ours.get("sim_freq_hz"), med.get("ours"), imp.get("control_mode"), imp.get("sim_freq_hz"),
                         med.get("ours_impedance"), rat.get("ours"), rat.get("reference_default"), path.name])
    return headers, rows


def render_throughput(results: list[tuple[Path, dict]], command: str) -> str:
    h1, r1, h2, r2 = _throughput_rows(results)
    h3, r3 = _impedance_rows(results)
    ref_note = ""
    if results:
        last = results[-1][1]
        ref_note = (f"Ratios are medians of our task's (column *ours*) steps/s over PegInsertionSide-v1's (both measured in "
                    f"the same process, interleaved). The target ({last['target_ratio']}) is checked against "
                    f"`{last['reference_for_ratio']}`: PegInsertionSide-v1 as ManiSkill ships it, which on one CPU env "
                    "reconfigures (rebuilds) its scene on every reset; `reconf=0` is the same task with "
                    "`reconfiguration_freq=0` (no rebuild), the stricter comparison. On the GPU backend (num_envs > 1) "
                    "ManiSkill's default already is reconfiguration_freq=0.\n\n")
    cfg_note = ""
    if results:
        c = results[-1][1]["config"]
        cfg_note = (f"Settings of the latest run: ours `{results[-1][1]['variants']['ours']['kwargs']}`; control steps per "
                    f"measurement {c.get('steps')}, repeats {c.get('repeats')}, reset every {c.get('episode_steps')} "
                    "control steps in the *with resets* table. *ours fixture*: `optimal`, or `random_feasible` (a "
                    "different feasible pose per env, as reset options). steps/s counts control steps of the whole batch "
                    "(multiply by envs for env-steps/s).\n\n")
    return (
        f"<!-- GENERATED by `{command}` from leaderboards/results/throughput/*.json. Do not edit by hand. -->\n"
        f"# Throughput\n\nGenerated by `{command}` from the result files in `leaderboards/results/throughput/`; "
        "do not edit by hand. Produce a new row with `python -m fixture_bench.bench`.\n\n"
        + ref_note + cfg_note
        + "## With resets at the episode length\n\n" + markdown_table(h1, r1)
        + "\n## Without resets\n\n" + markdown_table(h2, r2)
        + "\n## Impedance control mode (opt-in)\n\n"
        "Runs with `python -m fixture_bench.bench --impedance`: ours also under the Cartesian impedance mode of its "
        "action space (`fixture_bench/impedance.py`, `docs/impedance.md`), which no task lists yet, so the env is made with "
        "`allow_unsupported_control_mode=True` (recorded in the result file's `variants`). *impedance / IK*: its median "
        "steps/s over ours' in its default IK mode, measured in the same process, interleaved.\n\n"
        + markdown_table(h3, r3)
    )


def render_robustness(results: list[tuple[Path, dict]], command: str) -> str:
    headers = ["date (UTC)", "machine", "commit", "env", "control mode", "episodes", "conditions", "passed", "non-finite", "out of workspace",
               "too fast", "velocity spikes", "hand too fast", "blocked success", "exceptions", "max peg displacement speed m/s",
               "max reported peg speed m/s", "max speed / bound", "RSS growth", "file"]
    rows = []
    for path, r in results:
        m, ch, mem = r["machine"], r["checks"], r["memory"]
        growth = mem.get("growth_fraction")
        rows.append([
            r["date_utc"], _machine_cell(m), _commit_cell(m), r["config"].get("env_id"),
            r.get("control_mode", "not recorded (the task's default then)"), r["episodes_done"],
            len(r["conditions"]), r["passed"], ch["non_finite"]["count"], ch["out_of_workspace"]["count"],
            ch["too_fast"]["count"], ch["velocity_spike"]["count"], ch["hand_too_fast"]["count"], ch["blocked_success"]["count"],
            ch["exceptions"]["count"], ch["too_fast"].get("max_displacement_speed_m_s"), ch["too_fast"].get("max_speed_m_s"),
            ch["too_fast"].get("max_speed_over_bound"), None if growth is None else f"{100 * growth:+.2f}%", path.name,
        ])
    return (
        f"<!-- GENERATED by `{command}` from leaderboards/results/robustness/*.json. Do not edit by hand. -->\n"
        f"# Robustness\n\nGenerated by `{command}` from the result files in `leaderboards/results/robustness/`; do not "
        "edit by hand. Produce a new row with `python -m fixture_bench.robustness`.\n\n"
        "Random-action episodes over every fixture mode with the potential field off and on (with and without the "
        "physical fixture). A run passes when no observation, reward or info value is NaN/inf, the peg never leaves "
        "the workspace box nor moves faster than the bound (the hand's top speed plus what a fall from the highest "
        "point since the peg left the grasp adds; *too fast* judges its displacement per control step, *velocity spikes* the "
        "velocity PhysX reports, which the TGS solver inflates for a squeezed peg; *hand too fast*: the TCP itself beyond "
        "that speed), no success under the blocking "
        "fixture, nothing raises, and resident memory at the end is within the allowed "
        "growth of memory after the baseline episodes. Check columns count *episodes* with a violation; each result "
        "file lists the first violating step of each.\n\n"
        + markdown_table(headers, rows)
    )


RENDERERS: dict[str, Callable[[list[tuple[Path, dict]], str], str]] = {
    "throughput": render_throughput,
    "robustness": render_robustness,
}


def regenerate_leaderboard(kind: str, results_dir: Path | str, out_md: Path | str, accept_dirty: bool = False) -> Path:
    """Render ``out_md`` from every result in ``results_dir`` (atomically replaced: the table is derived data); a
    result from a dirty checkout raises unless ``accept_dirty`` (``refuse_dirty``)."""
    if kind not in RENDERERS:
        raise ValueError(f"unknown result kind {kind!r}; allowed: {', '.join(RENDERERS)}")
    check_results_folder(results_dir, what=f"{kind} results folder")
    command = f"python -m fixture_bench.leaderboard_io {kind}"
    results = refuse_dirty(load_results(results_dir, kind), accept_dirty, command)
    text = RENDERERS[kind](results, command + (" --accept-dirty" if accept_dirty else ""))
    return atomic_write_text(out_md, text, overwrite=True, what=f"{kind} table")


def regenerate_table_after_run(kind: str, results_dir: Path | str, out_md: Path | str, written: Path | str,
                               accept_dirty: bool) -> Path:
    """``regenerate_leaderboard`` right after a run wrote ``written``: a refusal (a dirty result without
    ``accept_dirty``) says that the run's file is kept and how to rebuild the table once it is accepted."""
    try:
        return regenerate_leaderboard(kind, results_dir, out_md, accept_dirty)
    except ValueError as e:
        raise ValueError(f"the run's result {written} is written; its table {out_md} was not regenerated: {e} "
                         f"(rebuild it later with python -m fixture_bench.leaderboard_io {kind} --accept-dirty)") from None


@dataclass(frozen=True)
class RenderConfig:
    """Regenerate a leaderboard table from its result files."""

    kind: tyro.conf.Positional[Literal["throughput", "robustness"]]
    """Which table."""
    leaderboards_dir: Path = REPO_ROOT / "leaderboards"
    """Folder holding ``<kind>.md`` and ``results/<kind>/``."""
    accept_dirty: bool = False
    """Keep results that ran from a checkout with uncommitted code (marked 'dirty, accepted'); without it they raise."""


def check_leaderboards_dir(path: Path | str) -> Path:
    """The leaderboards folder must exist (the repository's ``leaderboards/``): an installed copy of the package has
    none, and writing results next to site-packages would lose them."""
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"leaderboards folder {path} does not exist; run from a checkout or pass --leaderboards-dir")
    return path


def main(cfg: RenderConfig) -> Path:
    check_leaderboards_dir(cfg.leaderboards_dir)
    out = regenerate_leaderboard(cfg.kind, cfg.leaderboards_dir / "results" / cfg.kind, cfg.leaderboards_dir / f"{cfg.kind}.md",
                                 cfg.accept_dirty)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    try:
        main(tyro.cli(RenderConfig))
    except ValueError as e:  # a bad folder or result file is one line naming it, not a traceback
        print(f"python -m fixture_bench.leaderboard_io: {e}", file=sys.stderr)
        raise SystemExit(2)
