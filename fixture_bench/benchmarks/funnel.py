"""The funnel evidence: does the fixture actually funnel the uncertainty?

Runs, over seeded episodes at the task's default noise, the task's scripted fixture probe under no, suboptimal,
optimal and blocking fixture, and every no-fixture strategy we wrote for it (its ``FunnelPlan``). Peg insertion:
the wall probe against press-and-slide, wiggle, spiral and a plain descent onto the estimate, plus the descent with
the optimal wall (the wall must not obstruct it). Wrench: the turn about the noisy bolt estimate, pressing onto
the support, against turns about the jaw where the hand's pose and the nominal grasp put it, level or pressing; each
condition's turning rate beside its success rate. Writes a result file to the plan's results folder and
regenerates its leaderboard table from all result files.

    fixture-bench evidence                      # peg insertion, 40 seeds
    fixture-bench evidence --task FixtureWrench-v1
    fixture-bench evidence --seeds 20
    fixture-bench evidence --control-mode pd_ee_impedance_pos_held   # an opt-in mode: its own table section
    fixture-bench evidence --render-only --accept-dirty   # keep earlier dirty runs in the table, marked

Each task's plan (its probe, its no-fixture searches, its targets) lives in its scripted file
(``fixture_bench/scripted/<task>.py``) and is found through the scripted registry.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import gymnasium as gym
import tyro
from mani_skill.utils.registration import REGISTERED_ENVS

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench import io as fbio
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir
from fixture_bench.results import provenance, store, tables
from fixture_bench.scene.agents import IMPEDANCE_MODES
from fixture_bench.scripted import (FunnelPlan, TcpRelativeActions, WithCommandedTarget, funnel_plan, funnel_plans, run_scripted_episodes,
                                    scripted_policies)
from fixture_bench.tasks.metrics import METRIC_INFO_KEYS, end_of_episode_metrics
from fixture_bench.cards import resolve_task
from fixture_bench.harness.stats import wilson_interval
from fixture_bench.progress import progress

SCHEMA = store.SCHEMAS["funnel"].schema
PROBE_MODES = ("none", "suboptimal", "optimal", "blocking")


@dataclass
class EvidenceConfig:
    """Funnel evidence of one task (one with a ``FunnelPlan``)."""

    env_id: Annotated[str, tyro.conf.arg(name="task")] = "FixturePegInsertion-v2"
    """Task with a funnel plan (``fixture_bench.scripted.funnel_plans()``) (``--task`` on the command line: a card name, a card path or an env ID; kept as the env ID)."""
    seeds: int = 40
    """Episodes per condition (seeds first_seed, first_seed + 1, ...)."""
    first_seed: int = 1000
    """First episode seed."""
    searches: Optional[tuple[str, ...]] = None
    """No-fixture strategies to run beside the probe (None: the plan's)."""
    probe: Optional[str] = None
    """The fixture probe instead of the plan's (a key of ``fixture_bench.scripted.scripted_policies()``), e.g. the
    shallow insertion's ``face_stop_probe`` under ``task_config`` ``grasp = "face_pinch"`` or the wrench's
    ``engage_guide_turn`` under its ``off_head`` start; None: the plan's. With ``accumulated_target_policies`` it names
    the IK-mode probe whose accumulated-target version runs (a key of the plan's ``accumulated``), as ``searches`` do."""
    leaderboards_dir: Path = dataclasses.field(default_factory=default_leaderboards_dir)
    """The leaderboards folder: result files go to ``<it>/results/<plan's results_subdir>/``, the table is
    ``<it>/<plan's table>`` (default: the output root's ``leaderboards/``, see :func:`fixture_bench.io.output_root`)."""
    results_dir: Optional[Path] = None
    """Where result files go instead (one new file per run; none is ever replaced). None: the plan's, above."""
    leaderboard: Optional[Path] = None
    """The generated table instead (None: the plan's, above)."""
    render_only: bool = False
    """Run nothing: regenerate the table(s) from the existing result files."""
    env_kwargs_json: str = "{}"
    """Extra ``gym.make`` kwargs as JSON, e.g. '{"task_config": {"clearance_m": 0.0005}}' (a physics variant). The
    result file records the task config the env resolved, every field (``physics.task_config``) and those other than
    the defaults (``physics.task_config_changed``), which the table names."""
    accept_dirty: bool = False
    """Keep result files that ran from a checkout with uncommitted code in the table (marked 'dirty, accepted');
    without it such a file raises when the table is regenerated."""

    control_mode: Optional[str] = None
    """One of the task's ``supported_control_modes`` (e.g. the peg's opt-in ``pd_ee_impedance_pos_held``); None: its
    default. The result file records it, and a run under another mode than the default gets its own table section."""
    tcp_relative_actions: bool = False
    """Under an impedance mode: wrap each scripted policy in ``fixture_bench.scripted.TcpRelativeActions`` (its action
    puts the accumulated target at TCP + delta, the IK modes' meaning) instead of running it unchanged."""
    accumulated_target_policies: bool = False
    """Under an impedance mode: run the plan's policies written for the accumulated target instead (its
    ``accumulated`` set: go-to moves measured from the commanded target, pushes accumulated), each wrapped in
    ``fixture_bench.scripted.WithCommandedTarget``."""

    def __post_init__(self):
        card = resolve_task(self.env_id, "--task (EvidenceConfig.env_id)")
        self.env_id = card.env_id
        self._card = card  # an outside task's card is known by its path only
        if self.control_mode is not None:
            offered = REGISTERED_ENVS[self.env_id].cls.supported_control_modes
            if self.control_mode not in offered:
                raise ValueError(f"--control-mode {self.control_mode!r} is not a mode {self.env_id} offers; allowed: "
                                 f"{', '.join(offered)}")
        if self.probe is not None:
            if self.probe not in scripted_policies():
                raise ValueError(f"unknown --probe {self.probe!r}; allowed: {', '.join(scripted_policies())}")
        if not isinstance(self.tcp_relative_actions, bool):
            raise TypeError(f"tcp_relative_actions must be True or False, got {self.tcp_relative_actions!r}")
        if self.tcp_relative_actions and self.control_mode not in IMPEDANCE_MODES:
            raise ValueError(f"--tcp-relative-actions adapts the scripted policies to an impedance mode's accumulated target; "
                             f"it needs --control-mode one of {', '.join(IMPEDANCE_MODES)}, got {self.control_mode!r}")
        if not isinstance(self.accumulated_target_policies, bool):
            raise TypeError(f"accumulated_target_policies must be True or False, got {self.accumulated_target_policies!r}")
        if self.accumulated_target_policies:
            if self.control_mode not in IMPEDANCE_MODES:
                raise ValueError(f"--accumulated-target-policies runs policies written for an impedance mode's accumulated "
                                 f"target; it needs --control-mode one of {', '.join(IMPEDANCE_MODES)}, got {self.control_mode!r}")
            if self.tcp_relative_actions:
                raise ValueError("--accumulated-target-policies and --tcp-relative-actions are two ways to run the policies "
                                 "under an impedance mode: give one")
        if self.accumulated_target_policies or self.probe is not None or self.searches is not None:
            # the probe and the searches as they will run (an accumulated-target version where one is asked for): checked
            # here, before any env is made
            plans = funnel_plans()
            if self.env_id in plans:
                plan = plans[self.env_id]
                policy_set(self, plan, plan.searches if self.searches is None else tuple(self.searches))


def _resolved(cfg: EvidenceConfig) -> tuple[FunnelPlan, tuple[str, ...], Path, Path]:
    plan = funnel_plan(cfg.env_id)
    return (plan, plan.searches if cfg.searches is None else tuple(cfg.searches),
            Path(cfg.leaderboards_dir) / "results" / plan.results_subdir if cfg.results_dir is None else Path(cfg.results_dir),
            Path(cfg.leaderboards_dir) / plan.table if cfg.leaderboard is None else Path(cfg.leaderboard))


def accumulated_versions(plan: FunnelPlan) -> tuple[str, ...]:
    """The names of the plan's policies written for the accumulated target (its ``accumulated`` map's values and its
    ``accumulated_extra_searches``)."""
    return tuple(dict.fromkeys((*plan.accumulated.values(), *plan.accumulated_extra_searches)))


def _as_run(cfg: EvidenceConfig, plan: FunnelPlan, name: str, what: str) -> str:
    """The policy that runs for ``name``: with ``accumulated_target_policies`` its accumulated-target version (a
    version named directly runs as it is), without it ``name`` itself, which must then not be such a version (it needs
    the commanded target only ``WithCommandedTarget`` gives). A ``ValueError`` naming the value and what is allowed."""
    versions = accumulated_versions(plan)
    if not cfg.accumulated_target_policies:
        if name in versions:
            raise ValueError(f"{what} {name!r} is written for an impedance mode's accumulated target: run it with "
                             f"--accumulated-target-policies (and --control-mode one of {', '.join(IMPEDANCE_MODES)}), "
                             f"or name its IK-mode policy")
        return name
    if name in plan.accumulated:
        return plan.accumulated[name]
    if name in versions:
        return name
    raise ValueError(f"{what} {name!r} has no version written for the accumulated target in {cfg.env_id}'s funnel plan; "
                     f"with --accumulated-target-policies give one of {', '.join(plan.accumulated) or 'none'} (each runs "
                     f"as its version) or a version itself ({', '.join(versions) or 'none'})")


def policy_set(cfg: EvidenceConfig, plan: FunnelPlan, searches: tuple[str, ...]) -> tuple[str, tuple[str, ...], tuple]:
    """The probe, the searches and the extra runs that ``cfg`` runs: the plan's (or ``--probe``/``--searches``), or
    with ``accumulated_target_policies`` their accumulated-target versions (``plan.accumulated``; a version named
    directly runs as it is; the plan's own searches then gain ``plan.accumulated_extra_searches``). A policy with no
    such version, or a version without ``accumulated_target_policies``, is a ``ValueError`` naming it. A ``--probe``
    runs without the plan's extra runs."""
    if cfg.probe is None and cfg.accumulated_target_policies and plan.probe not in plan.accumulated:
        raise ValueError(f"{cfg.env_id}'s funnel plan has no accumulated-target version of its probe {plan.probe!r}; "
                         f"with --accumulated-target-policies give --probe one of {', '.join(plan.accumulated) or 'none'} "
                         f"and --searches")
    probe = _as_run(cfg, plan, plan.probe if cfg.probe is None else cfg.probe, "--probe")
    mapped = tuple(_as_run(cfg, plan, s, "--searches entry" if cfg.searches is not None else "the plan's search") for s in searches)
    if probe in mapped:
        raise ValueError(f"--searches runs {probe!r}, the probe that runs: a no-fixture search must be another policy")
    if cfg.accumulated_target_policies and cfg.searches is None:
        mapped += tuple(s for s in plan.accumulated_extra_searches if s not in mapped)
    if cfg.probe is not None:
        return probe, mapped, ()
    if not cfg.accumulated_target_policies:
        return probe, mapped, plan.extra_runs
    extra = tuple((plan.accumulated[p], m) for p, m in plan.extra_runs if p in plan.accumulated)
    return probe, mapped, extra


def run_conditions(cfg: EvidenceConfig) -> tuple[list[dict], dict]:
    plan, searches, _, _ = _resolved(cfg)
    probe, searches, extra_runs = policy_set(cfg, plan, searches)
    policies = scripted_policies()
    for name in searches:
        if name not in policies or name == probe:
            raise ValueError(f"unknown no-fixture search {name!r}; allowed: {', '.join(k for k in policies if k != probe)}")
    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    try:
        extra = json.loads(cfg.env_kwargs_json)
    except json.JSONDecodeError as e:
        raise ValueError(f"env_kwargs_json is not JSON: {cfg.env_kwargs_json!r} ({e})") from e
    if not isinstance(extra, dict):
        raise ValueError(f"env_kwargs_json must be a JSON object, got {cfg.env_kwargs_json!r}")
    if cfg.control_mode is not None:
        if "control_mode" in extra:
            raise ValueError(f"give the control mode once: --control-mode {cfg.control_mode!r} and env_kwargs_json's "
                             f"control_mode {extra['control_mode']!r}")
        extra["control_mode"] = cfg.control_mode
    env = gym.make(cfg.env_id, fixture="optimal", obs_mode="state_dict", sim_backend="physx_cpu", render_backend="cpu", **extra)
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))
    # what the task card's metric reads at each episode's end (the wrench's bolt angle: its turning rate)
    info_keys = METRIC_INFO_KEYS[cfg._card.metric]
    runs = [(probe, m) for m in PROBE_MODES] + [(s, "none") for s in searches]
    runs += [(p, m) for p, m in extra_runs if p in searches]
    rows = []
    bar = progress(len(runs) * len(seeds), f"funnel {cfg.env_id}", "episodes")
    for policy_name, mode in runs:
        policy = policies[policy_name](num_envs=1)
        if cfg.tcp_relative_actions:
            policy = TcpRelativeActions(policy, env)
        elif cfg.accumulated_target_policies:
            policy = WithCommandedTarget(policy, env)
        t0 = time.perf_counter()
        r = run_scripted_episodes(env, policy, seeds, fixture=mode, info_keys=info_keys)
        k = int(r["success_once"].sum())
        lo, hi = wilson_interval(k, len(seeds))
        rows.append({
            "policy": policy_name, "fixture": mode, "episodes": len(seeds), "successes": k,
            "success_rate": k / len(seeds), "ci95": [lo, hi],
            "success_at_end_rate": float(r["success_at_end"].mean()),
            "mean_steps_to_success": float(r["steps"][r["success_once"]].mean()) if k else None,
            "per_seed_success": r["success_once"].astype(int).tolist(),
            "wall_time_s": time.perf_counter() - t0,
        })
        finals = {k: r[f"final_{k}"] for k in info_keys}
        rows[-1].update(end_of_episode_metrics(finals))
        rows[-1].update({f"per_seed_final_{k}": [round(float(a), 2) for a in v] for k, v in finals.items()})
        tr = f", turning rate {rows[-1]['turning_rate']:.2f}" if "turning_rate" in rows[-1] else ""
        print(f"  {policy_name:20s} fixture={mode:10s} {k:3d}/{len(seeds)} = {k / len(seeds):.2f}  "
              f"(95% CI {lo:.2f}-{hi:.2f}{tr}, {rows[-1]['wall_time_s']:.0f} s)", flush=True)
        bar.update(len(seeds))
    bar.close()
    # env_kwargs_json may name another mode or a task config variant: the file records both as the env resolved them
    params = plan.parameters(env) | env.unwrapped.control_mode_record | env.unwrapped.task_config_record
    env.close()
    return rows, params


