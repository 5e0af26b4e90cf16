"""``fixture-bench train|evaluate|baseline --task-config-json``: a task variant is checked before any work, named in the
learner (run folder, result file, leaderboard row) apart from the task's own rows, recorded in its result file, really
in its envs, and not evaluated or resumed under another variant."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

from fixture_bench.cards import load_card, load_card_file
from fixture_bench.harness.baseline import BaselineConfig, run_baseline
from fixture_bench.harness.evaluate import task_env_kwargs, task_variant_suffix, track_learner
from fixture_bench.harness.leaderboard import _groups, learner_label, task_leaderboard
from fixture_bench.harness.train import (EvaluateConfig, TrainConfig, check_task_config, evaluate_main, run_name,
                                         train_main)
from fixture_bench.results.store import result_path, validate_harness_result

pytestmark = pytest.mark.timeout(300)
GRIP = '{"grip_force_limit_n": 70}'
GRIP_NAME = "grip_force_limit_n-70"
IMP = "pd_ee_impedance_pos_held"


@pytest.fixture(scope="module")
def peg():
    return load_card("peg_insertion")


# --------------------------------------------------------------------------------------------- #
# Bad values, refused before any work
# --------------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("text, message", [
    ("grip_force_limit_n=70", r"--task-config-json='grip_force_limit_n=70' is not JSON .*e\.g\. '\{\"grip_force_limit_n\": 70\}'"),
    ("", r"--task-config-json='' is not JSON"),
    ("[70]", r"must be a JSON object of task config fields.*not a list"),
    ('"grip_force_limit_n"', r"must be a JSON object of task config fields.*not a str"),
    ('{"grip_force": 70}', r"field\(s\) \['grip_force'\] are not fields of PegInsertionConfig; allowed: peg_radius_m, .*"
                           r"grip_force_limit_n"),
    ('{"grip_force_limit_n": -70}', r"grip_force_limit_n must be None .* positive finite number in newtons .*got -70"),
    ('{"grip_force_limit_n": 0}', r"grip_force_limit_n must be None .* positive finite number in newtons .*got 0"),
    ('{"grip_force_limit_n": "70"}', r"grip_force_limit_n='70' must be a finite number or null"),
    ('{"grip_force_limit_n": true}', r"grip_force_limit_n=True must be a finite number or null"),
    ('{"grip_force_limit_n": NaN}', r"grip_force_limit_n=nan must be a finite number or null"),
    ('{"hole_polygon_sides": 32.5}', r"hole_polygon_sides=32.5 must be an integer"),
    ('{"start_along_m": [-0.05]}', r"start_along_m=\[-0.05\] must be a list of 2 values"),
    ('{"fingers_along_approach": 1}', r"fingers_along_approach=1 must be true or false"),
    ('{"impedance_target_floor": "floor"}', r"impedance_target_floor must be one of 'workspace', 'workspace_minus_lead', "
                                            r"got 'floor'"),
], ids=["not-json", "empty", "a-list", "a-string", "unknown-field", "negative-grip", "zero-grip", "grip-as-string",
        "grip-as-bool", "grip-nan", "int-field-float", "tuple-too-short", "bool-field-int", "floor-not-allowed"])
def test_a_bad_task_config_is_refused_before_any_work(text, message, peg, tmp_path):
    with pytest.raises(ValueError, match=message):
        check_task_config(peg, text)
    # train checks it with every other argument, before a run folder, an env or a result exists
    cfg = TrainConfig(task="peg_insertion", learner="sac", condition="optimal", seed=0, task_config_json=text,
                      runs_dir=tmp_path / "runs", results_dir=tmp_path / "results")
    with pytest.raises(ValueError, match=message):
        train_main(cfg)
    with pytest.raises(ValueError, match=message):
        evaluate_main(EvaluateConfig(task="peg_insertion", learner="probe", condition="optimal", seed=0,
                                     task_config_json=text, results_dir=tmp_path / "results"))
    with pytest.raises(ValueError, match=message):
        run_baseline("optimal", BaselineConfig(task="peg_insertion", learners=("probe",), task_config_json=text,
                                               results_dir=tmp_path / "results", runs_dir=tmp_path / "runs"))
    assert not (tmp_path / "runs").exists() and not (tmp_path / "results").exists()


def test_a_field_of_another_task_is_refused(tmp_path):
    # peg_radius_m is the peg's field only (grip_force_limit_n is the wrench's too)
    with pytest.raises(ValueError, match=r"\['peg_radius_m'\] are not fields of WrenchConfig"):
        check_task_config(load_card("wrench"), '{"peg_radius_m": 0.01}')


@pytest.mark.parametrize("task, text, result", [
    ("wrench", '{"start": "off_head"}', "sac+start-off_head"),
    ("wrench", '{"start": "engaged"}', "sac"),
    ("wrench", '{"start": "sideways"}', r"--task-config-json start='sideways' is not allowed; allowed: 'engaged', 'off_head'"),
    ("shallow_insertion", '{"grasp": "face_pinch", "jig_height_m": 0.05}', "sac+grasp-face_pinch+jig_height_m-0.05"),
    ("shallow_insertion", '{"grasp": "face_pinch"}', r"grasp='face_pinch' needs jig_height_m > 0"),  # the config's check
    ("shallow_insertion", '{"grasp": 1}', r"--task-config-json grasp=1 is not allowed; allowed: 'sides', 'face_pinch'"),
], ids=["wrench-off-head", "wrench-default", "wrench-unknown-start", "shallow-face-pinch-on-a-jig",
        "shallow-face-pinch-without-a-jig", "shallow-grasp-number"])
def test_the_other_tasks_variants(task, text, result):
    card = load_card(task)
    if result.startswith("sac"):
        assert track_learner("sac", "sparse", None, check_task_config(card, text)) == result
    else:
        with pytest.raises(ValueError, match=result):
            check_task_config(card, text)


# --------------------------------------------------------------------------------------------- #
# Names
# --------------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("text, reward_mode, mode, learner", [
    ("{}", "sparse", None, "sac"),
    ('{"grip_force_limit_n": null}', "sparse", None, "sac"),  # the default, given: no variant
    ('{"clearance_m": 0.0003, "impedance_target_floor": "workspace"}', "sparse", None, "sac"),  # defaults only
    (GRIP, "sparse", None, f"sac+{GRIP_NAME}"),
    ('{"grip_force_limit_n": 70.0}', "sparse", None, f"sac+{GRIP_NAME}"),  # 70 and 70.0 are one variant
    ('{"grip_force_limit_n": 70, "clearance_m": 0.0005}', "sparse", None, f"sac+clearance_m-0.0005+{GRIP_NAME}"),
    ('{"clearance_m": 0.0005, "grip_force_limit_n": 70}', "sparse", None, f"sac+clearance_m-0.0005+{GRIP_NAME}"),
    ('{"clearance_m": 0.0003, "grip_force_limit_n": 70}', "sparse", None, f"sac+{GRIP_NAME}"),  # a default field drops
    (GRIP, "dense", IMP, f"sac+dense+{IMP}+{GRIP_NAME}"),
    ('{"start_along_m": [-0.06, -0.03]}', "sparse", None, "sac+start_along_m--0.06_-0.03"),
    ('{"fingers_along_approach": false}', "sparse", None, "sac+fingers_along_approach-false"),
    ('{"impedance_target_floor": "workspace_minus_lead"}', "sparse", None,
     "sac+impedance_target_floor-workspace_minus_lead"),
    ('{"peg_radius_m": 1e20}', "sparse", None, "sac+peg_radius_m.h7c18c9fbdcc8"),  # 1e+20 has a '+': hashed
], ids=["none", "default-null", "defaults-only", "grip", "grip-float", "two-fields", "two-fields-other-order",
        "a-default-field-drops", "dense-impedance-grip", "a-tuple", "a-bool", "a-string", "hashed"])
def test_the_variant_names_the_track(text, reward_mode, mode, learner, peg):
    variant = check_task_config(peg, text)
    assert track_learner("sac", reward_mode, mode, variant) == learner
    assert run_name(peg, "sac", "optimal", 0, reward_mode, mode, variant) == f"peg_insertion__{learner}__optimal__seed0"
    assert result_path(Path("r"), peg, learner, "optimal", "quick", 0).name == f"{learner}__optimal__quick__seed0.json"
    # the task as it ships adds nothing to the envs' kwargs (its runs' config.json stay as they were)
    assert task_env_kwargs(variant) == ({} if learner.split("+")[-1] in ("sac", IMP) else {"task_config": variant})


def test_a_long_variant_is_one_hash(peg):
    text = json.dumps({"start_along_m": [-0.061, -0.031], "start_across_m": [-0.011, 0.011], "start_height_m": [0.051, 0.11],
                       "tcp_workspace_low_m": [-0.121, -0.151, -0.131], "tcp_workspace_high_m": [0.121, 0.151, 0.21]})
    v = check_task_config(peg, text)
    name = task_variant_suffix(v)
    assert name.startswith("task_config.h") and len(name) == len("task_config.h") + 12
    assert task_variant_suffix(dict(reversed(list(v.items())))) == name  # key order irrelevant here too


def test_the_interrupted_runs_resume_command_keeps_its_variant():
    from fixture_bench.harness.train import resume_command

    assert resume_command(TrainConfig(task_config_json=GRIP)).endswith(f"--task-config-json '{GRIP}' --resume")
    assert "--task-config-json" not in resume_command(TrainConfig())


def test_the_baseline_names_its_variant_rows(peg, tmp_path, capsys):
    # a result of the variant that exists is the variant's (skipped); the task's own row of that seed is another file
    have = tmp_path / "results" / "peg_insertion" / f"probe+{GRIP_NAME}__optimal__quick__seed0.json"
    have.parent.mkdir(parents=True)
    have.write_text("{}")
    out = run_baseline("optimal", BaselineConfig(task="peg_insertion", learners=("probe",), task_config_json=GRIP,
                                                 results_dir=tmp_path / "results", runs_dir=tmp_path / "runs"))
    assert out == [have] and f"{have.name} exists; skipped" in capsys.readouterr().out
    # the learned placement (its own run_one) runs the task as it ships: a variant is refused before any run
    with pytest.raises(ValueError, match=r"--task-config-json: condition 'learned' runs its own way"):
        run_baseline("learned", BaselineConfig(task="peg_insertion", task_config_json=GRIP, results_dir=tmp_path / "r2"),
                     lambda learner, seed, run_dir: pytest.fail("ran"))
    assert not (tmp_path / "r2").exists() and not (tmp_path / "runs").exists()


# --------------------------------------------------------------------------------------------- #
# The leaderboard keeps a variant's rows apart
# --------------------------------------------------------------------------------------------- #
def _result(learner: str, seed: int, final: float, variant: dict | None = None) -> dict:
    rows = [{"step": 2000, "episodes": 20, "success_once": final, "success_at_end": final,
             "episode_success_once": [1] * round(20 * final) + [0] * (20 - round(20 * final))}]
    r = {"schema": "fixture_bench.harness_result/1", "task": "peg_insertion", "env_id": "FixturePegInsertion-v2",
         "learner": learner, "condition": "optimal", "profile": "quick", "seed": seed, "metric": "success_once",
         "reward_mode": "sparse", "control_mode": "pd_ee_delta_pos_held", "control_mode_supported": True,
         "env_steps": 2000, "finished": False, "curve": rows, "cross_evaluation": {},
         "final": {"step": 2000, "success_once": final, "success_at_end": final, "episodes": 20},
         "wall_time_s": 10.0, "training": None,
         "provenance": {"commit": "0123456789abcdef0123456789abcdef01234567", "dirty": False, "hardware": "test-cpu"}}
    if variant:
        r |= {"task_config": {"grip_force_limit_n": None} | variant, "task_config_changed": variant}
    return validate_harness_result(r, learner)


def test_default_and_variant_results_land_in_separate_rows(peg):
    grip = {"grip_force_limit_n": 70.0}
    results = [(Path(f"{i}.json"), r) for i, r in enumerate([
        _result("sac", 0, 0.6), _result("sac", 1, 0.4),
        _result(f"sac+{GRIP_NAME}", 0, 0.1, grip), _result(f"sac+{GRIP_NAME}", 1, 0.3, grip),
        _result("sac", 2, 0.2, grip),  # a variant's result whose name does not say so (a hand-made file) still apart
    ])]
    assert sorted(_groups(results)) == [("sac", "optimal", "quick"), ("sac @ grip_force_limit_n = 70.0", "optimal", "quick"),
                                        (f"sac+{GRIP_NAME}", "optimal", "quick")]
    entries = {e["learner"]: e for e in task_leaderboard(peg, results)["entries"]}
    assert (entries["sac"]["seeds"], entries["sac"]["mean"]) == (2, pytest.approx(0.5))
    assert "task_config_changed" not in entries["sac"]  # the task's own rows as they were
    assert (entries[f"sac+{GRIP_NAME}"]["seeds"], entries[f"sac+{GRIP_NAME}"]["mean"]) == (2, pytest.approx(0.2))
    assert entries[f"sac+{GRIP_NAME}"]["task_config_changed"] == grip
    assert learner_label(results[2][1]) == f"sac+{GRIP_NAME}"  # named once


def test_a_result_whose_record_disagrees_with_itself_is_refused():
    r = _result(f"sac+{GRIP_NAME}", 0, 0.1, {"grip_force_limit_n": 70.0})
    r["task_config"]["grip_force_limit_n"] = 60.0
    with pytest.raises(ValueError, match=r"task_config_changed\['grip_force_limit_n'\]=70.0 is not the recorded "
                                         r"task_config's value \(60.0\)"):
        validate_harness_result(r, "r.json")


# --------------------------------------------------------------------------------------------- #
# A tiny run of the variant
# --------------------------------------------------------------------------------------------- #
def test_a_grip_variant_run_is_trained_recorded_and_kept_to_its_variant(tmp_path, tiny_peg_card):
    card = tiny_peg_card
    common = dict(task=str(card), learner="sac", condition="optimal", seed=0, profile="tiny", eval_num_envs=1,
                  results_dir=tmp_path / "results")
    train_args = dict(runs_dir=tmp_path / "runs", training_steps=200, checkpoint_interval_steps=200,
                      learner_args="--learning-starts 100 --batch-size 32")
    r = train_main(TrainConfig(**common, task_config_json=GRIP, **train_args))
    run_dir = tmp_path / "runs" / f"peg_insertion__sac+{GRIP_NAME}__optimal__seed0"
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [run_dir.name]
    path = tmp_path / "results" / "peg_insertion" / f"sac+{GRIP_NAME}__optimal__tiny__seed0.json"
    on_disk = json.loads(path.read_text())
    validate_harness_result(on_disk, str(path))
    assert on_disk["learner"] == r["learner"] == f"sac+{GRIP_NAME}"
    assert on_disk["task_config_changed"] == {"grip_force_limit_n": 70.0}
    assert on_disk["task_config"]["grip_force_limit_n"] == 70.0 and on_disk["task_config"]["clearance_m"] == 0.0003
    # the cross-evaluation ran the variant too (one task config over every evaluated condition), kept once at the top
    assert sorted(on_disk["cross_evaluation"]) == ["none", "suboptimal"]
    rows = on_disk["curve"] + [row for rows in on_disk["cross_evaluation"].values() for row in rows]
    assert len(rows) == 3 and all("task_config" not in row and "task_config_changed" not in row for row in rows)
    assert learner_label(on_disk) == f"sac+{GRIP_NAME}"
    stored = json.loads((run_dir / "config.json").read_text())
    assert stored["env_kwargs"] == {"task_config": {"grip_force_limit_n": 70.0}, "max_episode_steps": 100}
    # an env made as the run made its envs has the fingers' drives capped at 70 N (the robot's own limit is 200 N)
    env = gym.make(stored["env_id"], fixture=stored["fixture"], obs_mode="state", sim_backend="physx_cpu",
                   render_backend="cpu", **stored["env_kwargs"])
    try:
        gripper = env.unwrapped.agent.controller.controllers["gripper"]
        assert [float(j.force_limit[0]) for j in gripper.joints] == [70.0, 70.0]
        assert env.unwrapped.task_config_record == {k: on_disk[k] for k in ("task_config", "task_config_changed")}
    finally:
        env.close()

    # evaluating the folder under the task as it ships, or under another variant, is refused before any env
    for given, asked in (("{}", r"'the task as it ships' \(\{\}\)"), ('{"grip_force_limit_n": 60}',
                                                                      r'\{"grip_force_limit_n": 60.0\}')):
        with pytest.raises(ValueError, match=rf"trained with task variant \{{\"grip_force_limit_n\": 70.0\}}; this "
                                             rf"evaluation asks for {asked}: give the run's own --task-config-json"):
            evaluate_main(EvaluateConfig(**{**common, "results_dir": tmp_path / "other"}, run_dir=run_dir,
                                         task_config_json=given))
    assert not (tmp_path / "other").exists()
    # --resume under the task as it ships (or another variant) finds no run of its own and names the variant's
    for given in ("{}", '{"grip_force_limit_n": 60}'):
        with pytest.raises(ValueError, match=rf"--resume: there is no run peg_insertion__sac.*__optimal__seed0 of task "
                                             rf"variant .* it holds peg_insertion__sac\+{GRIP_NAME}__optimal__seed0 \(task "
                                             r'variant \{"grip_force_limit_n": 70.0\}\): give that run\'s own '
                                             r"--task-config-json"):
            train_main(TrainConfig(**{**common, "results_dir": tmp_path / "other"}, task_config_json=given, resume=True,
                                   **train_args))
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [run_dir.name] and not (tmp_path / "other").exists()
    # the default's name is as it was
    assert run_name(load_card_file(card), "sac", "optimal", 0, "sparse") == "peg_insertion__sac__optimal__seed0"
