"""Result files of the harness: one JSON file per run, ``leaderboards/results/<task>/<learner>__<condition>__<profile>__seed<k>.json``.

A result holds the learning curve (the metric of each evaluated checkpoint in the training condition, with every
episode's outcome), the cross-evaluation of an ``optimal``-trained policy in the other conditions, and its
provenance: the git commit, the card's SHA-256, package versions, the machine, wall times and the command. It is
written atomically and never replaces an existing result unless asked to (``overwrite``).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import re
import sys
from pathlib import Path
from typing import Any, Optional

from fixture_bench.cards import METRICS, Profile, TaskCard
from fixture_bench.leaderboard_io import (REPO_ROOT, _version, atomic_write_json, check_int, check_rate, check_number,
                                          check_type, describe_machine, field_of, host_kind, path_inside, read_json)

SCHEMA = "fixture_bench.harness_result/1"
RESULTS_DIR = REPO_ROOT / "leaderboards" / "results"
REQUIRED_KEYS = ("schema", "task", "env_id", "learner", "condition", "profile", "seed", "metric", "reward_mode",
                 "env_steps", "finished", "curve", "cross_evaluation", "final", "wall_time_s", "provenance")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


def result_path(results_dir: str | Path, card: TaskCard, learner: str, condition: str, profile: str, seed: int) -> Path:
    """``<results_dir>/<task>/<learner>__<condition>__<profile>__seed<seed>.json`` (``results_dir`` is the folder
    above the task folders, e.g. ``leaderboards/results``)."""
    for what, v in (("learner", learner), ("condition", condition), ("profile", profile)):
        if not isinstance(v, str) or not _NAME.fullmatch(v) or "__" in v:
            raise ValueError(f"{what}={v!r} must be letters, digits and _ . + - without '__' (it names a result file)")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    # the task name comes from the card's file name: it must not lead the file out of results_dir
    return path_inside(results_dir, card.name, f"{learner}__{condition}__{profile}__seed{seed}.json", what="task card name")


def check_result_free(path: Path, overwrite: bool) -> None:
    """Fail before any work when the result exists and ``overwrite`` is not given."""
    if Path(path).exists() and not overwrite:
        raise FileExistsError(f"refusing to overwrite the existing result file {path}; pass --overwrite to replace it")


def write_result_file(path: Path, result: dict, overwrite: bool) -> Path:
    validate_result(result, str(path))
    return atomic_write_json(path, result, overwrite=overwrite)


def card_sha256(card: TaskCard) -> str:
    return hashlib.sha256(Path(card.source).read_bytes()).hexdigest()


def build_result(card: TaskCard, *, learner: str, condition: str, profile: Profile, seed: int, reward_mode: str,
                 env_steps: int, finished: bool, curves: dict[str, list[dict]], training: Optional[dict],
                 evaluation_wall_time_s: float, training_wall_time_s: float, evaluation_num_envs: int) -> dict:
    """A result dict from the curves of each evaluated condition (``curves[condition]`` first: the learning curve;
    the others: cross-evaluation)."""
    if condition not in curves or not curves[condition]:
        raise ValueError(f"no evaluation of the training condition {condition!r}")
    curve = sorted(curves[condition], key=lambda r: r["step"])
    last = curve[-1]
    # each row holds its envs' control mode (fixture_bench.harness.evaluate.EpisodeStats); one run, one mode
    controls = {(r["control_mode"], r["control_mode_supported"]) for rows in curves.values() for r in rows}
    if len(controls) != 1:
        raise ValueError(f"the evaluated conditions ran different control modes: {sorted(controls)}")
    (control_mode, control_mode_supported), = controls
    controller = curve[-1].get("controller")  # an impedance mode's config (FixtureTaskEnv.control_mode_record)
    machine = describe_machine()
    return {
        "schema": SCHEMA,
        "task": card.name,
        "env_id": card.env_id,
        "learner": learner,
        "condition": condition,
        "profile": profile.name,
        "seed": int(seed),
        "metric": card.metric,
        "reward_mode": reward_mode,
        "control_mode": control_mode,
        "control_mode_supported": control_mode_supported,
        **({"controller": controller} if controller is not None else {}),
        "env_steps": int(env_steps),
        "finished": bool(finished),
        "curve": curve,
        "cross_evaluation": {c: sorted(rows, key=lambda r: r["step"]) for c, rows in curves.items() if c != condition},
        "final": {"step": last["step"], card.metric: last[card.metric], "success_at_end": last["success_at_end"],
                  "episodes": last["episodes"]},
        "wall_time_s": round(training_wall_time_s + evaluation_wall_time_s, 3),
        "training_wall_time_s": round(training_wall_time_s, 3),
        "evaluation_wall_time_s": round(evaluation_wall_time_s, 3),
        "evaluation": {
            "profile": {"checkpoint_stride": profile.checkpoint_stride, "evaluation_episodes": profile.evaluation_episodes,
                        "cross_evaluation": profile.cross_evaluation},
            "ignore_terminations": True, "episode_steps": card.max_episode_steps, "num_envs": evaluation_num_envs,
            "first_evaluation_seed": card.evaluation_seeds[0],
        },
        "training": training,
        "provenance": {
            "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "commit": machine["git"].get("commit"),
            "dirty": machine["git"].get("dirty"),
            "card": card.source,
            "card_sha256": card_sha256(card),
            "packages": {**machine["versions"], **{d: _version(d) for d in ("tyro", "rliable")}},
            "hardware": host_kind(machine),
            "machine": machine,
            "command": list(sys.argv),
        },
    }


def validate_result(obj: Any, source: str = "result") -> dict:
    """Schema tag, keys and the curve's shape; ``ValueError`` naming the file and what is wrong."""
    if not isinstance(obj, dict):
        raise ValueError(f"{source}: a result must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in obj]
    if missing:
        raise ValueError(f"{source}: missing key(s) {missing} of a harness result")
    if obj["schema"] != SCHEMA:
        raise ValueError(f"{source}: schema {obj['schema']!r}, expected {SCHEMA!r}")
    for k in ("task", "env_id", "learner", "condition", "profile", "reward_mode"):
        check_type(obj[k], k, source, str)
    if obj["metric"] not in METRICS:
        raise ValueError(f"{source}: metric={obj['metric']!r} is not a harness metric; allowed: {', '.join(METRICS)}")
    check_int(obj["seed"], "seed", source)
    check_int(obj["env_steps"], "env_steps", source)
    check_type(obj["finished"], "finished", source, bool)
    check_number(obj["wall_time_s"], "wall_time_s", source, minimum=0.0)
    check_type(obj["provenance"], "provenance", source, dict)
    if not check_type(obj["curve"], "curve", source, list):
        raise ValueError(f"{source}: empty curve")
    _check_rows(obj["curve"], "curve", obj["metric"], source)
    for cond, rows in check_type(obj["cross_evaluation"], "cross_evaluation", source, dict).items():
        _check_rows(check_type(rows, f"cross_evaluation.{cond}", source, list), f"cross_evaluation.{cond}", obj["metric"], source)
    final = check_type(obj["final"], "final", source, dict)
    check_int(field_of(final, "step", source), "final.step", source)
    check_int(field_of(final, "episodes", source), "final.episodes", source, minimum=1)
    for k in (obj["metric"], "success_at_end"):
        check_rate(field_of(final, k, source), f"final.{k}", source)
    return obj


def _check_rows(rows: list, field: str, metric: str, source: str) -> None:
    """Each evaluated checkpoint's row: its step and episode count, and its rates in [0, 1]."""
    for i, row in enumerate(rows):
        where = f"{field}[{i}]"
        check_type(row, where, source, dict)
        for k in ("step", "episodes", metric, "success_at_end"):
            if k not in row:
                raise ValueError(f"{source}: {where} (step {row.get('step')!r}) lacks {k!r}")
        check_int(row["step"], f"{where}.step", source)
        check_int(row["episodes"], f"{where}.episodes", source, minimum=1)
        for k in (metric, "success_at_end"):
            check_rate(row[k], f"{where}.{k}", source)


def load_task_results(results_dir: str | Path, task: str) -> list[tuple[Path, dict]]:
    """Every result of one task (``<results_dir>/<task>/*.json``), by file name. A malformed file raises: a
    leaderboard must not silently drop a run."""
    folder = path_inside(results_dir, task, what="task name")
    out = []
    for p in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        obj = read_json(p)
        validate_result(obj, str(p))
        expect = f"{obj['learner']}__{obj['condition']}__{obj['profile']}__seed{obj['seed']}.json"
        if p.name != expect or obj["task"] != task:
            raise ValueError(f"{p}: holds task {obj['task']!r} and would be named {expect}")
        out.append((p, obj))
    return out