def summarize(rows: list[dict], plan: FunnelPlan, probe: Optional[str] = None) -> dict:
    """The probe's rates (``probe``: the one that ran, default the plan's), the best no-fixture run, the targets."""
    rate = {(r["policy"], r["fixture"]): r["success_rate"] for r in rows}
    probe = plan.probe if probe is None else probe
    # the strongest no-fixture strategy: every run without a fixture, the probe's own included
    searches = {p: v for (p, f), v in rate.items() if f == "none"}
    best = max(searches, key=searches.get) if searches else None
    s = {
        "probe": probe,
        "probe_optimal": rate.get((probe, "optimal")),
        "probe_suboptimal": rate.get((probe, "suboptimal")),
        "probe_none": rate.get((probe, "none")),
        "probe_blocking": rate.get((probe, "blocking")),
        "best_search": best,
        "best_search_none": searches.get(best) if best else None,
    }
    s["probe_minus_best_search"] = (s["probe_optimal"] - s["best_search_none"]) if best else None
    t = plan.targets
    judged = {
        "probe_optimal_min": lambda: s["probe_optimal"] >= t["probe_optimal_min"],
        "probe_none_max": lambda: s["probe_none"] <= t["probe_none_max"],
        "probe_blocking_max": lambda: s["probe_blocking"] <= t["probe_blocking_max"],
        "best_search_none_max": lambda: s["best_search_none"] <= t["best_search_none_max"],
        "probe_minus_best_search_min": lambda: s["probe_minus_best_search"] >= t["probe_minus_best_search_min"],
    }
    checks = {k: f() for k, f in judged.items() if k in t and (best or "search" not in k)}
    s["targets"] = dict(t)
    s["meets_target"] = checks
    return s


