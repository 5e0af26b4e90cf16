"""The robustness run's episodes depend on their index alone (the scene rebuilt before each), chosen episodes re-run
(``--only-episodes``) as the full run ran them, the peg's displacement is checked per physics step, and PhysX's
reported velocity is a diagnostic."""

from __future__ import annotations

import json

import pytest

import fixture_bench.benchmarks.robustness as rob
from fixture_bench.benchmarks.robustness import RobustnessConfig, Tally, conditions, episode_plan

IMPEDANCE = "pd_ee_impedance_pos_held"


@pytest.mark.parametrize("kwargs, message", [
    (dict(only_episodes=()), "non-empty list"),
    (dict(only_episodes=(-1,)), r"got -1"),
    (dict(only_episodes=(1000,)), r"in \[0, 999\].*got 1000"),
    (dict(episodes=10, only_episodes=(10,)), r"in \[0, 9\] \(--episodes 10\), got 10"),
    (dict(only_episodes=(3, 3)), "repeated index"),
    (dict(only_episodes=(True,)), "got True"),
    (dict(only_episodes=("4",)), "got '4'"),
    (dict(only_episodes=(2.0,)), "got 2.0"),
    (dict(only_episodes=(4,), write=True), "pass --no-write"),
    (dict(only_episodes=(4,), resume="partial.json"), "exclude each other"),
], ids=["empty", "negative", "beyond-episodes", "beyond-set-episodes", "repeated", "bool", "string", "float",
        "with-write", "with-resume"])
def test_only_episodes_refuses_bad_values(kwargs, message):
    kwargs = {"write": False, **kwargs}
    with pytest.raises(ValueError, match=message):
        RobustnessConfig(**kwargs)


@pytest.mark.parametrize("rebuild, only, plan", [
    (True, None, [(0, True), (1, True), (2, True)]),
    (True, (2, 0), [(0, True), (2, True)]),
    # episodes 0, 1, 4 share an env (physical fixture, no field); 2 and 3 have their own: the history is 0 and 1
    (False, (4,), [(0, False), (1, False), (4, True)]),
    (False, (2,), [(2, True)]),
    # 1 (optimal) shares the env of 0, 4, 7, 10, 14, 15; 16 (optimal+field) that of 2, 5, 8, 11
    (False, (16, 1), [(0, False), (1, True), (2, False), (4, False), (5, False), (7, False), (8, False), (10, False),
                      (11, False), (14, False), (15, False), (16, True)]),
], ids=["full-run", "rebuilt-alone", "history-of-its-env", "first-of-its-env", "two-with-their-histories"])
def test_episode_plan(rebuild, only, plan):
    cfg = RobustnessConfig(episodes=3 if only is None else 20, rebuild_scene_each_episode=rebuild, only_episodes=only,
                           write=False)
    assert episode_plan(cfg) == plan


def test_rerun_without_rebuild_replays_the_history_unchecked(monkeypatch):
    seen = []

    class Env:
        def close(self):
            pass

    monkeypatch.setattr(rob, "make_envs", lambda cfg: {c.env_key: Env() for c in conditions()})

    def fake_episode(cfg, env, cond, episode, tally):
        seen.append(episode)
        tally.violation("too_fast", dict(episode=episode, step=0), {})

    monkeypatch.setattr(rob, "run_episode", fake_episode)
    out = rob.run(RobustnessConfig(episodes=10, rebuild_scene_each_episode=False, only_episodes=(4,), write=False))
    assert seen == [0, 1, 4]
    assert [v["episode"] for v in out["violations"]] == [4]  # the history's violations are not the re-run's
    assert out["history_episodes"] == [0, 1] and out["checks"]["too_fast"]["count"] == 1


def _episode_stats(cfg, episodes):
    """Per-condition statistics of the last of ``episodes``, run in that order in fresh envs."""
    envs = rob.make_envs(cfg)
    conds = conditions()
    try:
        for e in episodes:
            tally = Tally(50)
            rob.run_episode(cfg, envs[conds[e % len(conds)].env_key], conds[e % len(conds)], e, tally)
    finally:
        for env in envs.values():
            env.close()
    return json.dumps(tally.per_condition, sort_keys=True), tally.violations


def test_an_episode_depends_on_its_index_alone():
    """Episode 216 of the peg's impedance run: after episode 202 in the same env it runs differently unless the scene
    is rebuilt (PhysX keeps state across resets); rebuilt, it is the same alone and after any history."""
    old = RobustnessConfig(control_mode=IMPEDANCE, rebuild_scene_each_episode=False, write=False)
    assert _episode_stats(old, [216]) != _episode_stats(old, [202, 216])
    new = RobustnessConfig(control_mode=IMPEDANCE, write=False)
    alone = _episode_stats(new, [216])
    assert alone == _episode_stats(new, [202, 216])
    assert alone[0] == _episode_stats(old, [216])[0]  # a rebuilt scene is a fresh one


def test_only_episodes_reruns_an_episode_as_the_run_ran_it():
    full = rob.run(RobustnessConfig(episodes=5, memory_baseline_episodes=1, write=False))
    again = rob.run(RobustnessConfig(episodes=5, only_episodes=(4,), write=False))  # 4 ran after 0 and 1 in its env
    name = conditions()[4].name
    assert again["per_condition"] == {name: full["per_condition"][name]}
    assert [v for v in full["violations"] if v["episode"] == 4] == again["violations"]


