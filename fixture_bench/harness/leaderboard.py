"""``fixture-bench leaderboard``: regenerate ``leaderboards/README.md``, ``leaderboards/<task>.json`` and the
figures ``leaderboards/<task>_curves.png`` from the result files in ``leaderboards/results/<task>/``. Never edit
them by hand: they are derived data, replaced on every run.

Each ``<task>.json`` is ``{"task", "env_id", "entries": [...]}``, one entry per (learner, condition, profile):
``learner, condition, profile, metric, mean, ci95, seeds, finished, env_steps, steps_to_20pct, wall_time_s,
commit, hardware, learner_settings, env_id``: ``mean`` is the final metric's mean over seeds, ``ci95`` its 95% stratified-bootstrap CI
(rliable), ``steps_to_20pct`` the first evaluated step at which the seed-mean learning curve reaches 20%,
``wall_time_s`` the summed wall time of the entry's runs (training and evaluation), ``env_steps`` the fewest
training steps among its seeds, ``finished`` whether every seed trained for the card's whole budget, ``learner_settings`` the runs' learner
hyperparameters that differ from the learner's defaults (the card's ``[learners.<name>]`` and ``--learner-args``),
``env_id`` the env ID(s) its runs measured (the card's, or an earlier version its ``[carried_results]`` carries),
``first_evaluation_seed`` the seed of its runs' first evaluation episode (the others follow it),
``wilson95_over_episodes`` for a one-seed entry (the probe's) whose metric is a per-episode success, the 95% Wilson
interval of its success rate over the final checkpoint's episodes (its ``ci95`` over one seed has zero width), else
None. An outside method's entry (``fixture-bench evaluate --policy``) leads with ``source: "outside"`` and
``outside_learner`` (its name and version; its settings are its ``learner_settings``), and its README row says
*outside*; the built-in learners' entries carry neither. A task variant's entry (``train --task-config-json``; its
learner names the variant, ``sac+grip_force_limit_n-70``) adds ``task_config_changed``, the fields its runs changed.
The README's tables leave ``commit`` and ``hardware`` to the JSON. A task whose card marks it a negative control
(``[negative_control]``: its fixture does not funnel) adds ``negative_control: {reason, docs}`` after ``env_id`` and
``negative_control: true`` to each entry; its README heading ends in "— negative control", a line under the metric
line gives the reason and links the page, and every row of its tables ends in a *negative control* cell. A task
without the table renders as before.

Order, so that a rebuild gives the same bytes: the README's sections follow the cards sorted by name
(``list_cards``); within a task, entries are sorted by learner, profile, then condition (``none``, ``suboptimal``,
``optimal``, then the others by name). A result file that ran from a checkout with uncommitted code
(``provenance.dirty``) raises unless ``--accept-dirty``; kept, its commit reads ``<hash> (dirty, accepted)``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import tyro

from fixture_bench.cards import LEARNED_CONDITION, REQUIRED_CONDITIONS, TaskCard, list_cards, resolve_task
from fixture_bench.harness import stats
from fixture_bench.harness.removal import CONTEXT_SUFFIX, distance_at, is_removal_condition
from fixture_bench.results.store import load_task_results
from fixture_bench.io import atomic_write_json, atomic_write_with, check_results_folder, path_inside
from fixture_bench.results.tables import markdown_table
from fixture_bench.results.provenance import DIRTY_ACCEPTED, commit_label, refuse_dirty, result_git
from fixture_bench.io import atomic_write_text
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir, results_dir as default_results_dir

CONDITION_COLORS = {"none": "C3", "suboptimal": "C1", "optimal": "C2"}
"""One colour per condition in the figures (red, orange, green); each learner has its own panel."""
TRIALS = 5
"""The paper's simulation table: each method's final policy in 5 trials with perturbed object positions (k/5);
here the first 5 evaluation episodes (seeds) of the final checkpoint, per training seed."""


@dataclass
class LeaderboardConfig:
    """Regenerate the leaderboard files from the result files."""

    results_dir: Path = field(default_factory=default_results_dir)
    """Folder of the task folders of result files."""
    out_dir: Path = field(default_factory=default_leaderboards_dir)
    """Where README.md, <task>.json and <task>_curves.png are written."""
    cards: tuple[str, ...] = ()
    """Task cards (names, env IDs or .toml paths) to include; default every installed card."""
    accept_dirty: bool = False
    """Keep result files that ran from a checkout with uncommitted code (their rows say 'dirty, accepted'); without it
    such a file raises."""


def learner_label(r: dict) -> str:
    """The learner's name in the leaderboard: ``r["learner"]``, with `` @ <control mode>`` where the run used another
    control mode than its task's default (an opt-in mode such as the peg's impedance mode, or an unsupported one), and
    `` @ <field> = <value>, ...`` where it ran a task variant (its recorded ``task_config_changed``), so its rows are
    never pooled with the default's; a name that already holds ``+<mode>`` or ends in the variant's suffix
    (``fixture-bench train --control-mode`` / ``--task-config-json``: ``sac+grip_force_limit_n-70``) is kept as it is."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    from fixture_bench.harness.evaluate import task_variant_suffix
    from fixture_bench.results.tables import task_variant_text

    name = r["learner"]
    mode = r.get("control_mode")  # results from before control modes were recorded ran the default
    spec = REGISTERED_ENVS.get(r.get("env_id"))
    default = getattr(getattr(spec, "cls", None), "default_control_mode", None)
    apart = mode is not None and (r.get("control_mode_supported") is False or (default is not None and mode != default))
    named = mode in name.split("+")[1:]  # the harness's --control-mode names the mode in the learner already
    label = f"{name} @ {mode}" if apart and not named else name
    variant = r.get("task_config_changed") or {}  # results without it ran the task as it ships
    if variant and not name.endswith("+" + task_variant_suffix(variant)):
        label += f" @ {task_variant_text(variant, True)}"
    return label