def load_funnel_results(results_dir: Path) -> list[tuple[Path, dict]]:
    """Every funnel result in ``results_dir``; a missing or empty folder, or a malformed file, is a ``ValueError``
    naming it (a table must not silently drop a run, nor be regenerated from nothing). Checked against the ``funnel``
    entry of the schema table (``fixture_bench.results.store``)."""
    return [(p, store.validate_result(fbio.read_json(p), "funnel", str(p)))
            for p in fbio.check_results_folder(results_dir, what="funnel results folder")]


CONTROLLER_FIELDS = ("translational_stiffness", "rotational_stiffness", "translational_damping", "rotational_damping",
                     "nullspace_stiffness", "operational_space", "damping", "sim_freq_hz", "target_lead_limit_m",
                     "target_lead_limit_rad")
"""The impedance controller's fields a table names (``FixtureTaskEnv.control_mode_record``'s ``controller``)."""


def _short(v):
    if isinstance(v, list) and v and all(x == v[0] for x in v):
        v = v[0]  # the same gain on every axis
    return round(v, 2) if isinstance(v, float) else v


def control_mode_of(result: dict, default: str) -> str:
    """The control mode a funnel result ran under: ``physics.control_mode``, or ``default`` (the task's default) for a
    file from before the mode was recorded, when the tasks ran no other."""
    mode = result["physics"].get("control_mode")
    return default if mode is None else mode


