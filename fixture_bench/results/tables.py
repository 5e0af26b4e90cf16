"""Markdown tables generated from result files, and the throughput and robustness leaderboards:

    fixture-bench tables throughput     # or: robustness (python -m fixture_bench.results.tables ...)

A table is regenerated from every result file of its kind and never edited by hand. Pure JSON and markdown: this
module imports no simulator, so rendering a table is instant.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal

import tyro

from fixture_bench.io import atomic_write_text, check_results_folder
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir
from fixture_bench.results.provenance import commit_label, refuse_dirty
from fixture_bench.results.store import load_results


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
        "do not edit by hand. Produce a new row with `fixture-bench bench`.\n\n"
        + ref_note + cfg_note
        + "## With resets at the episode length\n\n" + markdown_table(h1, r1)
        + "\n## Without resets\n\n" + markdown_table(h2, r2)
        + "\n## Impedance control mode (opt-in)\n\n"
        "Runs with `fixture-bench bench --impedance`: ours also under the Cartesian impedance mode of its "
        "action space (`fixture_bench/scene/impedance.py`, `docs/impedance.md`), which no task lists yet, so the env is made with "
        "`allow_unsupported_control_mode=True` (recorded in the result file's `variants`). *impedance / IK*: its median "
        "steps/s over ours' in its default IK mode, measured in the same process, interleaved.\n\n"
        + markdown_table(h3, r3)
    )


def _lead_bound_cell(controller: dict | None) -> str:
    """The impedance target's lead bound a run had: none for an IK mode; 'unbounded' for a file from before the bound
    (its controller record lacks the fields) or one run with None."""
    if not controller:
        return "–"
    m, rad = controller.get("target_lead_limit_m"), controller.get("target_lead_limit_rad")
    if m is None and rad is None:
        return "unbounded"
    return f"{'position unbounded' if m is None else f'{m:.3f} m'}, {'rotation unbounded' if rad is None else f'{rad:.2f} rad'}"


def _floor_note(result: dict) -> str:
    """The impedance target's floor where a run lowered it (``impedance_target_floor``, docs/impedance.md); nothing
    for the workspace floor (every file before the field, and the IK modes)."""
    rule = result.get("impedance_target_floor")
    if not rule:
        return ""
    low = (result.get("controller") or {}).get("target_low_m")
    return f"; target floor {rule}" + ("" if not low else f" (z = {low[2]:.4f} m, base frame)")


TABLE_SHOWN_TASK_FIELDS = ("impedance_target_floor",)
"""Task config fields the tables show by a note or a section of their own (``_floor_note``, the funnel's floor
sections), so left out of the task variant."""


def task_variant(record: dict, config: dict) -> tuple[dict, bool]:
    """The task config fields a run changed from the task's defaults (less ``TABLE_SHOWN_TASK_FIELDS``) and whether the
    file recorded them: ``record``'s ``task_config_changed`` (``FixtureTaskEnv.task_config_record``; a funnel result's
    ``physics``, a robustness result itself), else, for a file from before that field, the ``task_config`` its
    ``config``'s ``env_kwargs_json`` passed (the only way such a run set one; none passed: the defaults)."""
    if "task_config_changed" in record:
        changed, recorded = record["task_config_changed"], True
    else:
        changed, recorded = json.loads(config.get("env_kwargs_json") or "{}").get("task_config") or {}, False
    return {k: v for k, v in changed.items() if k not in TABLE_SHOWN_TASK_FIELDS}, recorded


def task_variant_text(changed: dict, recorded: bool, brief: bool = False) -> str:
    """``start = off_head, ...`` (a string as it is, other values as JSON); for a file from before the recorded task
    config, where it was read (``brief``: in a few words, for a table's cell)."""
    text = ", ".join(f"{k} = {v if isinstance(v, str) else json.dumps(v)}" for k, v in changed.items())
    if recorded:
        return text
    return text + (" (from --env-kwargs-json)" if brief else
                   " (as the run's --env-kwargs-json passed it; the file predates the recorded task config)")


def _spike_cell(r: dict):
    """The velocity-spike count; marked where the run counted it as a diagnostic, not a failure (``diagnostic_checks``)."""
    n = r["checks"]["velocity_spike"]["count"]
    return f"{n} (diagnostic)" if "velocity_spike" in r.get("diagnostic_checks", ()) else n


def _speed_ratio_cell(checks: dict):
    """The peg's fastest displacement per physics step over the speed bound, where the file records it; an older file's
    ratio took the larger of PhysX's reported velocity and the displacement per control step, and says so."""
    ratio = checks.get("physics_step_too_fast", {}).get("max_displacement_speed_over_bound")
    if ratio is not None:
        return ratio
    old = checks["too_fast"].get("max_speed_over_bound")
    return None if old is None else f"{_fmt(float(old))} (with reported velocity)"


def _arm_speed_cell(checks: dict) -> str:
    """The arm's speed diagnostics (``hand_turns_too_fast``, ``joint_too_fast``): episodes over the bound and the
    largest speed, per physics step from poses; – for a file from before them."""
    ht, jt = checks.get("hand_turns_too_fast"), checks.get("joint_too_fast")
    if ht is None or jt is None:
        return "–"
    speeds = jt.get("max_joint_speed_rad_s") or [0.0]
    j = max(range(len(speeds)), key=speeds.__getitem__)
    start = ht.get("checked_from_episode") or 0
    return (f"turn {ht['count']} (diagnostic), max {_fmt(float(ht['max_tcp_angular_speed_rad_s']))}; joint "
            f"{jt['count']} (diagnostic), max {_fmt(float(speeds[j]))} (joint {j + 1})"
            + (f"; from episode {start}" if start else ""))