def _groups(results: list[tuple[Path, dict]]) -> dict[tuple[str, str, str], list[dict]]:
    out: dict[tuple[str, str, str], list[dict]] = {}
    for _, r in results:
        out.setdefault((learner_label(r), r["condition"], r["profile"]), []).append(r)
    for rs in out.values():
        rs.sort(key=lambda r: r["seed"])
    return out


def _joined(values) -> str:
    vals = sorted({str(v) for v in values})
    return vals[0] if len(vals) == 1 else "mixed: " + ", ".join(vals)


def _commit(r: dict) -> str:
    return commit_label(result_git(r), digits=12)


def _first_evaluation_seed(r: dict) -> int | str:
    # every harness result records it; a hand-made one (a test's, an outside policy's) may not, and says so
    return (r.get("evaluation") or {}).get("first_evaluation_seed", "unknown")


def learner_settings(r: dict) -> str:
    """The run's learner settings that differ from the learner's defaults (``utd_ratio=2.0``), from the training
    config the result file keeps (a removal run's: its source run's, which it continues with); ``default`` if none,
    ``-`` for a result without a training run of ours."""
    from fixture_bench.learners import LEARNERS, hyperparameter_defaults

    if r.get("source") == "outside":  # the submitter's settings, as given
        settings = r["outside_learner"]["settings"]
        return ", ".join(f"{k}={v!r}" for k, v in sorted(settings.items())) or "not given"
    training = r.get("training") or {}
    config = training.get("config") or training.get("from_config")  # a removal run inherits its source run's settings
    if not config or config.get("algo") not in LEARNERS:
        return "-"
    diff = []
    for name, d in hyperparameter_defaults(config["algo"]).items():
        d = list(d) if isinstance(d, tuple) else d  # as the JSON config stores it
        if name in config and config[name] != d:
            diff.append(f"{name}={config[name]!r}")
    return ", ".join(diff) or "default"


def _order(key: tuple[str, str, str]) -> tuple:
    learner, cond, profile = key
    ci = REQUIRED_CONDITIONS.index(cond) if cond in REQUIRED_CONDITIONS else len(REQUIRED_CONDITIONS)
    return (learner, profile, ci, cond)


def seed_mean_curve(runs: list[dict], metric: str) -> list[tuple[int, float, float, float]]:
    """The result files' held-out learning curves of ``metric`` over seeds: ``(step, mean, min, max)`` at the steps
    every seed evaluated (``stats.mean_curve``)."""
    return stats.mean_curve([[(row["step"], row[metric]) for row in r["curve"]] for r in runs])


def steps_to_20pct(curve: list[tuple[int, float, float, float]]) -> Optional[int]:
    """The first step at which a ``seed_mean_curve``'s mean reaches ``stats.THRESHOLD``; None if it never does."""
    return stats.steps_to_threshold([(s, m) for s, m, _, _ in curve])