def _variant_line(result: dict) -> str:
    """The task variant a run measured (``tables.task_variant``), as a line of its table; nothing for the defaults."""
    changed, recorded = tables.task_variant(result["physics"], result["config"])
    if not changed:
        return ""
    return f"Task variant (task_config fields other than the task's defaults): {tables.task_variant_text(changed, recorded)}.\n\n"


def render_command(cfg: EvidenceConfig, plan: FunnelPlan, results_dir: Path, leaderboard: Path) -> str:
    """The render-only command that regenerates ``cfg``'s table. Results from a folder other than the default one
    (``<default leaderboards>/results/<plan's results_subdir>``) name it and the table (without ``--leaderboard`` the
    command would replace the task's published table with theirs); a table of the default folder's results is the
    published table wherever it is written, so its command names neither."""
    command = f"fixture-bench evidence --task {cfg.env_id} --render-only"
    if Path(results_dir).resolve() != (Path(default_leaderboards_dir()) / "results" / plan.results_subdir).resolve():
        command += (f" --results-dir {shlex.quote(str(fbio.shown_path(results_dir)))}"
                    f" --leaderboard {shlex.quote(str(fbio.shown_path(leaderboard)))}")
    return command


def render_table(result: dict, source: Path) -> str:
    """The leaderboard table of one result: success rates and the parameters that make the difference."""
    rows = []
    turning = any("turning_rate" in r for r in result["conditions"])
    for r in result["conditions"]:
        lo, hi = r["ci95"]
        rows.append([f"`{r['policy']}`", r["fixture"], f"{r['successes']}/{r['episodes']}", f"{r['success_rate']:.2f}",
                     f"{lo:.2f}–{hi:.2f}"] + ([f"{r['turning_rate']:.2f}"] if turning else []))
    table = tables.markdown_table(["policy", "fixture", "successes", "rate", "95% CI"] + (["turning rate"] if turning else []),
                               rows)
    p = result["physics"]
    params = ", ".join(f"{k} = {v}" for k, v in p.items() if k not in ("controller", "task_config", "task_config_changed"))
    ctrl = p.get("controller")
    if ctrl:  # an impedance mode's config: the gains and the rate, the rest is in the file
        params += ". Controller: " + ", ".join(f"{k} = {_short(ctrl.get(k))}" for k in CONTROLLER_FIELDS if k in ctrl)
        if "target_lead_limit_m" not in ctrl:  # a file from before the bound: its target accumulated unbounded
            params += ", target lead unbounded (not recorded: before the bound)"
        if ctrl.get("target_low_m"):  # the floor the target was clamped to (impedance_target_floor moves it)
            params += f", target box floor z = {ctrl['target_low_m'][2]:.4f} m (base frame)"
    s = result["summary"]
    met = ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in s["meets_target"].items())
    m = result["machine"]
    git = m.get("git") or {}
    return (
        f"{table}\n\n"
        f"Seeds {result['config']['first_seed']}–{result['config']['first_seed'] + result['config']['seeds'] - 1}, "
        f"{result['env_id']}, commit {provenance.commit_label(git, digits=10)}, "
        f"{m.get('cpu_model')}, {result['wall_time_s']:.0f} s; file `{fbio.shown_path(source)}`.\n\n"
        f"Parameters: {params}.\n\n"
        f"{_variant_line(result)}"
        f"Probe (optimal) − best no-fixture strategy (`{s['best_search']}`) = {s['probe_minus_best_search']:.2f}. "
        f"Targets met: {met}.\n"
    )