def render_robustness(results: list[tuple[Path, dict]], command: str) -> str:
    headers = ["date (UTC)", "machine", "commit", "env", "control mode", "target lead bound", "episodes", "conditions", "passed", "non-finite", "out of workspace",
               "too fast", "too fast per physics step", "velocity spikes", "hand too fast", "arm over a real Panda's limits: TCP turn / joint, episodes, max rad/s", "blocked success", "exceptions", "max held-object displacement speed m/s",
               "max reported held-object speed m/s", "max displacement speed / bound", "RSS growth", "file"]
    rows = []
    for path, r in results:
        m, ch, mem = r["machine"], r["checks"], r["memory"]
        growth = mem.get("growth_fraction")
        variant = task_variant(r, r["config"])
        rows.append([
            r["date_utc"], _machine_cell(m), _commit_cell(m),
            f"{r['config'].get('env_id')} ({task_variant_text(*variant, brief=True)})" if variant[0] else r["config"].get("env_id"),
            r.get("control_mode", "not recorded (the task's default then)"),
            _lead_bound_cell(r.get("controller")) + _floor_note(r),
            r["episodes_done"],
            len(r["conditions"]), r["passed"], ch["non_finite"]["count"], ch["out_of_workspace"]["count"],
            ch["too_fast"]["count"], ch["physics_step_too_fast"]["count"] if "physics_step_too_fast" in ch else "–",
            _spike_cell(r), ch["hand_too_fast"]["count"], _arm_speed_cell(ch), ch["blocked_success"]["count"],
            ch["exceptions"]["count"], ch["too_fast"].get("max_displacement_speed_m_s"), ch["too_fast"].get("max_speed_m_s"),
            _speed_ratio_cell(ch), None if growth is None else f"{100 * growth:+.2f}%", path.name,
        ])
    return (
        f"<!-- GENERATED by `{command}` from leaderboards/results/robustness/*.json. Do not edit by hand. -->\n"
        f"# Robustness\n\nGenerated by `{command}` from the result files in `leaderboards/results/robustness/`; do not "
        "edit by hand. Produce a new row with `fixture-bench robustness`.\n\n"
        "Random-action episodes over every fixture mode with the potential field off and on (with and without the "
        "physical fixture). A run passes when no observation, reward or info value is NaN/inf, the peg never leaves "
        "the workspace box nor moves faster than the bound (the hand's top speed plus what a fall from the highest "
        "point since the peg left the grasp adds; *too fast* judges its displacement per control step, *too fast per "
        "physics step* its displacement per physics step (– where a run predates it), *velocity spikes* the velocity "
        "PhysX reports, which the TGS solver inflates for a squeezed peg (*diagnostic*: counted, not a failure, in the "
        "runs that record `diagnostic_checks`; docs/impedance.md); *hand too fast*: the TCP itself beyond "
        "that speed; *arm over a real Panda's limits* (diagnostics, counted, not failures; – where a run predates "
        "them): episodes in which the TCP turned faster than the run's `hand_rotation_bound_rad_s` or an arm joint moved "
        "faster than its entry in `joint_speed_bounds_rad_s` (by default libfranka's limits: 2.5 rad/s Cartesian "
        "rotation, 2.175 rad/s for joints 1-4 and 2.61 for 5-7), both from poses "
        "per physics step, with the largest speeds, where a real Panda's controller would have stopped the motion), "
        "no success under the blocking "
        "fixture, nothing raises, and resident memory at the end is within the allowed "
        "growth of memory after the baseline episodes. Check columns count *episodes* with a violation; each result "
        "file lists the first violating step of each. In the runs with a *too fast per physics step* count every episode "
        "starts from a rebuilt scene, so `fixture-bench robustness --only-episodes K --no-write` re-runs it alone; in "
        "the earlier ones an episode depends on those its env ran before (docs/impedance.md). *Max displacement speed / "
        "bound*: the peg's fastest displacement per physics step over the bound at that step; the files from before "
        "that field record only the larger of the reported velocity and the displacement per control step over the "
        "bound, marked *(with reported velocity)*.\n\n"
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
    command = f"fixture-bench tables {kind}"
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
                         f"(rebuild it later with fixture-bench tables {kind} --accept-dirty)") from None


@dataclass(frozen=True)
class RenderConfig:
    """Regenerate a leaderboard table from its result files."""

    kind: tyro.conf.Positional[Literal["throughput", "robustness"]]
    """Which table."""
    leaderboards_dir: Path = field(default_factory=default_leaderboards_dir)
    """Folder holding ``<kind>.md`` and ``results/<kind>/`` (default: the output root's ``leaderboards/``, see
    :func:`fixture_bench.io.output_root`)."""
    accept_dirty: bool = False
    """Keep results that ran from a checkout with uncommitted code (marked 'dirty, accepted'); without it they raise."""


def check_leaderboards_dir(path: Path | str) -> Path:
    """A leaderboards folder a table is regenerated in must exist: a typo must not regenerate tables into a new,
    empty folder (run from the checkout's root, or pass --leaderboards-dir)."""
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"leaderboards folder {path} does not exist; run from the folder that holds leaderboards/ "
                         "(the checkout's root) or pass --leaderboards-dir")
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
        print(f"fixture-bench tables: {e}", file=sys.stderr)
        raise SystemExit(2)
