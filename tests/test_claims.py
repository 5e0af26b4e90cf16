"""The README's status table says exactly what its committed result files say.

Each row of ``CLAIMS`` names a row of the table (by its first cell), a text that row must contain, and a function
that recomputes the text's numbers from the result files under ``leaderboards/`` (JSON only, no simulation): a
funnel rate from the latest funnel run's counts, a leaderboard mean from the per-seed result files (its CI from the
leaderboard JSON, whose mean must agree), a five-seed CI with the leaderboard's own statistics, a regret ratio from
the bandit run. Every file read must come from a clean commit: a number from uncommitted code would have to say
**dirty** (docs/claims.md). The study files the docs quote (``leaderboards/experiments/*__study__*.json``, written by
``scripts/*.py --json-out``) must name their command and a clean commit. ``OUTER_CLAIMS`` does the same for
``leaderboards/outer/README.md``: the runs' counts and means from their result files (a dirty run's heading must say
**dirty**), the placement errors and the wall's tolerance from their study files."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest

from fixture_bench.results import provenance
from fixture_bench.harness import stats

LB = Path(__file__).resolve().parents[1] / "leaderboards"
DEFAULT_MODES = ("pd_ee_delta_pos_held", "pd_ee_delta_pose_held")  # the tasks' default (IK) modes
README = Path(__file__).resolve().parents[1] / "README.md"


def _git_dirty(d: dict) -> bool | None:
    """The dirty flag a result file records: the harness's ``provenance.dirty``, or ``machine.git.dirty`` for the
    funnel and bandit runs."""
    if "provenance" in d:
        return d["provenance"]["dirty"]
    return d["machine"]["git"]["dirty"]


def _load(rel: str) -> dict:
    path = LB / rel
    d = json.loads(path.read_text(encoding="utf-8"))
    assert _git_dirty(d) is False, f"{path} was made at a dirty commit: a README number from it must say dirty"
    return d


def _latest(kind: str) -> dict:
    """The newest result of ``kind`` under the task's default control mode: the README's status rows quote those
    (runs under an opt-in mode, such as the peg's impedance mode, have their own table section)."""
    files = sorted((LB / "results" / kind).glob("*.json"))
    default = [f for f in files if json.loads(f.read_text()).get("physics", {}).get("control_mode") in (None, *DEFAULT_MODES)]
    assert default, f"no result files under a default control mode in leaderboards/results/{kind}"
    return _load(str(default[-1].relative_to(LB)))


def _funnel_rate(run: dict, policy: str, fixture: str) -> str:
    (c,) = [c for c in run["conditions"] if c["policy"] == policy and c["fixture"] == fixture]
    return f"{c['successes'] / c['episodes']:.2f}"


def _seed_files(task: str, learner: str, condition: str, profile: str = "quick") -> list[dict]:
    files = sorted((LB / "results" / task).glob(f"{learner}__{condition}__{profile}__seed*.json"))
    assert files, f"no result files for {task} {learner} {condition} {profile}"
    return [_load(str(p.relative_to(LB))) for p in files]


def _entry(task: str, learner: str, condition: str, profile: str = "quick") -> dict:
    board = json.loads((LB / f"{task}.json").read_text(encoding="utf-8"))
    (e,) = [e for e in board["entries"]
            if (e["learner"], e["condition"], e["profile"]) == (learner, condition, profile)]
    return e


def _final(d: dict) -> float:
    return d["final"][d["metric"]]


def _mean_ci(task: str, learner: str, condition: str, profile: str = "quick") -> str:
    """Mean over the seed files, recomputed; the CI from the leaderboard JSON, whose mean must be the same."""
    finals = [_final(d) for d in _seed_files(task, learner, condition, profile)]
    mean = sum(finals) / len(finals)
    e = _entry(task, learner, condition, profile)
    assert e["mean"] == pytest.approx(mean, abs=1e-9), (task, learner, condition, finals, e["mean"])
    assert e["seeds"] == len(finals)
    return f"{mean:.2f} [{e['ci95'][0]:.2f}, {e['ci95'][1]:.2f}]"


def _rate(task: str, learner: str, condition: str, profile: str = "quick") -> str:
    finals = [_final(d) for d in _seed_files(task, learner, condition, profile)]
    return f"{sum(finals) / len(finals):.2f}"


def _steps_to_20(runs: list[dict]) -> int | None:
    """The first evaluated step where the seed-mean curve reaches 20% (the leaderboard's definition)."""
    curves = [[(p["step"], p[d["metric"]]) for p in d["curve"]] for d in runs]
    return stats.steps_to_threshold([(s, m) for s, m, _, _ in stats.mean_curve(curves)])


def _kilo(steps: int) -> str:
    return f"{steps / 1000:g}k"


def peg_funnel() -> dict:
    run = _latest("funnel")
    best = max(c["successes"] / c["episodes"] for c in run["conditions"] if c["fixture"] == "none" and c["policy"] != "wall_probe")
    # the Franka Hand's 70 N grasp instead of the shipped 172 N (opt-in grip_force_limit_n)
    g70 = _load("experiments/peg_grip_70n/results/20261225T074116Z_cpu-2core.json")
    assert g70["physics"]["task_config_changed"] == {"grip_force_limit_n": 70.0}, g70["physics"]["task_config_changed"]
    # ... and under the compliant mode at its default target floor (the accumulated-target policies)
    imp70 = _load("experiments/peg_grip_70n/results/20261225T094334Z_cpu-2core.json")
    assert imp70["physics"]["task_config_changed"] == {"grip_force_limit_n": 70}, imp70["physics"]["task_config_changed"]
    assert imp70["physics"]["control_mode"] == "pd_ee_impedance_pos_held" and imp70["config"]["accumulated_target_policies"]
    return dict(probe=_funnel_rate(run, "wall_probe", "optimal"), none=_funnel_rate(run, "wall_probe", "none"),
                best=f"{best:.2f}", n=run["config"]["seeds"],
                g70_probe=_funnel_rate(g70, "wall_probe", "optimal"), g70_best=_best_none(g70, "wall_probe"),
                imp70_probe=_funnel_rate(imp70, "wall_probe_accum", "optimal"), imp70_best=_best_none(imp70, "wall_probe_accum"),
                dense=_mean_ci("peg_insertion", "sac+dense", "none"),
                dense_seeds=len(_seed_files("peg_insertion", "sac+dense", "none")))


def _best_none(run: dict, probe: str) -> str:
    return f"{max(c['successes'] / c['episodes'] for c in run['conditions'] if c['fixture'] == 'none' and c['policy'] != probe):.2f}"


def wrench_funnel() -> dict:
    run = _latest("funnel_wrench")
    # the off-head start's primary run (the pre-registered noise, 50-step episodes, every no-support strategy)
    off = _load("experiments/wrench_off_head/results/20261225T041008Z_cpu-2core.json")
    assert '"start": "off_head"' in off["command"] and '"sigma_vertical_m": 0.0011' in off["command"]
    # the same start under the compliant mode, the policies written for its accumulated target: the registered 50 steps
    # and the labelled 100-step deviation (workspace floor)
    imp = _load("experiments/wrench_off_head_impedance/results/20261225T130431Z_cpu-2core.json")
    imp100 = _load("experiments/wrench_off_head_impedance/results_100steps/20261225T131701Z_cpu-2core.json")
    for r in (imp, imp100):
        assert r["physics"]["control_mode"] == "pd_ee_impedance_pose_held" and r["config"]["accumulated_target_policies"]
    assert '"max_episode_steps": 100' in imp100["command"] and "max_episode_steps" not in imp["command"]
    # a nut that runs down its thread (ISO 2320's M8 prevailing torque) under the same mode: the engaged start with
    # the task's noise, and the off-head start's registered 50 steps
    rt = _load("experiments/wrench_running_torque_impedance/results/20261225T151849Z_cpu-2core.json")
    rt_off = _load("experiments/wrench_running_torque_impedance/results_off_head/20261225T153319Z_cpu-2core.json")
    for r in (rt, rt_off):
        assert '"bolt_running_torque_nm": 0.85' in r["command"] and r["physics"]["control_mode"] == "pd_ee_impedance_pose_held"
    assert '"start": "off_head"' in rt_off["command"] and "max_episode_steps" not in rt_off["command"]
    return dict(probe=_funnel_rate(run, "turn_about_estimate", "optimal"),
                level=_funnel_rate(run, "turn_about_grasp_level", "none"),
                off_probe=_funnel_rate(off, "engage_guide_turn", "optimal"), off_best=_best_none(off, "engage_guide_turn"),
                imp_probe=_funnel_rate(imp, "engage_guide_turn_accum", "optimal"),
                imp_best=_best_none(imp, "engage_guide_turn_accum"),
                imp100_probe=_funnel_rate(imp100, "engage_guide_turn_accum", "optimal"),
                imp100_best=_best_none(imp100, "engage_guide_turn_accum"),
                rt_probe=_funnel_rate(rt, "turn_about_estimate_to45", "optimal"), rt_best=_best_none(rt, "turn_about_estimate_to45"),
                rt_off_probe=_funnel_rate(rt_off, "engage_guide_turn_accum", "optimal"),
                rt_off_best=_best_none(rt_off, "engage_guide_turn_accum"))


def shallow_funnel() -> dict:
    run = _latest("funnel_shallow_insertion")
    # the face pinch's pre-registered run
    fp = _load("experiments/shallow_face_pinch/results/20261225T035455Z_cpu-2core.json")
    assert '"grasp": "face_pinch"' in fp["command"]
    # the same under the compliant planar mode, the policies written for its accumulated target
    imp = _load("experiments/shallow_face_pinch_impedance/results/20261225T131022Z_cpu-2core.json")
    assert imp["physics"]["control_mode"] == "pd_ee_impedance_planar_pitch_gripper" and '"grasp": "face_pinch"' in imp["command"]
    return dict(probe=_funnel_rate(run, "stop_probe", "optimal"), search=_funnel_rate(run, "wall_search", "none"),
                fp_probe=_funnel_rate(fp, "face_stop_probe", "optimal"), fp_best=_best_none(fp, "face_stop_probe"),
                imp_probe=_funnel_rate(imp, "face_stop_probe_accum", "optimal"),
                imp_best=_best_none(imp, "face_stop_probe_accum"))


IMPEDANCE_SAC = "sac+pd_ee_impedance_pos_held"
"""The learner name of SAC runs under the peg's opt-in impedance mode (``fixture-bench train --control-mode``)."""


def peg_sac() -> dict:
    five = [_final(d) for d in _seed_files("peg_insertion", "sac", "optimal")]
    five += [_final(_load(f"experiments/peg_insertion__sac__optimal__extra_seeds__seed{k}.json")) for k in (3, 4)]
    mean, (lo, hi) = stats.mean_ci(five)
    return dict(opt=_mean_ci("peg_insertion", "sac", "optimal"), none=_mean_ci("peg_insertion", "sac", "none"),
                seeds=len(_seed_files("peg_insertion", "sac", "optimal")), n5=len(five),
                five=f"{mean:.2f} [{lo:.2f}, {hi:.2f}]",
                imp=_mean_ci("peg_insertion", IMPEDANCE_SAC, "optimal"),
                imp_seeds=len(_seed_files("peg_insertion", IMPEDANCE_SAC, "optimal")),
                imp70=_mean_ci("peg_insertion", IMPEDANCE_SAC + "+grip_force_limit_n-70", "optimal"),
                imp70_seeds=len(_seed_files("peg_insertion", IMPEDANCE_SAC + "+grip_force_limit_n-70", "optimal")))


def peg_speed() -> dict:
    opt = _seed_files("peg_insertion", "sac", "optimal")
    none = _seed_files("peg_insertion", "sac", "none")
    long = [_load(f"experiments/peg_insertion__sac__none__50k__seed{k}.json") for k in (0, 1, 2)]
    s_opt = _steps_to_20(opt)
    assert _steps_to_20(none) is None and _steps_to_20(long) is None, "the README says no fixture never reaches 20%"
    budget, extended = none[0]["env_steps"], min(d["env_steps"] for d in long)
    return dict(with_=_kilo(s_opt), budget=_kilo(budget), r_budget=f"{budget / s_opt:.1f}",
                extended=_kilo(extended), r_ext=f"{extended / s_opt:.1f}")


def _five_seeds(learner: str, folder: str) -> dict:
    """The wrench's five-seed fixture effect for ``learner``: the leaderboard's three seed files and the two extra
    seeds under ``experiments/<folder>``, checked against the study's record, the statistics recomputed here."""
    rec = _load(f"experiments/{folder}/wrench__study__{learner}_fixture_effect_5seeds.json")["rows"][0]
    out = {}
    for side, cond in (("with", "optimal"), ("without", "none")):
        files = _seed_files("wrench", learner, cond) + [
            _load(f"experiments/{folder}/wrench__{learner}__{cond}__extra_seeds__seed{k}.json") for k in (3, 4)]
        finals = [_final(d) for d in files]
        assert [d["seed"] for d in files] == rec[side]["seeds"] == [0, 1, 2, 3, 4]
        assert finals == pytest.approx(rec[side]["finals"], abs=1e-4)
        mean, ci = stats.mean_ci(finals)
        out[side] = f"{mean:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"
    p, _ = stats.probability_of_improvement(rec["with"]["finals"], rec["without"]["finals"])
    out["p"] = f"{p:.2f}"
    return out


def wrench_shallow_sac() -> dict:
    five = _five_seeds("sac", "wrench_sac_5seeds")
    return dict(w5_opt=five["with"], w5_none=five["without"], w5_p=five["p"],
                w_opt=_rate("wrench", "sac", "optimal"), w_none=_rate("wrench", "sac", "none"),
                s_opt=_rate("shallow_insertion", "sac", "optimal"), s_none=_rate("shallow_insertion", "sac", "none"))


def ppo() -> dict:
    s_opt = _steps_to_20(_seed_files("wrench", "ppo", "optimal"))
    s_none = _steps_to_20(_seed_files("wrench", "ppo", "none"))
    five = _five_seeds("ppo", "wrench_ppo_5seeds")
    return dict(w_opt=_mean_ci("wrench", "ppo", "optimal"), w_none=_mean_ci("wrench", "ppo", "none"),
                five_opt=five["with"], five_none=five["without"], p5=five["p"],
                steps=_kilo(s_opt), steps_none=_kilo(s_none), s_opt=_rate("shallow_insertion", "ppo", "optimal"),
                s_none=_rate("shallow_insertion", "ppo", "none"))


def dense() -> dict:
    opt = _seed_files("peg_insertion", "sac+dense", "optimal")
    none = _seed_files("peg_insertion", "sac+dense", "none")
    assert {d["env_id"] for d in opt + none} == {"FixturePegInsertion-v2"}
    return dict(seeds=len(opt), opt=_mean_ci("peg_insertion", "sac+dense", "optimal"),
                none=_mean_ci("peg_insertion", "sac+dense", "none"),
                sub=_mean_ci("peg_insertion", "sac+dense", "suboptimal"),
                s_opt=_kilo(_steps_to_20(opt)), s_none=_kilo(_steps_to_20(none)),
                w_opt=_mean_ci("wrench", "sac+dense", "optimal"), w_none=_mean_ci("wrench", "sac+dense", "none"),
                sh_opt=_mean_ci("shallow_insertion", "sac+dense", "optimal"),
                sh_none=_mean_ci("shallow_insertion", "sac+dense", "none"))


def learned() -> dict:
    paper = _load("results/peg_insertion/probe__learned__paper__seed0.json")
    first, n = paper["evaluation"]["first_evaluation_seed"], paper["final"]["episodes"]
    return dict(paper=_rate("peg_insertion", "probe", "learned", "paper"),
                paper_opt=_rate("peg_insertion", "probe", "optimal", "paper"), n=n, first=first, last=first + n - 1,
                quick=_rate("peg_insertion", "probe", "learned"), quick_opt=_rate("peg_insertion", "probe", "optimal"),
                quick_n=_load("results/peg_insertion/probe__learned__quick__seed0.json")["final"]["episodes"],
                sh=_rate("shallow_insertion", "probe", "learned"), sh_opt=_rate("shallow_insertion", "probe", "optimal"),
                w=_rate("wrench", "probe", "learned"), w_opt=_rate("wrench", "probe", "optimal"),
                sac=_mean_ci("peg_insertion", "sac", "learned"), sac_opt=_rate("peg_insertion", "sac", "optimal"),
                sac_seeds=len(_seed_files("peg_insertion", "sac", "learned")))


def removal() -> dict:
    return dict(pf=_mean_ci("peg_insertion", "sac", "removal+pf"), rm=_mean_ci("peg_insertion", "sac", "removal"),
                fade=_mean_ci("peg_insertion", "sac", "removal+pf-fade"),
                seeds=len(_seed_files("peg_insertion", "sac", "removal+pf")))


def bandits() -> dict:
    run = _latest("bandits")
    overall = {a: sum(run["summary"]["per_landscape"][ls]["algos"][a]["mean"] for ls in run["config"]["landscapes"])
               for a in run["config"]["algos"]}
    refs = [a for a in overall if a == "uniform" or a.startswith("ucb1_grid")]
    return dict(ratio=f"{overall['smoothed_zooming'] / min(overall[a] for a in refs):.2f}", seeds=run["config"]["seeds"],
                lower=overall["zooming"] < overall["smoothed_zooming"])


@dataclass(frozen=True)
class Claim:
    row: str
    """The first cell of the README status table's row."""
    text: str
    """What the row must contain, with ``{name}`` fields for the recomputed values."""
    recompute: Callable[[], dict]


CLAIMS = {
    "peg-funnel": Claim("A fixture funnels uncertainty: peg insertion",
                        "scripted probe {probe} with the optimal wall, {none} without, the best no-fixture search "
                        "{best} ({n} seeds); at the Franka Hand's 70 N grasp instead of the shipped 172 N (opt-in "
                        "`grip_force_limit_n`) the probe {g70_probe}, the best search {g70_best}; at 70 N under the paper's compliant "
                        "control (opt-in `pd_ee_impedance_pos_held`) the probe {imp70_probe}, "
                        "the best search {imp70_best}; SAC trained without "
                        "the wall on the dense reward {dense} on the held-out episodes ({dense_seeds} seeds)", peg_funnel),
    "wrench-funnel": Claim("… the wrench", "the probe {probe} with the support, the best turn without it {level}; "
                           "starting off the head (engage, then turn; opt-in `start = \"off_head\"`): the probe "
                           "{off_probe} with the support as a guide, the best no-support strategy {off_best}; the same "
                           "under the paper's compliant control (opt-in `pd_ee_impedance_pose_held`, policies written "
                           "for its target): {imp_probe} against {imp_best} in the 50-step episode, {imp100_probe} "
                           "against {imp100_best} in 100 steps; with a nut that runs down its thread (opt-in "
                           "`bolt_running_torque_nm`, ISO 2320's 0.85 N·m for an M8) under it: {rt_probe} against "
                           "{rt_best} seated, {rt_off_probe} against {rt_off_best} off the head in 50 steps",
                           wrench_funnel),
    "shallow-funnel": Claim("… the shallow insertion", "the probe {probe} with the stop, the best search without it "
                            "{search} (the slot's end wall does the stop's job); Kim & Seo's face pinch on a jig (opt-in "
                            "`grasp = \"face_pinch\"`): the probe {fp_probe} with the stop, the best search without it "
                            "{fp_best}; the face pinch under the paper's compliant control (opt-in "
                            "`pd_ee_impedance_planar_pitch_gripper`): the probe {imp_probe} with the stop, the best search "
                            "without it {imp_best}", shallow_funnel),
    "peg-sac-40k": Claim("The optimal fixture makes the skill learnable: peg, SAC at 40k",
                         "{opt} with, {none} without ({seeds} seeds; with, over {n5} seeds: {five}); under the "
                         "paper's compliant control (opt-in `pd_ee_impedance_pos_held`) {imp} with ({imp_seeds} seeds), at the "
                         "Franka Hand's 70 N grasp {imp70} with ({imp70_seeds} seeds)",
                         peg_sac),
    "peg-sac-steps-to-20": Claim("… and faster: steps to 20%",
                                 "{with_} with, never within {budget} without (≥ {r_budget}×); never within {extended} "
                                 "in no-fixture runs extended past the budget (≥ {r_ext}×)", peg_speed),
    "wrench-shallow-sac": Claim("… wrench (turning rate) / shallow insertion, SAC",
                                "{w_opt} with, {w_none} without (over 5 seeds {w5_opt} with, {w5_none} without, "
                                "P(with > without) {w5_p}) / {s_opt} with, {s_none} without", wrench_shallow_sac),
    "ppo": Claim("… the same with PPO", "wrench {w_opt} with, {w_none} without (3 seeds; over 5 seeds {five_opt} with, "
                 "{five_none} without, P(with > without) {p5}; 20% reached at {steps} with, {steps_none} without) / "
                 "shallow {s_opt} with, {s_none} without", ppo),
    "dense": Claim("… under shaping (the dense track, SAC)",
                   "peg (v2, {seeds} seeds) {opt} with, {none} without ({sub} 1 cm off), 20% on the seed mean at "
                   "{s_opt} with and {s_none} without / wrench {w_opt} with, {w_none} without / shallow {sh_opt} with, "
                   "{sh_none} without", dense),
    "learned-placement": Claim("A learned placement (Q_w + CEM) is as good as the optimal one",
                               "peg {paper} against {paper_opt} over {n} held-out episodes that no choice saw "
                               "({first}–{last}; {quick} against {quick_opt} over the quick profile's {quick_n}, the "
                               "episodes the variants were chosen on); shallow {sh} against {sh_opt}; wrench {w} "
                               "against {w_opt} (any pose clear of the handle); SAC on the peg {sac} over {sac_seeds} "
                               "seeds against {sac_opt} with the optimal wall", learned),
    "removal": Claim("Removing the fixture keeps the skill with the potential field",
                     "peg, {seeds} seeds from the same starting policies: {pf} with the field, {rm} without, {fade} "
                     "with it faded out", removal),
    "bandits": Claim("Smoothed Zooming beats grid and random search on discontinuous rewards",
                     "regret {ratio} × the better of UCB1Grid and uniform ({seeds} seeds); plain zooming lower still",
                     bandits),
}


def _status_row(first_cell: str) -> str:
    rows = [ln for ln in README.read_text(encoding="utf-8").splitlines() if ln.startswith(f"| {first_cell} |")]
    assert len(rows) == 1, f"README.md has {len(rows)} status-table rows starting {first_cell!r}"
    return rows[0]


@pytest.mark.parametrize("name", list(CLAIMS))
def test_readme_status_number_is_its_result_files(name):
    claim = CLAIMS[name]
    values = claim.recompute()
    if "lower" in values:  # a comparison the row states in words
        assert values.pop("lower"), f"{name}: the README says plain zooming's regret is lower"
    expected = claim.text.format(**values)
    row = _status_row(claim.row)
    assert expected in row, f"{name}: README.md's row should contain\n  {expected}\nbut is\n  {row}"


def test_every_status_row_is_checked():
    # a new row of the status table needs its own recomputation here
    lines = README.read_text(encoding="utf-8").split("## Where the benchmark stands against the paper", 1)[1]
    table = [ln for ln in lines.split("\n## ", 1)[0].splitlines() if ln.startswith("| ")][1:]
    firsts = {ln.split(" | ")[0][2:] for ln in table}
    assert firsts == {c.row for c in CLAIMS.values()}


STUDIES = sorted((LB / "experiments").glob("*__study__*.json"))


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_study_file_is_clean_and_says_how_it_was_made(path):
    # the docs quote these studies' numbers: each must name its command and a clean commit
    d = json.loads(path.read_text(encoding="utf-8"))
    assert d["schema"] == "fixture_bench.study/1"
    # studies ran from scripts/ until the structure move put them in studies/ (docs/moves.md)
    assert d["command"].startswith(("python studies/", "python scripts/")) and "--json-out" in d["command"]
    assert d["dirty"] is False and len(d["commit"]) == 40, f"{path.name}: commit {d['commit']}, dirty {d['dirty']}"
    assert d["rows"], f"{path.name} has no rows"


def test_study_record_refuses_an_existing_file_before_running(load_script, tmp_path):
    study_json = load_script("study_json")
    taken = tmp_path / "taken.json"
    taken.write_text("{}\n")
    with pytest.raises(ValueError, match="taken.json already exists"):
        study_json.StudyRecord.start("s", ["studies/s.py"], taken)


def test_study_record_writes_command_commit_and_rows(load_script, tmp_path):
    study_json = load_script("study_json")
    out = tmp_path / "s.json"
    rec = study_json.StudyRecord.start("s", ["studies/s.py", "--json-out", str(out)], out)
    with pytest.raises(ValueError, match="no rows"):
        rec.write([])
    rec.write([{"x": 1}])
    d = json.loads(out.read_text(encoding="utf-8"))
    assert d["command"] == f"python studies/s.py --json-out {out}"
    assert d["rows"] == [{"x": 1}] and d["commit"] == provenance.git_state()["commit"]


# leaderboards/outer/README.md: the outer-loop runs' counts and means, the placement-error and tolerance studies
OUTER_PAGE = LB / "outer" / "README.md"


def _outer(stamp: str) -> dict:
    """An outer run's result file; a run made at a dirty commit must say so in its page section's heading."""
    d = json.loads((LB / "outer" / "results" / f"{stamp}_cpu-2core.json").read_text(encoding="utf-8"))
    if d["machine"]["git"]["dirty"]:
        name = Path(d["config"]["run_dir"]).name
        assert f"`runs/{name}` (**dirty**" in OUTER_PAGE.read_text(encoding="utf-8"), f"{name} is dirty: its heading must say so"
    return d["summary"]


def _halves(s: dict) -> dict:
    return dict(a=f"{s['mean_reward_first_half']:.2f}", b=f"{s['mean_reward_second_half']:.2f}",
                n=s["rounds_with_reward_gt_0"], inf=s["infeasible_rounds"])


def _study(what: str) -> dict:
    d = _load_study(what)
    (med,) = [r["median_abs_error"] for r in d["rows"] if "median_abs_error" in r]
    return {k: f"{v:.1f}" for k, v in med.items()}


def _load_study(what: str) -> dict:
    d = json.loads((LB / "experiments" / f"peg_insertion__study__{what}.json").read_text(encoding="utf-8"))
    assert d["dirty"] is False, f"{what} was made at a dirty commit"
    return d


def placement_errors() -> dict:
    e8, e16 = _study("placement_errors_peg_probe_800r_k2_credit"), _study("placement_errors_peg_probe_1600r_k2_64l_credit")
    return dict(x8=e8["x"], y8=e8["y"], t8=e8["theta"], x16=e16["x"], y16=e16["y"], t16=e16["theta"])


def pooled_errors() -> dict:
    e = _study("placement_errors_peg_pooled_2400r_fullres_relative")
    return dict(x=e["x"], y=e["y"], t=e["theta"])


def tolerance_x() -> dict:
    rows = _load_study("wall_tolerance_x")["rows"]
    return dict(rates=" / ".join(f"{r['success_rate']:.2f}" for r in rows),
                dx=", ".join("0" if r["dx_mm"] == 0 else f"{r['dx_mm']:+g}".replace("-", "−") for r in rows))


def tolerance_dy_dtheta() -> dict:
    rows = {(r["dy_mm"], r["dtheta_deg"]): r["success_rate"] for r in _load_study("wall_tolerance_dy_dtheta")["rows"]}
    line = lambda dy: " | ".join(f"{rows[(dy, t)]:.2f}" for t in (0.0, 5.0, -5.0, 10.0, -10.0))  # noqa: E731
    return dict(zero=line(0.0), plus=line(15.0), minus=line(-15.0))


def learner_at_optimal() -> dict:
    rows = _load_study("learner_inner_at_optimal_5k")["rows"]
    return dict(cal=" and ".join(f"{r['reward']:.2f}" for r in rows) + f" (layouts {', '.join(str(r['layout_seed']) for r in rows)})")


def learned_800r() -> dict:
    d = _load("experiments/peg_insertion__probe__learned__quick__qnet_peg_probe_800r_k2_credit__seed0.json")
    return dict(rate=f"{_final(d):.2f}")


OUTER_CLAIMS = {
    "peg-160r": ("1 round of 160 scored R^f > 0", lambda: _check_one_round(_outer("20261214T231137Z"))),
    "peg-200r": ("mean R^f {a} over the first 100 rounds, {b} over the last 100; {n} of 200 rounds scored R^f > 0",
                 lambda: _halves(_outer("20261215T081711Z"))),
    "peg-400r": ("first 200 rounds repeat the run above, mean R^f {a}; the next 200 {b}; {n} of 400 rounds > 0",
                 lambda: _halves(_outer("20261215T083549Z"))),
    "peg-800r": ("(mean R^f {a} over them, as there); the second 400 {b}; {n} of 800 rounds > 0",
                 lambda: _halves(_outer("20261215T124214Z"))),
    "peg-1600r": ("Mean R^f {a} over the first 800 rounds, {b} over the second; {n} of 1600 rounds > 0, {inf} "
                  "infeasible", lambda: _halves(_outer("20261215T172003Z"))),
    "wrench-96r": ("{n} of 96 rounds scored R^f > 0 (mean {m}), {inf} poses were infeasible",
                   lambda: dict(_halves(s := _outer("20261215T044140Z")), m=f"{s['mean_reward']:.2f}")),
    "shallow-96r": ("{inf} of 96 poses were infeasible", lambda: _halves(_outer("20261215T053243Z"))),
    "shallow-1000r": ("{inf} of 1000 poses were infeasible (off the phone's face, or on the slot or the battery) and "
                      "scored 0 without a run; {n} scored R^f > 0. Mean R^f {a} over the first 500 rounds, {b} over "
                      "the second", lambda: _halves(_outer("20261215T142811Z"))),
    "shallow-200r": ("{inf} of 200 poses infeasible, {n} with R^f > 0", lambda: _halves(_outer("20261215T134716Z"))),
    "placement-errors": ("800 rounds x {x8} mm, y {y8} mm, θ {t8}°; 1600 rounds x {x16} mm, y {y16} mm, θ {t16}°",
                         placement_errors),
    "pooled-errors": ("median |error| x {x} mm, y {y} mm, θ {t}°", pooled_errors),
    "tolerance-x": ("the probe succeeds {rates} with the wall at {dx} mm", tolerance_x),
    "tolerance-dy-dtheta": ("| 0 mm | {zero} | | +15 mm | {plus} | | −15 mm | {minus} |", tolerance_dy_dtheta),
    "learned-800r": ("Its learned placement: **{rate}** on the 20 held-out episodes", learned_800r),
    "peg-sac-8r": ("**Result: {n} of 8 rounds scored R^f > 0; {inf} poses were infeasible**",
                   lambda: _halves(_outer("20261225T013910Z"))),
    "learner-at-optimal": ("scene's *optimal* pose score **R^f {cal}**", learner_at_optimal),
}


def _check_one_round(s: dict) -> dict:
    assert (s["rounds_with_reward_gt_0"], s["rounds"]) == (1, 160)
    return {}


@pytest.mark.parametrize("name", list(OUTER_CLAIMS))
def test_outer_page_number_is_its_result_file(name):
    text, recompute = OUTER_CLAIMS[name]
    expected = text.format(**recompute())
    page = " ".join(OUTER_PAGE.read_text(encoding="utf-8").split())  # the page's line breaks are layout
    page = page.replace("|---|---|---|---|---|---| ", "")
    assert expected in page, f"{name}: leaderboards/outer/README.md should contain\n  {expected}"


PERTURBATION_ARMS = {  # the row's first cell in docs/outer_loop.md's table -> its result file
    "optimal wall (at 0d31563, v1 era)": "results/peg_insertion/sac__optimal__quick__seed0.json",
    "**optimal wall, rerun at f321ae3**": "experiments/peg_insertion__sac__optimal__quick__rerun_f321ae3__seed0.json",
    "**A: fixed**": "experiments/peg_insertion__sac__perturbed_fixed__quick__seed0.json",
    "zero (control)": "experiments/peg_insertion__sac__perturbed_zero__quick__seed0.json",
    "**B: sampled**": "experiments/peg_insertion__sac__perturbed_sampled__quick__seed0.json",
    "learned placement": "results/peg_insertion/sac__learned__quick__seed0.json",
}


@pytest.mark.parametrize("first", list(PERTURBATION_ARMS))
def test_perturbation_table_row_is_its_result_file(first):
    rel = PERTURBATION_ARMS[first]
    d = _load(rel)
    assert d["seed"] == 0 and d["env_steps"] == 40000
    rows = [ln for ln in (README.parent / "docs" / "outer_loop.md").read_text(encoding="utf-8").splitlines()
            if ln.startswith(f"| {first} |")]
    assert len(rows) == 1, f"docs/outer_loop.md has {len(rows)} rows starting {first!r}"
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[2].strip("*") == f"{_final(d):.2f}" and cells[4] == f"`leaderboards/{rel}`"
