"""Regret benchmark of the bandits on fixture-like 3-D landscapes (not a test).

    fixture-bench bandits                      # all landscapes and algorithms, 15 seeds, T = 400
    fixture-bench bandits --seeds 10 --algos smoothed_zooming ucb1_grid uniform
    fixture-bench bandits --render-only        # regenerate the table and the figure

For every landscape (``fixture_bench.bandits.landscapes``) and seed ``s``: the landscape's instance ``s`` (where
the hole, bolt or slot is), and every algorithm built with seed ``s`` on the landscape's pose box, played for
``horizon`` rounds with Bernoulli rewards (success with the landscape's probability at the played pose).
Regret is the pseudo-regret: the sum over rounds of (best probability - probability at the played pose), so
the Bernoulli noise of the rewards does not enter the measure, only the choices. The reward stream of an
algorithm depends on (seed, landscape, algorithm) only, so running a subset of the algorithms reproduces their
numbers.

Target (issue 6): SmoothedZooming's mean regret at the horizon <= ``target_ratio`` (0.8) x that of the better
of UCB1Grid and UniformRandom. UCB1Grid runs at its default grid (2 points per dimension for T = 400 in 3-D)
and at 3, 4 and 6 points per dimension; the reference is the best of all those runs and UniformRandom,
chosen after the fact per landscape (and over all landscapes for the overall ratio): stricter than any one
grid.

The result, with the machine, git state, wall time and command, goes to
``leaderboards/results/bandits/<UTC>_<host>.json`` (never overwritten); ``leaderboards/bandits.md`` and
``leaderboards/bandits_regret.png`` are regenerated from the result files.
"""

from __future__ import annotations

import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Optional

import numpy as np

from fixture_bench.bandits.algorithms import SmoothedZooming, UCB1Grid, UniformRandom, Zooming
from fixture_bench.bandits.landscapes import LANDSCAPES
from fixture_bench.io import atomic_write_text, atomic_write_with, check_out_dir, check_results_folder
from fixture_bench.results.tables import _commit_cell, _machine_cell, check_leaderboards_dir, markdown_table
from fixture_bench.results.store import SCHEMAS, load_results, write_result
from fixture_bench.results.provenance import describe_machine, host_kind
from fixture_bench.results.provenance import DIRTY_ACCEPTED, refuse_dirty
from fixture_bench.io import leaderboards_dir as default_leaderboards_dir

KIND = "bandits"
SCHEMA = SCHEMAS[KIND].schema
REQUIRED_KEYS = SCHEMAS[KIND].required
TARGET_ALGO = "smoothed_zooming"
REFERENCE_PREFIXES = ("ucb1_grid", "uniform")


def _hoo(low, high, horizon, seed):
    from fixture_bench.bandits.external import PyXABHOO

    return PyXABHOO(low, high, horizon, seed)


def _paper_radius(low, high, horizon, seed):
    return SmoothedZooming(low, high, horizon, seed, radius_scale=math.sqrt(2.0 * math.log(max(horizon, 2))))


ALGO_SPECS: dict[str, tuple[Callable[..., Any], str]] = {
    "smoothed_zooming": (lambda lo, hi, T, s: SmoothedZooming(lo, hi, T, s), "SmoothedZooming, defaults (h 0.2, r(n) = h/sqrt(n+1))"),
    "smoothed_zooming_paper_radius": (_paper_radius, "SmoothedZooming with the paper's radius sqrt(2 log T/(n+1)), capped at h"),
    "smoothed_zooming_recount": (lambda lo, hi, T, s: SmoothedZooming(lo, hi, T, s, recount=True),
                                 "SmoothedZooming recounting each shrunk ball (Algorithm 1's lines 7-9 literally)"),
    "zooming": (lambda lo, hi, T, s: Zooming(lo, hi, T, s), "Zooming (ball centres, no smoothing), defaults"),
    "ucb1_grid": (lambda lo, hi, T, s: UCB1Grid(lo, hi, T, s), "UCB1Grid, default grid"),
    "ucb1_grid_m3": (lambda lo, hi, T, s: UCB1Grid(lo, hi, T, s, points_per_dim=3), "UCB1Grid, 3 points per dimension"),
    "ucb1_grid_m4": (lambda lo, hi, T, s: UCB1Grid(lo, hi, T, s, points_per_dim=4), "UCB1Grid, 4 points per dimension"),
    "ucb1_grid_m6": (lambda lo, hi, T, s: UCB1Grid(lo, hi, T, s, points_per_dim=6), "UCB1Grid, 6 points per dimension"),
    "uniform": (lambda lo, hi, T, s: UniformRandom(lo, hi, T, s), "UniformRandom"),
    "hoo": (_hoo, "PyXAB 0.3.0 T-HOO (nu 1, rho 0.5), outside reference"),
}
"""Label -> (factory(low, high, horizon, seed), description). The order fixes each algorithm's reward stream."""
AlgoName = Literal["smoothed_zooming", "smoothed_zooming_paper_radius", "smoothed_zooming_recount", "zooming", "ucb1_grid", "ucb1_grid_m3",
                   "ucb1_grid_m4", "ucb1_grid_m6", "uniform", "hoo"]