def wilson_over_episodes(card: TaskCard, runs: list[dict]) -> Optional[list[float]]:
    """The 95% Wilson interval over the final checkpoint's episodes of a one-seed entry whose metric is a success
    per episode (0 or 1); None for several seeds (their CI is the bootstrap's over seeds) or a non-binary metric."""
    from fixture_bench.harness.stats import wilson_interval

    if len(runs) != 1:
        return None
    eps = runs[0]["curve"][-1].get(f"episode_{card.metric}")
    if not eps or any(v not in (0, 1) for v in eps):
        return None
    lo, hi = wilson_interval(int(sum(eps)), len(eps))
    return [lo, hi]


def source_of(runs: list[dict]) -> dict:
    """An entry's ``source`` and, for an outside method, ``outside_learner`` (name and version; settings are in
    ``learner_settings``); {} for the built-in learners (their entries carry neither). Its seeds must agree."""
    kinds = {r.get("source", "builtin") for r in runs}
    if len(kinds) != 1:
        raise ValueError(f"the seeds of one row mix sources {sorted(kinds)}: an outside method takes its own learner name")
    if kinds != {"outside"}:
        return {}
    who = {(r["outside_learner"]["name"], r["outside_learner"]["version"]) for r in runs}
    return {"source": "outside", "outside_learner": {"name": _joined(n for n, _ in who), "version": _joined(v for _, v in who)}}


def learner_cell(e: dict) -> str:
    """The learner's name; an outside method's says so, with its version."""
    if e.get("source") != "outside":
        return e["learner"]
    return f"{e['learner']} (outside: {e['outside_learner']['version']})"


NEGATIVE_CONTROL = "negative control"
"""The label of a negative-control task's heading and of each of its rows (its card's ``[negative_control]``)."""


def entry(card: TaskCard, key: tuple[str, str, str], runs: list[dict]) -> dict:
    learner, cond, profile = key
    finals = [r["final"][card.metric] for r in runs]
    mean, ci = stats.mean_ci(finals)
    curve = seed_mean_curve(runs, card.metric)
    return source_of(runs) | {
        "learner": learner, "condition": cond, "profile": profile, "metric": card.metric,
        "mean": mean, "ci95": [ci[0], ci[1]], "seeds": len(runs),
        "finished": all(r["finished"] for r in runs),
        "env_steps": min(r["env_steps"] for r in runs),
        "steps_to_20pct": steps_to_20pct(curve),
        "wall_time_s": round(sum(r["wall_time_s"] for r in runs), 1),
        "commit": _joined(_commit(r) for r in runs),
        "hardware": _joined(r["provenance"]["hardware"] for r in runs),
        "env_id": _joined(r["env_id"] for r in runs),
        "learner_settings": _joined(learner_settings(r) for r in runs),
        "first_evaluation_seed": _joined(_first_evaluation_seed(r) for r in runs),
        "wilson95_over_episodes": wilson_over_episodes(card, runs),
        # a task variant's rows (their learner names it) say which fields it changed; the task's own rows as they were
        **({"task_config_changed": runs[0]["task_config_changed"]} if runs[0].get("task_config_changed") else {}),
        # an entry copied out of its task's file still says its task is a negative control
        **({"negative_control": True} if card.negative_control is not None else {}),
    }


def task_leaderboard(card: TaskCard, results: list[tuple[Path, dict]]) -> dict:
    groups = _groups(results)
    marked = {"negative_control": card.negative_control.as_dict()} if card.negative_control is not None else {}
    return {"task": card.name, "env_id": card.env_id, **marked,
            "entries": [entry(card, k, groups[k]) for k in sorted(groups, key=_order)]}


