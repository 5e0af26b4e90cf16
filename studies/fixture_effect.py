"""The fixture's effect for one learner from result files of any number of seeds: each set's final metric per seed,
its mean with the 95% stratified-bootstrap CI and (from 5 seeds) the IQM with its CI, the probability that a seed
with the fixture beats one without (rliable's P(X > Y) with its CI), whether the mean CIs are apart, and the steps
to 20% on each set's seed-mean curve with their ratio (``fixture_speedup``). The statistics are the leaderboard's
(``fixture_bench.harness.stats``), so a set of three seeds gives its row's numbers; more seeds than the card's
matrix (kept under ``leaderboards/experiments``) give the same row with more seeds.

    python studies/fixture_effect.py \\
        --with-fixture leaderboards/results/wrench/ppo__optimal__quick__seed{0,1,2}.json \\
                       leaderboards/experiments/wrench__ppo__optimal__extra_seeds__seed{3,4}.json \\
        --without leaderboards/results/wrench/ppo__none__quick__seed{0,1,2}.json \\
                  leaderboards/experiments/wrench__ppo__none__extra_seeds__seed{3,4}.json
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_json import StudyRecord  # noqa: E402

from fixture_bench.harness import stats  # noqa: E402
from fixture_speedup import fixture_speedup  # noqa: E402  (beside this script: its checks that two sets compare)



def _set_summary(results: list[dict], metric: str) -> dict:
    finals = [float(r["final"][metric]) for r in results]
    mean, ci = stats.mean_ci(finals)
    iqm = stats.iqm_ci(finals)
    commits = sorted({(r.get("provenance") or {}).get("commit", "unknown")[:12] for r in results})
    return {"seeds": [r["seed"] for r in results], "finals": [round(f, 4) for f in finals],
            "mean": mean, "ci95": [ci[0], ci[1]],
            "iqm": None if iqm is None else iqm[0], "iqm_ci95": None if iqm is None else [iqm[1][0], iqm[1][1]],
            "commits": commits}


def fixture_effect(with_fixture: list[dict], without: list[dict]) -> dict:
    """Both sets' summaries, P(with > without) and its CI, ``cis_apart`` (the with set's mean CI wholly above or below
    the without set's), and ``fixture_speedup``'s steps to 20% (it refuses sets that are not comparable)."""
    speed = fixture_speedup(with_fixture, without)  # first: it checks task, learner, profile, metric and seeds
    metric = with_fixture[0]["metric"]
    w, wo = _set_summary(with_fixture, metric), _set_summary(without, metric)
    p, p_ci = stats.probability_of_improvement(w["finals"], wo["finals"])
    apart = w["ci95"][0] > wo["ci95"][1] or w["ci95"][1] < wo["ci95"][0]
    ref = with_fixture[0]
    return {"task": ref["task"], "env_id": ref["env_id"], "learner": ref["learner"], "profile": ref["profile"],
            "metric": metric, "condition_with": speed["condition_with"], "condition_without": speed["condition_without"],
            "with": w, "without": wo, "p_with_beats_without": p, "p_ci95": [p_ci[0], p_ci[1]], "cis_apart": apart,
            "steps_to_20pct_with": speed["steps_with"], "steps_to_20pct_without": speed["steps_without"],
            "speedup": speed["text"]}


@dataclass
class EffectConfig:
    with_fixture: tuple[Path, ...]
    """Result files of the runs with the fixture (one per seed)."""
    without: tuple[Path, ...]
    """Result files of the runs without it (one per seed)."""
    json_out: Optional[Path] = None
    """Write the record (``study_json``) here; refused if the file exists."""


def _interval(x: Optional[list]) -> str:
    return "–" if x is None else f"[{x[0]:.2f}, {x[1]:.2f}]"


def main(cfg: EffectConfig) -> dict:
    for p in (*cfg.with_fixture, *cfg.without):
        if not Path(p).is_file():
            raise SystemExit(f"no result file at {p}")
    rec = None
    if cfg.json_out:
        rec = StudyRecord.start("fixture_effect", sys.argv, cfg.json_out)
    load = lambda paths: [json.loads(Path(p).read_text()) for p in paths]  # noqa: E731
    out = fixture_effect(load(cfg.with_fixture), load(cfg.without))
    for side, cond in (("with", out["condition_with"]), ("without", out["condition_without"])):
        s = out[side]
        iqm = "–" if s["iqm"] is None else f"{s['iqm']:.2f} {_interval(s['iqm_ci95'])}"
        print(f"{out['learner']} {cond}: {out['metric']} {s['mean']:.2f} {_interval(s['ci95'])}, IQM {iqm}, "
              f"seeds {s['seeds']}: {s['finals']} (commits {', '.join(s['commits'])})")
    print(f"P({out['condition_with']} > {out['condition_without']}) = {out['p_with_beats_without']:.2f} "
          f"{_interval(out['p_ci95'])}; mean CIs {'apart' if out['cis_apart'] else 'overlap'}; steps to 20%: "
          f"{out['steps_to_20pct_with']} with, {out['steps_to_20pct_without']} without ({out['speedup']})")
    if rec is not None:
        rec.write([out])
    return out


if __name__ == "__main__":
    main(tyro.cli(EffectConfig))