LandscapeName = Literal["peg_wall", "wrench_support", "slot_stop"]


@dataclass(frozen=True)
class BanditBenchConfig:
    """Settings of one bandit regret run."""

    seeds: int = 15
    """Seeds 0..seeds-1: each is one landscape instance and the algorithms' seed. The leaderboard wants >= 10."""
    horizon: int = 400
    """Rounds per run (the paper's T^f)."""
    landscapes: tuple[LandscapeName, ...] = ("peg_wall", "wrench_support", "slot_stop")
    """Which landscapes."""
    algos: tuple[AlgoName, ...] = tuple(ALGO_SPECS)  # type: ignore[assignment]
    """Which algorithms. ``hoo`` needs PyXAB; without it, it is skipped with the reason printed and recorded."""
    target_ratio: float = 0.8
    """SmoothedZooming's mean final regret wanted, as a fraction of the best reference's."""
    curve_stride: int = 5
    """Rounds between two stored points of the mean regret curve (the last round is always stored)."""
    leaderboards_dir: Path = field(default_factory=default_leaderboards_dir)
    """Folder with ``bandits.md``, ``bandits_regret.png`` and ``results/bandits/``."""
    write: bool = True
    """Write the result file and regenerate the table and figure (False: print only)."""
    render_only: bool = False
    """Run nothing: regenerate the table and figure from the existing result files."""
    accept_dirty: bool = False
    """Keep result files that ran from a checkout with uncommitted code in the table (marked 'dirty, accepted');
    without it such a file raises when the table is regenerated."""

    def __post_init__(self):
        for k in ("seeds", "horizon", "curve_stride"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"BanditBenchConfig.{k} must be an int >= 1, got {v!r}")
        if not self.landscapes or any(n not in LANDSCAPES for n in self.landscapes):
            raise ValueError(f"landscapes must be one or more of {', '.join(LANDSCAPES)}; got {self.landscapes!r}")
        if not self.algos or any(a not in ALGO_SPECS for a in self.algos):
            raise ValueError(f"algos must be one or more of {', '.join(ALGO_SPECS)}; got {self.algos!r}")
        if len(set(self.algos)) != len(self.algos) or len(set(self.landscapes)) != len(self.landscapes):
            raise ValueError(f"algos and landscapes must not repeat; got {self.algos!r}, {self.landscapes!r}")
        if not (isinstance(self.target_ratio, (int, float)) and 0 < self.target_ratio):
            raise ValueError(f"target_ratio must be > 0, got {self.target_ratio!r}")


# --------------------------------------------------------------------------------------------- #
# Running
# --------------------------------------------------------------------------------------------- #
def run_one(landscape: str, algo: str, seed: int, horizon: int) -> tuple[np.ndarray, float]:
    """Cumulative pseudo-regret after each round ``(horizon,)`` and the wall time (s) of one run."""
    ls = LANDSCAPES[landscape]
    inst = ls.instance(seed)
    factory = ALGO_SPECS[algo][0]
    bandit = factory(ls.low, ls.high, horizon, seed)
    rng = np.random.default_rng([seed, list(LANDSCAPES).index(landscape), list(ALGO_SPECS).index(algo)])
    regret = np.empty(horizon)
    t0 = time.perf_counter()
    for t in range(horizon):
        a = bandit.select()
        p = float(ls.mean(a[None], inst)[0])
        bandit.update(a, float(rng.random() < p))
        regret[t] = ls.best - p
    return np.cumsum(regret), time.perf_counter() - t0