def _save_figure(fig, path: Path) -> Path:
    """Write the figure atomically (a PNG beside the leaderboard is never half written) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    try:
        return atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), what="figure")
    finally:
        plt.close(fig)


def plot_curves(card: TaskCard, groups: dict, path: Path) -> Path:
    """The paper's Fig. 4: a grid of panels, one per learner (its reward track in its name: ``sac+dense``) and
    profile, each with its conditions: the seed mean and its 95% stratified-bootstrap CI band over seeds
    (``stats.mean_curve_ci``, fixed seed); an untrained learner (the probe, one seed) as a dotted horizontal line
    with its Wilson band over episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    budget = card.protocol.training_steps
    extra_conds = sorted({k[1] for k in groups} - set(CONDITION_COLORS))
    colors = {**CONDITION_COLORS, **{c: f"C{4 + i}" for i, c in enumerate(extra_conds)}}
    # removal runs' steps count from the removal's start: plot_removal draws them
    keys = sorted((k for k in groups if not is_removal_condition(k[1])), key=_order)
    panels = sorted({(k[0], k[2]) for k in keys})
    ncols = min(3, max(1, len(panels)))
    nrows = max(1, -(-len(panels) // ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.8 * nrows), squeeze=False, sharey=True)
    wilson_drawn = False
    for ax, (learner, profile) in zip(axes.ravel(), panels):
        for key in (k for k in keys if (k[0], k[2]) == (learner, profile)):
            cond = key[1]
            runs = groups[key]
            label = f"{cond} ({len(runs)} seed{'s' if len(runs) > 1 else ''})"
            if all(r["env_steps"] == 0 for r in runs):  # untrained: one value for the whole budget
                value = seed_mean_curve(runs, card.metric)[0][1]
                ax.hlines(value, 0, budget, linestyles=(0, (1, 1.5)), lw=2, colors=colors[cond], label=label)
                w = wilson_over_episodes(card, runs)
                if w is not None:
                    wilson_drawn = True
                    ax.fill_between([0, budget], [w[0]] * 2, [w[1]] * 2, color=colors[cond], alpha=0.12)
                continue
            curve = stats.mean_curve_ci([[(row["step"], row[card.metric]) for row in r["curve"]] for r in runs])
            steps = [c[0] for c in curve]
            ax.plot(steps, [c[1] for c in curve], marker="o", ms=2.5, color=colors[cond], label=label)
            ax.fill_between(steps, [c[2] for c in curve], [c[3] for c in curve], color=colors[cond], alpha=0.18)
        ax.axhline(stats.THRESHOLD, color="grey", lw=0.8, ls=":")
        ax.set_xlim(0, budget)
        ax.set_ylim(-0.02, 1.02)
        outside = any(r.get("source") == "outside" for k in keys if (k[0], k[2]) == (learner, profile) for r in groups[k])
        ax.set_title(f"{learner} ({profile}{', outside' if outside else ''})", fontsize=10)
        ax.set_xlabel("training env steps")
        ax.legend(fontsize=7, loc="best")  # curves rise or stay flat by task: a fixed corner hid some of them
    for ax in axes[:, 0]:
        ax.set_ylabel(f"{card.metric} (held-out episodes)")
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"{card.name} ({card.env_id}): learning curves, band = 95% stratified-bootstrap CI over seeds"
                 + (" (one seed, untrained: Wilson over episodes)" if wilson_drawn else ""), fontsize=11)
    return _save_figure(fig, path)


REMOVAL_COLORS = {"removal": "C3", "removal+pf": "C2", "removal+pf-fade": "C0"}


def plot_removal(card: TaskCard, groups: dict, path: Path) -> Path:
    """The removal curriculum's runs: per variant, the seed mean of the held-out evaluation after each evaluated
    checkpoint (markers; in the world the policy ends in) and of the training episodes' success (thin line), with
    the fixture's scheduled distance on a second axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fixture_bench.cards import RemovalProtocol

    fig, ax = plt.subplots(figsize=(9, 6))
    ax2 = ax.twinx()
    end = 0
    held, trained = [], []
    for key in sorted((k for k in groups if is_removal_condition(k[1])), key=_order):
        learner, variant, profile = key
        runs = groups[key]
        color = REMOVAL_COLORS[variant.removesuffix(CONTEXT_SUFFIX)]
        curve = stats.mean_curve_ci([[(row["step"], row[card.metric]) for row in r["curve"]] for r in runs])
        held.extend(ax.plot([c[0] for c in curve], [c[1] for c in curve], marker="s" if variant.endswith(CONTEXT_SUFFIX) else "o",
                            ms=4, color=color, ls="--" if variant.endswith(CONTEXT_SUFFIX) else "-",
                            label=f"{learner} / {variant} ({profile}, {len(runs)} seeds), in {runs[0]['training']['evaluated_in']}"))
        ax.fill_between([c[0] for c in curve], [c[2] for c in curve], [c[3] for c in curve], color=color, alpha=0.12)
        train = stats.mean_curve([[(row["step"], row["success_rate"]) for row in r["training"]["training_curve"]] for r in runs])
        if train:
            trained.extend(ax.plot([c[0] for c in train], [c[1] for c in train], lw=0.8, color=color, alpha=0.7,
                                   label=f"{variant}"))
        protocol = RemovalProtocol(**runs[0]["training"]["removal"])
        end = max(end, protocol.total_steps)
        steps = list(range(0, protocol.total_steps + 1, max(1, protocol.interval_steps // 20)))
        ax2.plot(steps, [distance_at(protocol, s) * 100 for s in steps], color="grey", lw=1, ls="--")
    ax2.set_ylabel("fixture's retreat from its optimal pose (cm, dashed)")
    ax.set_xlim(0, end)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("training env steps since the removal began")
    ax.set_ylabel(f"{card.metric}")
    ax.set_title(f"{card.name}: fixture removal (band = 95% stratified-bootstrap CI over seeds)")
    # below the axes: inside them it hid the schedule's last steps (the second axis takes the right side)
    # two legend groups: the held-out evaluation (the metric) apart from the training episodes' success
    first = ax.legend(handles=held, title="held-out evaluation (markers)", fontsize=7, title_fontsize=8,
                      loc="upper left", bbox_to_anchor=(0.0, -0.12))
    ax.add_artist(first)
    if trained:
        ax.legend(handles=trained, title="training episodes, last 20 (thin lines)", fontsize=7, title_fontsize=8,
                  loc="upper right", bbox_to_anchor=(1.0, -0.12))
    return _save_figure(fig, path)


def _placement_cell(placement: dict) -> str:
    cell = placement.get("qnet", "–")
    return f"{cell} (feasible poses only)" if placement.get("feasible_only") else cell


def _ci_cell(e: dict) -> str:
    w = e.get("wilson95_over_episodes")
    if w is not None:  # one seed: the bootstrap over seeds is degenerate, the episodes carry the uncertainty
        return f"{e['mean']:.2f} [{w[0]:.2f}, {w[1]:.2f}] (Wilson, 1 seed)"
    if e["seeds"] == 1:  # a metric that is not a success per episode has no interval over one seed's episodes here
        return f"{e['mean']:.2f} (1 seed, no interval)"
    return f"{e['mean']:.2f} [{e['ci95'][0]:.2f}, {e['ci95'][1]:.2f}]"


def render_task(card: TaskCard, board: dict, groups: dict, png_name: str) -> str:
    es = board["entries"]
    negative = card.negative_control is not None

    def table(headers, rows):
        # a negative control's every row says so, so that a row copied alone still does
        if not negative:
            return markdown_table(headers, rows)
        return markdown_table([*headers, NEGATIVE_CONTROL], [[*row, NEGATIVE_CONTROL] for row in rows])

    out = [f"## {card.name} ({card.env_id}){' — ' + NEGATIVE_CONTROL if negative else ''}\n",
           f"Metric: `{card.metric}` at the final checkpoint, mean over seeds with a 95% stratified-bootstrap CI "
           f"(rliable); IQM where there are >= {stats.IQM_MIN_SEEDS} seeds. Budget {card.protocol.training_steps} "
           f"env steps, a checkpoint every {card.protocol.checkpoint_interval_steps}; each evaluated checkpoint runs "
           f"the profile's episodes on the card's held-out evaluation seeds, every episode the full "
           f"{card.max_episode_steps} steps (terminations ignored). Learner `probe` is the card's scripted probe "
           f"(`{card.scripted_probe}`, no training; deterministic given the evaluation seeds, so one seed); its "
           f"`none` row is that fixture probe without its fixture, not the strongest no-fixture strategy, which the "
           f"funnel tables ([funnel](funnel.md) and the per-task ones beside it) measure. A one-seed row's interval, marked "
           f"*(Wilson, 1 seed)*, is the 95% Wilson interval of its success rate over its episodes (a metric that is "
           f"not a success per episode gets none: *1 seed, no interval*). Each row's commit(s) "
           f"and hardware are in [{card.name}.json]({card.name}.json) (`commit`, `hardware`).\n"]
    if negative:
        out.append(card.negative_control.markdown_line("leaderboards"))  # README.md lies in leaderboards/
    if not es:
        out.append("No results yet.\n")
        return "\n".join(out)
    rows = []
    for e in es:
        runs = groups[(e["learner"], e["condition"], e["profile"])]
        iqm = stats.iqm_ci([r["final"][card.metric] for r in runs])
        at_end = sum(r["final"]["success_at_end"] for r in runs) / len(runs)
        rows.append([learner_cell(e), e["condition"], e["profile"], _ci_cell(e),
                     None if iqm is None else f"{iqm[0]:.2f} [{iqm[1][0]:.2f}, {iqm[1][1]:.2f}]", round(at_end, 3),
                     e["seeds"], runs[0]["final"]["episodes"], e["first_evaluation_seed"], e["finished"], e["env_steps"], e["steps_to_20pct"], round(e["wall_time_s"]),
                     e["learner_settings"], e["env_id"]])
    out.append(table(["learner", "condition", "profile", f"{card.metric} [95% CI]", "IQM [95% CI]",
                               "success_at_end", "seeds", "episodes per seed", "first evaluation seed", "finished", "env steps", "steps to 20%", "wall time s",
                               "learner settings", "env ID"], rows))
    dirty = [e for e in es if DIRTY_ACCEPTED in e["commit"]]
    if dirty:  # the commit left the table for the JSON; a row kept from uncommitted code must still say so here
        out.append("Rows from a checkout with uncommitted code, kept by `--accept-dirty` (their commit reads "
                   f"*({DIRTY_ACCEPTED})* in the JSON): "
                   + "; ".join(f"{e['learner']} / {e['condition']} / {e['profile']}" for e in dirty) + ".\n")
    for old, modes in card.carried_results.items():
        out.append(f"Rows of {old} stand for {card.env_id} in the {' and '.join(modes)} track (the card's "
                   f"`[carried_results]`: same physics, observations and success, and that reward unchanged).\n")
    # the fixture's effect: optimal against none, per learner and profile
    eff = []
    by = {(e["learner"], e["condition"], e["profile"]): e for e in es}
    for (learner, cond, profile), e in by.items():
        if cond != "optimal" or (learner, "none", profile) not in by:
            continue
        n = by[(learner, "none", profile)]
        p, pci = stats.probability_of_improvement([r["final"][card.metric] for r in groups[(learner, "optimal", profile)]],
                                                  [r["final"][card.metric] for r in groups[(learner, "none", profile)]])
        if e["env_steps"] == 0 or n["env_steps"] == 0:
            sp = "– (not trained)"
        else:
            _, sp = stats.speedup(e["steps_to_20pct"], n["steps_to_20pct"], card.protocol.training_steps)
        eff.append([learner, profile, _ci_cell(e), _ci_cell(n), f"{p:.2f} [{pci[0]:.2f}, {pci[1]:.2f}]",
                    e["steps_to_20pct"], n["steps_to_20pct"], sp])
    if eff:
        out.append("\n### The optimal fixture against none\n\nP(optimal > none): rliable's probability of improvement "
                   "over seeds with its 95% CI. Speed-up: env steps to 20% without the fixture over steps with it "
                   "(`>=`: no fixture never reached 20% within the budget).\n")
        out.append(table(["learner", "profile", "optimal", "none", "P(optimal > none) [95% CI]",
                                   "steps to 20% optimal", "steps to 20% none", "speed-up"], eff))
    # the learned placement against the optimal fixture (issue target: >= 90% of the optimal fixture's metric)
    learned = []
    for (learner, cond, profile), e in by.items():
        if cond != LEARNED_CONDITION or (learner, "optimal", profile) not in by:
            continue
        o = by[(learner, "optimal", profile)]
        runs = groups[(learner, cond, profile)]
        rows_ = [r["curve"][-1] for r in runs]
        placed = [x for row in rows_ for x in row.get("episode_final_placement_feasible", [])]
        err = [x for row in rows_ for x in row.get("episode_final_placement_error_xy_m", [])]
        ratio = "–" if o["mean"] == 0 else f"{e['mean'] / o['mean']:.2f}"
        if o["first_evaluation_seed"] != e["first_evaluation_seed"]:  # a ratio over different episodes compares nothing
            ratio = f"– (optimal from seed {o['first_evaluation_seed']})"
        learned.append([learner, profile, _ci_cell(e), _ci_cell(o), ratio,
                        f"{int(sum(placed))}/{len(placed)}" if placed else "–",
                        f"{1000 * float(np.median(err)):.1f}" if err else "–",
                        _placement_cell(runs[0].get("training", {}).get("placement", {}))])
    if learned:
        out.append("\n### The learned placement against the optimal fixture\n\nCondition `learned`: for each episode "
                   "(a trained learner's training episodes too), the pose a fitted Q_w + CEM chose from that episode's "
                   "context (`fixture-bench learned`; *feasible poses only*: the CEM searched only poses that fit the "
                   "scene, `--feasible-only`). "
                   "Placed: episodes whose chosen pose fitted the scene (the others ran without a fixture). Error: the "
                   "chosen pose's (x, y) distance to the scene's optimal one, median over episodes.\n")
        out.append(table(["learner", "profile", "learned", "optimal", "learned / optimal", "placed",
                                   "median (x, y) error mm", "Q-network"], learned))
    # cross-evaluation of optimal-trained policies
    cross = []
    for (learner, cond, profile), runs in sorted(groups.items(), key=lambda kv: _order(kv[0])):
        evaluated = sorted({c for r in runs for c in r["cross_evaluation"]})
        for c in evaluated:
            vals = [r["cross_evaluation"][c][-1][card.metric] for r in runs if c in r["cross_evaluation"]]
            m, ci = stats.mean_ci(vals)
            cross.append([learner, cond, c, profile, f"{m:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]", len(vals)])
    if cross:
        out.append("\n### Cross-evaluation\n\nPolicies trained with one fixture, evaluated (final checkpoint) in "
                   "another version of the task (the paper's three versions). The policies' state holds the fixture's "
                   "pose and presence, which were constant in training: in `none` it says the fixture is absent and in "
                   "`suboptimal` its pose moves 1 cm, inputs the policy never saw (its observation normalizer, having "
                   "seen them constant, takes them to its clip value), so a failure there is the observation's as much "
                   "as the physics'.\n")
        out.append(table(["learner", "trained with", "evaluated in", "profile", f"{card.metric} [95% CI]",
                                   "seeds"], cross))
    # the paper's simulation table
    trials = []
    for (learner, cond, profile), runs in sorted(groups.items(), key=lambda kv: _order(kv[0])):
        ks = []
        for r in runs:
            eps = r["curve"][-1]["episode_success_once"][:TRIALS]
            ks.append(f"{sum(eps)}/{len(eps)}")
        trials.append([learner, cond, profile, ", ".join(ks)])
    out.append(f"\n### {TRIALS} trials with perturbed object positions\n\nThe final policy on the first {TRIALS} "
               "held-out evaluation episodes (each a different hole position, start pose, grasp and estimate "
               "error), k/5 per training seed (the paper's simulation results table).\n")
    out.append(table(["learner", "condition", "profile", f"k/{TRIALS} per seed"], trials))
    out.append(f"\n![learning curves of {card.name}]({png_name})\n")
    removal = [e for e in es if is_removal_condition(e["condition"])]
    if removal:
        rows = []
        for e in removal:
            runs = groups[(e["learner"], e["condition"], e["profile"])]
            sched = runs[0]["training"]["removal"]
            rows.append([learner_cell(e), e["condition"], e["profile"], _ci_cell(e), e["seeds"], runs[0]["training"]["evaluated_in"],
                         f"{sched['step_m'] * 100:.0f} cm / {sched['interval_steps']} steps to {sched['distance_m'] * 100:.0f} cm, "
                         f"then {sched['after_steps']}", e["finished"]])
        out.append("\n### Fixture removal\n\nFrom the SAC policies trained with the optimal fixture (rows above), "
                   "training went on while the physical fixture retreated (`fixture-bench removal`); the metric is the "
                   "final checkpoint's on the held-out episodes with the fixture gone (`removed`; `removed_field`: the "
                   "field kept at the fixture's original pose, the `removal+pf` policies' world). `-context`: the "
                   "field's shape inferred from the context depth image with the fixture in place, not the spec's. "
                   "*finished*: the card's own schedule (a compressed one is not).\n")
        out.append(table(["learner", "variant", "profile", f"{card.metric} after removal [95% CI]", "seeds",
                                   "evaluated in", "schedule", "finished"], rows))
        out.append(f"\n![fixture removal of {card.name}]({png_name.replace('_curves.png', '_removal.png')})\n")
    return "\n".join(out)


def standing_results(card: TaskCard, results: list[tuple[Path, dict]]) -> list[tuple[Path, dict]]:
    """The results unchanged if each was measured on the card's env ID or on one its ``[carried_results]`` carries
    for that reward mode; otherwise ``ValueError`` naming the file: a result of a task version whose physics or
    reward differ must not join the board silently."""
    for path, r in results:
        if not card.result_stands(r["env_id"], r["reward_mode"]):
            carried = "; ".join(f"{k}: {', '.join(v)}" for k, v in card.carried_results.items()) or "none"
            raise ValueError(f"{path}: a result of {r['env_id']} with reward_mode={r['reward_mode']!r}; card {card.name!r} "
                             f"is {card.env_id} and carries results of earlier versions for: {carried} "
                             f"(move the file to leaderboards/experiments/ or rerun it)")
    return results


COMMAND = "fixture-bench leaderboard"


def regenerate(results_dir: Path, out_dir: Path, cards: tuple[TaskCard, ...] = (), accept_dirty: bool = False) -> list[Path]:
    """Write each card's ``<task>.json`` and figure (default: every installed card), and the README; returns the
    paths written. The README's sections follow the cards' order: ``cards`` as given, else ``list_cards()`` (sorted
    by card name). A result from a dirty checkout raises unless ``accept_dirty`` (``refuse_dirty``), checked for every
    card before anything is written."""
    cards = tuple(cards) or list_cards()
    # every result file is read and checked before the first table is replaced: a bad folder leaves them all as they were
    check_results_folder(results_dir, "*/*.json")
    loaded = [(card, standing_results(card, load_task_results(results_dir, card.name))) for card in cards]
    if not any(results for _, results in loaded):
        raise ValueError(f"results folder {results_dir} holds no result of the task(s) {', '.join(c.name for c in cards)} "
                         "(<task>/*.json); nothing was regenerated, every existing table is left as it was")
    refuse_dirty([x for _, results in loaded for x in results], accept_dirty, COMMAND)
    written, parts = [], []
    for card, results in loaded:
        board = task_leaderboard(card, results)
        written.append(atomic_write_json(path_inside(out_dir, f"{card.name}.json", what="task card name"), board,
                                         overwrite=True))
        groups = _groups(results)
        png = path_inside(out_dir, f"{card.name}_curves.png", what="task card name")
        if groups:
            written.append(plot_curves(card, groups, png))
        if any(is_removal_condition(k[1]) for k in groups):
            written.append(plot_removal(card, groups, path_inside(out_dir, f"{card.name}_removal.png", what="task card name")))
        parts.append(render_task(card, board, groups, png.name))
    command = COMMAND + (" --accept-dirty" if accept_dirty else "")
    text = (f"<!-- GENERATED by `{command}` from leaderboards/results/<task>/*.json. Do not edit by hand. -->\n"
            f"# Leaderboards\n\nGenerated by `{command}` from the result files in "
            "`leaderboards/results/<task>/` (one per run: `<learner>__<condition>__<profile>__seed<k>.json`); do not "
            "edit by hand. Sections follow the task cards sorted by name; within a section, rows are sorted by learner, "
            "profile, then condition (none, suboptimal, optimal, then the others by name). A row listed under its table "
            f"as *({DIRTY_ACCEPTED})* ran from a checkout with uncommitted code and is shown only because the table was "
            "regenerated with `--accept-dirty`. Each row's provenance (commits, hardware) is in `<task>.json`. Add a row with `fixture-bench train` (SAC, PPO), `fixture-bench evaluate --learner probe`, "
            "or, for your own method's checkpoints, `fixture-bench evaluate --policy MODULE:FACTORY --checkpoints DIR` "
            "(its rows say *outside*; [docs/submit.md](../docs/submit.md)); `baselines/reproduce.py` reruns them all. "
            "Rows are the sparse-reward track unless the learner carries `+dense` (the task's shaped reward, trained "
            "with terminations ignored: a success pays its reward every step it holds). Other tables in this folder: "
            "[funnel](funnel.md), [throughput](throughput.md), [robustness](robustness.md), [bandits](bandits.md).\n\n"
            + "\n".join(parts))
    readme = atomic_write_text(out_dir / "README.md", text, overwrite=True, what="leaderboard README")
    written.append(readme)
    return written


def _main(cfg: LeaderboardConfig) -> list[Path]:
    out_dir = Path(cfg.out_dir)
    cards = tuple(resolve_task(c, "--cards") for c in cfg.cards)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out-dir {out_dir} is a file, not a folder")
    check_results_folder(cfg.results_dir, "*/*.json")  # before the out-dir is created
    created = not out_dir.exists()
    if created:
        if not out_dir.parent.is_dir():
            raise ValueError(f"--out-dir {out_dir}: its parent folder {out_dir.parent} does not exist (only the "
                             "out-dir itself is created)")
        out_dir.mkdir()
        print(f"created {out_dir}")
    try:
        paths = regenerate(Path(cfg.results_dir), out_dir, cards, cfg.accept_dirty)
    except BaseException:
        if created and not any(out_dir.iterdir()):
            out_dir.rmdir()  # a refused regeneration leaves no empty folder behind
        raise
    for p in paths:
        print(f"wrote {p}")
    return paths


def main(cfg: LeaderboardConfig) -> list[Path] | int:
    try:
        return _main(cfg)
    except ValueError as e:
        print(f"fixture-bench leaderboard: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    out = main(tyro.cli(LeaderboardConfig))
    raise SystemExit(out if isinstance(out, int) else 0)