def _page_dir(page: Path) -> str:
    """The repository folder a generated page lies in (for its relative links); a page outside the checkout links
    as if it lay in leaderboards/, where the task's own table does."""
    try:
        return str(Path(page).resolve().parent.relative_to(provenance.SOURCE_ROOT))
    except ValueError:
        return "leaderboards"


def regenerate(cfg: EvidenceConfig) -> str:
    plan, _, results_dir, leaderboard = _resolved(cfg)
    card = cfg._card  # the funnel measures success, not reward: an earlier version the card carries counts
    results = [(p, o) for p, o in load_funnel_results(results_dir) if card.result_stands(o["env_id"], None)]
    if not results:
        raise ValueError(f"no funnel results of {cfg.env_id} in {results_dir}; run fixture-bench evidence "
                         f"--task {cfg.env_id} (nothing was regenerated, every existing table is left as it was)")
    command = render_command(cfg, plan, results_dir, leaderboard)
    provenance.refuse_dirty(results, cfg.accept_dirty, command)
    command += " --accept-dirty" if cfg.accept_dirty else ""
    # runs under another control mode than the task's default (an opt-in mode) are never mixed with its rows
    default = REGISTERED_ENVS[cfg.env_id].cls.default_control_mode
    by_mode: dict[tuple[str, str, str], list[tuple[Path, dict]]] = {}
    for p, o in results:
        how = ("tcp" if o["config"].get("tcp_relative_actions") else
               "accumulated" if o["config"].get("accumulated_target_policies") else "")
        # a run with the impedance target's floor lowered (impedance_target_floor) is its own section; absent: the
        # workspace floor, as every file before the field
        floor = o["physics"].get("impedance_target_floor", "workspace")
        by_mode.setdefault((control_mode_of(o, default), how, floor), []).append((p, o))

    def history(runs):
        variants = [tables.task_variant(o["physics"], o["config"]) for _, o in runs]
        # a column for the task variant only where a run of the section measured one (the defaults' tables stay as they were)
        shown = any(changed for changed, _ in variants)
        return tables.markdown_table(
            ["result file", "env ID", "commit", "probe optimal", "probe none", "best search (none)", "gap"]
            + (["task variant"] if shown else []),
            [[f"`{p.name}`", o["env_id"], provenance.commit_label(provenance.result_git(o), digits=10),
              f"{o['summary']['probe_optimal']:.2f}", f"{o['summary']['probe_none']:.2f}",
              f"{o['summary']['best_search']} {o['summary']['best_search_none']:.2f}",
              f"{o['summary']['probe_minus_best_search']:.2f}"]
             + ([tables.task_variant_text(*v, brief=True) if v[0] else "defaults"] if shown else []) for (p, o), v in zip(runs, variants)],
        )

    suffix = {"": "", "tcp": ", actions rebased on the TCP (`--tcp-relative-actions`)",
              "accumulated": ", policies written for the accumulated target (`--accumulated-target-policies`)"}
    policies_are = {
        "": "unchanged (each action moves the accumulated impedance target)",
        "tcp": "wrapped in `TcpRelativeActions` (each action puts the impedance target at TCP + delta, as the IK modes read it)",
        "accumulated": "the versions written for the accumulated target (`*_accum`: go-to moves measured from the "
                       "commanded target, pushes accumulated; run in `WithCommandedTarget`)"}
    floor_suffix = {"workspace": "", "workspace_minus_lead": ", the impedance target's floor lowered by the lead bound "
                                                           "(`impedance_target_floor = workspace_minus_lead`)"}
    opt_in = "".join(
        f"\n## Under the opt-in control mode `{mode}`{suffix[how]}{floor_suffix.get(floor, f', `impedance_target_floor = {floor}`')}\n\nRuns under `{mode}` instead "
        f"of the task's default `{default}`, kept apart from its rows; the scripted policies {policies_are[how]}"
        + f". Latest run:\n\n{render_table(runs[-1][1], runs[-1][0])}\n### All such runs\n\n{history(runs)}\n"
        for (mode, how, floor), runs in by_mode.items() if (mode, how, floor) != (default, "", "workspace"))
    results = by_mode.get((default, "", "workspace"), [])
    default_folder = (Path(default_leaderboards_dir()) / "results" / plan.results_subdir).resolve()
    if not results and Path(results_dir).resolve() == default_folder:
        raise ValueError(f"no funnel results of {cfg.env_id} under its default control mode {default!r} in {results_dir} "
                         f"(runs under {sorted(by_mode)} only); run fixture-bench evidence --task {cfg.env_id}")
    rel = fbio.shown_path(results_dir)
    # the header names the env IDs the runs measured (the card may carry an earlier version's runs)
    measured = " and ".join(sorted({o["env_id"] for _, o in (results or [r for runs in by_mode.values() for r in runs])}))
    head = (f"<!-- generated by `{command}` from {rel}/*.json; do not edit -->\n"
            f"# Funnel evidence of {card.name} ({measured}): scripted probe vs the strongest no-fixture strategies\n\n")
    if card.negative_control is not None:  # the task ships as a negative control: its card's reason and page
        head += card.negative_control.markdown_line(_page_dir(leaderboard)) + "\n"
    if results:
        path, latest = results[-1]
        md = (head + f"The latest run is {latest['env_id']}'s; runs of an earlier version count where the card carries them "
              f"(`[carried_results]`). Rows oldest first. A commit marked *{provenance.DIRTY_ACCEPTED}* ran with uncommitted "
              f"code and is kept only because the table was regenerated with `--accept-dirty`.\n\n"
              f"## Latest run\n\n{render_table(latest, path)}\n## All runs\n\n{history(results)}\n{opt_in}")
    else:  # an experiment's own folder (--results-dir) may hold runs under opt-in modes only: their sections alone
        md = (head + f"This folder holds no run under the task's default control mode `{default}`: only the sections "
              f"below. Rows oldest first. A commit marked *{provenance.DIRTY_ACCEPTED}* ran with uncommitted code and is "
              f"kept only because the table was regenerated with `--accept-dirty`.\n{opt_in}")
    # the markdown is a generated view of the result files: it is replaced; result files never are
    fbio.atomic_write_text(leaderboard, md, overwrite=True)
    return md