def summarize(final: dict[str, dict[str, list[float]]], target_ratio: float) -> dict:
    """Mean and standard error of the final regret per landscape and algorithm, the best reference and the ratio
    of SmoothedZooming to it, per landscape and over all landscapes (each landscape weighted equally)."""
    algos = list(next(iter(final.values())))
    refs = [a for a in algos if a.startswith(REFERENCE_PREFIXES)]
    per: dict[str, Any] = {}
    for ls, by_algo in final.items():
        stats = {a: {"mean": float(np.mean(v)), "stderr": float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None}
                 for a, v in by_algo.items()}
        entry: dict[str, Any] = {"algos": stats}
        if refs and TARGET_ALGO in stats:
            best_ref = min(refs, key=lambda a: stats[a]["mean"])
            ratio = stats[TARGET_ALGO]["mean"] / stats[best_ref]["mean"]
            entry.update(best_reference=best_ref, ratio=ratio, meets_target=ratio <= target_ratio)
        per[ls] = entry
    overall_means = {a: float(np.mean([per[ls]["algos"][a]["mean"] for ls in final])) for a in algos}
    overall: dict[str, Any] = {"mean_final_regret": overall_means}
    if refs and TARGET_ALGO in overall_means:
        best_ref = min(refs, key=lambda a: overall_means[a])
        ratio = overall_means[TARGET_ALGO] / overall_means[best_ref]
        overall.update(best_reference=best_ref, ratio=ratio, meets_target=ratio <= target_ratio)
    return {"per_landscape": per, "overall": overall, "target_ratio": target_ratio}


def run(cfg: BanditBenchConfig, command: str) -> dict:
    if cfg.write:
        check_out_dir(cfg.leaderboards_dir, "--leaderboards-dir")  # made when the result is written, as train's and outer's
    t_start = time.time()
    date = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    machine = describe_machine()
    skipped: dict[str, str] = {}
    algos = list(cfg.algos)
    if "hoo" in algos:
        from fixture_bench.bandits.external import hoo_unavailable_reason

        reason = hoo_unavailable_reason()
        if reason is not None:
            print(f"skipping hoo: {reason}", flush=True)
            skipped["hoo"] = reason
            algos.remove("hoo")
    if not algos:
        raise RuntimeError("no algorithm left to run")
    T = cfg.horizon
    points = sorted(set(range(cfg.curve_stride, T + 1, cfg.curve_stride)) | {1, T})
    curves: dict[str, Any] = {}
    final: dict[str, dict[str, list[float]]] = {}
    timing: dict[str, dict[str, float]] = {}
    for ls in cfg.landscapes:
        curves[ls] = {"rounds": points}
        final[ls] = {}
        timing[ls] = {}
        for algo in algos:
            runs, secs = [], 0.0
            for s in range(cfg.seeds):
                c, dt = run_one(ls, algo, s, T)
                runs.append(c)
                secs += dt
            R = np.stack(runs)
            idx = np.asarray(points) - 1
            se = R.std(axis=0, ddof=1) / math.sqrt(len(R)) if len(R) > 1 else np.zeros(T)
            curves[ls][algo] = {"mean": np.round(R.mean(axis=0)[idx], 4).tolist(), "stderr": np.round(se[idx], 4).tolist()}
            final[ls][algo] = np.round(R[:, -1], 4).tolist()
            timing[ls][algo] = 1000.0 * secs / (cfg.seeds * T)
            print(f"  {ls:<15} {algo:<30} final regret {R[:, -1].mean():7.2f} +- {se[-1]:5.2f}   "
                  f"({timing[ls][algo]:.2f} ms/round)", flush=True)
    summary = summarize(final, cfg.target_ratio)
    result = dict(
        schema=SCHEMA, kind=KIND, date_utc=date, wall_time_s=time.time() - t_start, command=command,
        config={**asdict(cfg), "leaderboards_dir": str(cfg.leaderboards_dir)}, machine=machine,
        landscapes={n: {"description": LANDSCAPES[n].description, "box": LANDSCAPES[n].describe_box(),
                        "best": LANDSCAPES[n].best, "params": LANDSCAPES[n].params} for n in cfg.landscapes},
        algorithms={a: ALGO_SPECS[a][1] for a in algos}, skipped=skipped, ms_per_round=timing,
        curves=curves, final_regret=final, summary=summary,
    )
    _print_summary(summary)
    if cfg.write:
        path = write_result(cfg.leaderboards_dir / "results" / KIND, host_kind(machine), result)
        try:
            md, png = render(cfg.leaderboards_dir, cfg.accept_dirty)
        except ValueError as e:  # the run is saved; say so before the reason the table was not remade
            raise ValueError(f"wrote {path}, but did not regenerate the table: {e}") from e
        print(f"wrote {path}\nregenerated {md} and {png}")
        result["_path"] = str(path)
    return result