def test_resume_refuses_a_checkpoint_from_before_the_rebuild(tmp_path):
    cfg = RobustnessConfig(episodes=3, write=False)
    stored = {"config": {k: v for k, v in rob._config_dict(cfg).items() if k != "rebuild_scene_each_episode"},
              "episodes_done": 1}
    with pytest.raises(ValueError, match=r"rebuild_scene_each_episode=True \(checkpoint False\)"):
        rob._check_resume(RobustnessConfig(episodes=3, write=False, resume=tmp_path / "c.json"), stored)


def _checks(**counts):
    return {k: {"count": counts.get(k, 0), "steps": counts.get(k, 0)} for k in rob.CHECKS}


@pytest.mark.parametrize("counts, passed", [
    ({}, True),
    ({"velocity_spike": 7}, True),  # PhysX's reported velocity, not the peg's motion: a diagnostic
    ({"physics_step_too_fast": 1}, False),
    ({"too_fast": 1, "velocity_spike": 1}, False),
    ({"out_of_workspace": 2}, False),
    ({"exceptions": 1}, False),
    ({"hand_turns_too_fast": 3, "joint_too_fast": 5}, True),  # the arm beyond a real Panda's limits: diagnostics
    ({"hand_too_fast": 1, "joint_too_fast": 1}, False),
], ids=["clean", "only-velocity-spikes", "physics-step-too-fast", "too-fast", "out-of-workspace", "exception",
        "only-arm-speed-diagnostics", "hand-too-fast"])
def test_checks_pass(counts, passed):
    assert rob.checks_pass(_checks(**counts)) is passed


def test_the_physics_step_hook_is_removed_after_an_episode(monkeypatch):
    """Each episode records the peg after every physics step through the env's physics-step hook
    (``FixtureTaskEnv.physics_step_hook``), and removes it after the episode, also when the episode raises."""
    cfg = RobustnessConfig(write=False)
    envs = rob.make_envs(cfg)
    cond = conditions()[0]
    env = envs[cond.env_key]
    u = env.unwrapped
    seen = []
    real_step = env.step

    def step(a):
        out = real_step(a)
        (hook,) = u.physics_step_hooks  # the episode's one hook
        recorded = hook.__closure__[hook.__code__.co_freevars.index("physics_p")].cell_contents
        seen.append(len(recorded))  # the positions recorded in this control step
        if len(seen) == 2:
            raise RuntimeError("boom")
        return out

    monkeypatch.setattr(env, "step", step)
    tally = Tally(10)
    try:
        rob.run_episode(cfg, env, cond, 0, tally)
    finally:
        for e in envs.values():
            e.close()
    assert seen == [u.sim_freq // u.control_freq] * 2  # one position per physics step of the control step
    assert u.physics_step_hooks == ()
    assert "_after_simulation_step" not in vars(u)  # nothing patched onto the env
    assert tally.checks["exceptions"]["count"] == 1 and "boom" in tally.violations[0]["error"]


@pytest.mark.parametrize("new_rules, physics_cell, spike_cell, ratio_cell", [
    # a file from before the physics-step check: velocity spikes were failures then, and the speed ratio took them in
    (False, "–", "7", "2.88 (with reported velocity)"),
    (True, "0", "7 (diagnostic)", "0.612"),
], ids=["older-file", "file-with-diagnostics"])
def test_the_table_says_which_rules_a_run_had(new_rules, physics_cell, spike_cell, ratio_cell):
    from pathlib import Path

    from fixture_bench.results import store, tables

    path = Path(__file__).resolve().parents[1] / "leaderboards/results/robustness/20261224T220642Z_cpu-2core.json"
    obj = json.loads(path.read_text())  # the peg's bounded impedance run, 7 velocity spikes
    if new_rules:
        obj["checks"]["physics_step_too_fast"] = {"count": 0, "steps": 0, "max_displacement_speed_m_s": 1.0,
                                                  "max_displacement_speed_over_bound": 0.6123}
        obj["diagnostic_checks"] = ["velocity_spike"]
    obj = store.validate_result(obj, "robustness", str(path))
    md = tables.render_robustness([(path, obj)], "cmd").splitlines()
    header = next(ln for ln in md if ln.startswith("| date"))
    cells = [c.strip() for c in next(ln for ln in md if path.name in ln).split("|")]
    names = [c.strip() for c in header.split("|")]
    assert cells[names.index("too fast per physics step")] == physics_cell
    assert cells[names.index("velocity spikes")] == spike_cell
    assert cells[names.index("max displacement speed / bound")] == ratio_cell


def test_a_resumed_tally_does_not_invent_the_displacement_ratio():
    """A checkpoint from before ``max_displacement_speed_over_bound`` leaves it None (its episodes' ratio is not known),
    so the table shows the file's older ratio instead of one over the resumed episodes alone."""
    assert Tally(10).checks["physics_step_too_fast"]["max_displacement_speed_over_bound"] == 0.0
    old = Tally(10, state={"checks": {k: {"count": 0, "steps": 0} for k in rob.CHECKS}})
    assert old.checks["too_fast"]["max_displacement_speed_over_bound"] is None
    assert old.checks["physics_step_too_fast"]["max_displacement_speed_over_bound"] is None