def main(cfg: Optional[EvidenceConfig] = None) -> dict | int:
    if cfg is None:
        from fixture_bench.cards import renamed_task_flags

        cfg = tyro.cli(EvidenceConfig, args=renamed_task_flags(sys.argv[1:], "fixture-bench evidence"))
    if cfg.render_only:
        try:
            print(regenerate(cfg))
        except ValueError as e:  # a missing or bad results folder is one line naming it, not a traceback
            print(f"fixture-bench evidence: {e}", file=sys.stderr)
            return 2
        return {}
    t0 = time.perf_counter()
    print(f"funnel evidence: {cfg.env_id}, {cfg.seeds} seeds from {cfg.first_seed}", flush=True)
    plan, _, results_dir, _ = _resolved(cfg)
    machine = provenance.describe_machine()  # before the episodes: the code that ran, not a commit made meanwhile
    rows, params = run_conditions(cfg)
    at_end = provenance.git_state()
    if (at_end.get("commit"), at_end.get("dirty")) != (machine["git"].get("commit"), machine["git"].get("dirty")):
        machine["git_at_write"] = at_end  # the checkout changed while the episodes ran
    if machine["git"].get("dirty") is False and at_end.get("dirty"):
        machine["git"] = {**machine["git"], "dirty": True, "dirty_files": at_end.get("dirty_files", [])}
    result = {
        "schema": SCHEMA, "kind": "funnel", "env_id": cfg.env_id, "date_utc": provenance.utc_timestamp(),
        "wall_time_s": time.perf_counter() - t0,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
        "command": "fixture-bench evidence" + ("" if cfg.env_id == EvidenceConfig.env_id else f" --task {cfg.env_id}")
        + ("" if cfg.seeds == 40 else f" --seeds {cfg.seeds}")
        + ("" if cfg.probe is None else f" --probe {cfg.probe}")
        + ("" if cfg.searches is None else " --searches " + " ".join(cfg.searches))
        + ("" if cfg.results_dir is None else f" --results-dir {cfg.results_dir}")
        + ("" if cfg.leaderboard is None else f" --leaderboard {cfg.leaderboard}")
        + ("" if cfg.env_kwargs_json == "{}" else f" --env-kwargs-json '{cfg.env_kwargs_json}'")
        + ("" if cfg.control_mode is None else f" --control-mode {cfg.control_mode}")
        + (" --tcp-relative-actions" if cfg.tcp_relative_actions else "")
        + (" --accumulated-target-policies" if cfg.accumulated_target_policies else ""),
        "machine": machine, "physics": params, "conditions": rows,
        "summary": summarize(rows, plan, policy_set(cfg, plan, _resolved(cfg)[1])[0]),
    }
    path = store.write_result(results_dir, provenance.host_kind(machine), result)
    try:
        regenerate(cfg)
    except ValueError as e:  # the run is saved; say so before the reason the table was not remade
        raise ValueError(f"wrote {path}, but did not regenerate the table: {e}") from e
    s = result["summary"]
    print(f"wrote {path}\nprobe optimal {s['probe_optimal']:.2f}, none {s['probe_none']:.2f}, blocking "
          f"{s['probe_blocking']:.2f}, suboptimal {s['probe_suboptimal']:.2f}; best no-fixture search "
          f"{s['best_search']} {s['best_search_none']:.2f}; gap {s['probe_minus_best_search']:.2f}")
    return result


if __name__ == "__main__":
    out = main()
    raise SystemExit(out if isinstance(out, int) else 0)


def __getattr__(name: str):
    # the module's names before the plans moved into the scripted files (docs/moves.md)
    if name == "FUNNEL_PLANS":
        return funnel_plans()
    if name == "TARGETS":
        return funnel_plan("FixturePegInsertion-v2").targets
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