def _print_summary(summary: dict) -> None:
    for ls, e in summary["per_landscape"].items():
        if "ratio" in e:
            print(f"{ls}: smoothed_zooming / {e['best_reference']} = {e['ratio']:.3f}")
    o = summary["overall"]
    if "ratio" in o:
        print(f"overall: smoothed_zooming / {o['best_reference']} = {o['ratio']:.3f}; target <= {summary['target_ratio']}: "
              f"{'met' if o['meets_target'] else 'NOT met'}")


# --------------------------------------------------------------------------------------------- #
# Reading and rendering
# --------------------------------------------------------------------------------------------- #
def load_bandit_results(results_dir: Path) -> list[tuple[Path, dict]]:
    """All bandit results in ``results_dir``, oldest first; a malformed one raises (a table must not drop a run).
    Checked against the ``bandits`` entry of the schema table (``fixture_bench.results.store``)."""
    if not results_dir.is_dir():
        return []
    return load_results(results_dir, KIND)


def _pm(mean: float, se: Optional[float]) -> str:
    return f"{mean:.1f}" if se is None else f"{mean:.1f} ± {se:.1f}"


def render_markdown(results: list[tuple[Path, dict]], command: str, png_name: str) -> str:
    head = (f"<!-- GENERATED by `{command}` from leaderboards/results/bandits/*.json. Do not edit by hand. -->\n"
            "# Bandits: regret on fixture-like landscapes\n\n"
            f"Generated by `{command}` from the result files in `leaderboards/results/bandits/`; do not edit by "
            "hand. Produce a new run with `fixture-bench bandits`.\n\n"
            "Each run plays every algorithm for T rounds on every landscape instance (one per seed) with Bernoulli "
            "rewards. *Regret* is the pseudo-regret at the horizon: the sum over rounds of the landscape's best "
            "success probability minus the probability at the pose played (lower is better; mean ± standard "
            "error over seeds). The target: SmoothedZooming ≤ 0.8 × the best of UniformRandom and every "
            "UCB1Grid run (the best chosen after the fact per landscape, and over all landscapes for *overall*). "
            f"A commit marked *{DIRTY_ACCEPTED}* ran with uncommitted code and is kept only because the table was "
            "regenerated with `--accept-dirty`.\n\n")
    if not results:
        return head + "No results yet.\n"
    path, last = results[-1]
    s = last["summary"]
    lss = list(last["landscapes"])
    algos = list(last["algorithms"])
    body = [f"## Latest run ({last['date_utc']}, `{path.name}`)\n\n",
            f"{last['config']['seeds']} seeds, T = {last['config']['horizon']}, machine {_machine_cell(last['machine'])}, "
            f"commit {_commit_cell(last['machine'])}, wall time {last['wall_time_s']:.0f} s, command `{last['command']}`.\n\n"]
    if last["skipped"]:
        body.append("Skipped: " + "; ".join(f"`{a}`: {why}" for a, why in last["skipped"].items()) + ".\n\n")
    rows = []
    for a in algos:
        row: list[Any] = [f"`{a}`", last["algorithms"][a]]
        row += [_pm(s["per_landscape"][ls]["algos"][a]["mean"], s["per_landscape"][ls]["algos"][a]["stderr"]) for ls in lss]
        row.append(f"{s['overall']['mean_final_regret'][a]:.1f}")
        rows.append(row)
    body.append(markdown_table(["algorithm", "what", *lss, "overall (mean of landscapes)"], rows))
    lowest = [f"{ls}: `{min(algos, key=lambda a: s['per_landscape'][ls]['algos'][a]['mean'])}`" for ls in lss]
    body.append("\nLowest mean regret: " + "; ".join(lowest) + ".\n")
    ratio_rows = []
    for ls in lss + ["overall"]:
        e = s["overall"] if ls == "overall" else s["per_landscape"][ls]
        if "ratio" in e:
            ratio_rows.append([ls, f"`{e['best_reference']}`", f"{e['ratio']:.3f}", e["meets_target"]])
    if ratio_rows:
        body.append(f"\nSmoothedZooming's regret over the best reference (target ≤ {s['target_ratio']}):\n\n")
        body.append(markdown_table(["landscape", "best reference", "ratio", "meets target"], ratio_rows))
    body.append(f"\n![mean cumulative regret against rounds]({png_name})\n\n")
    body.append("## Landscapes\n\nSuccess probability of the inner loop as a function of the fixture pose; designed from "
                "the tasks' geometry before any algorithm ran on them (`fixture_bench/bandits/landscapes.py`).\n\n")
    for ls in lss:
        d = last["landscapes"][ls]
        body.append(f"- **{ls}** ({d['box']}; best {d['best']}): {d['description']}\n")
    runs = []
    for p, r in results:
        s_ = r["summary"]
        runs.append([r["date_utc"], _machine_cell(r["machine"]), _commit_cell(r["machine"]), r["config"]["seeds"],
                     r["config"]["horizon"],
                     " ".join(f"{ls}={e['ratio']:.2f}" for ls, e in s_["per_landscape"].items() if "ratio" in e) or None,
                     s_["overall"].get("ratio"), s_["overall"].get("meets_target"), p.name])
    body.append("\n## All runs\n\n")
    body.append(markdown_table(["date (UTC)", "machine", "commit", "seeds", "T", "ratio per landscape", "overall ratio",
                                "meets target", "file"], runs))
    return head + "".join(body)


def render_png(result: dict, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lss = list(result["landscapes"])
    fig, axes = plt.subplots(1, len(lss), figsize=(5.2 * len(lss), 4.2), squeeze=False)
    for ax, ls in zip(axes[0], lss):
        c = result["curves"][ls]
        x = np.asarray(c["rounds"])
        for a in result["algorithms"]:
            m, se = np.asarray(c[a]["mean"]), np.asarray(c[a]["stderr"])
            style = dict(lw=2.4) if a == TARGET_ALGO else dict(lw=1.3)
            (line,) = ax.plot(x, m, label=a, **style)
            ax.fill_between(x, m - se, m + se, color=line.get_color(), alpha=0.15, lw=0)
        ax.set_title(f"{ls} ({result['config']['seeds']} seeds)")
        ax.set_xlabel("round")
        ax.set_ylabel("cumulative pseudo-regret")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=110, format="png")
    plt.close(fig)


def render(leaderboards_dir: Path, accept_dirty: bool = False) -> tuple[Path, Path]:
    """Regenerate ``bandits.md`` (all results) and ``bandits_regret.png`` (the latest) from the result files; a result
    from a dirty checkout raises unless ``accept_dirty`` (``refuse_dirty``)."""
    check_results_folder(leaderboards_dir / "results" / KIND, what=f"{KIND} results folder")
    command = "fixture-bench bandits --render-only"
    results = refuse_dirty(load_bandit_results(leaderboards_dir / "results" / KIND), accept_dirty, command)
    md = leaderboards_dir / "bandits.md"
    png = leaderboards_dir / "bandits_regret.png"
    text = render_markdown(results, command + (" --accept-dirty" if accept_dirty else ""), png.name)

    # derived files: replaced atomically, a reader never sees half of one
    atomic_write_text(md, text, overwrite=True, what="bandits table")
    if results:
        atomic_write_with(png, lambda tmp: render_png(results[-1][1], str(tmp)), what="bandits figure")
    return md, png


def main(cfg: BanditBenchConfig) -> dict | int:
    if cfg.render_only:
        check_leaderboards_dir(cfg.leaderboards_dir)
        md, png = render(cfg.leaderboards_dir, cfg.accept_dirty)
        print(f"regenerated {md} and {png}")
        return 0
    return run(cfg, "fixture-bench bandits" + (" " + shlex.join(sys.argv[1:]) if sys.argv[1:] else ""))


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BanditBenchConfig))
