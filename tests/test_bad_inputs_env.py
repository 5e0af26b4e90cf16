"""Bad input at the env layer, for every task, through ``gym.make`` and fixture_bench's single-env and vec makers:
each case raises a ValueError or TypeError whose message names the value and what is allowed, before the
simulator sees it. Also: the control modes a task is defined for, the explicit opt-in to another (recorded), and
a normal episode, so the checks refuse only what they should."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils.registration import REGISTERED_ENVS

from fixture_bench.scene.agents import control_modes
from fixture_bench.scene.fixtures import StepwiseRetreat
from fixture_bench.vector.single_env import make_single_env
from fixture_bench.tasks import TASK_IDS
from fixture_bench.tasks.base import default_control_mode_record
from fixture_bench.vector.vec_env import make_vec_env

pytestmark = pytest.mark.timeout(300)

CPU = dict(sim_backend="physx_cpu", render_backend="cpu")
MODES = {"FixturePegInsertion-v2": "pd_ee_delta_pos_held", "FixtureWrench-v1": "pd_ee_delta_pose_held",
         "FixtureShallowInsertion-v1": "pd_ee_planar_pitch_gripper"}
"""Each task's default control mode."""
OFFERED = {"FixturePegInsertion-v2": "pd_ee_delta_pos_held, pd_ee_impedance_pos_held",
           "FixtureWrench-v1": "pd_ee_delta_pose_held, pd_ee_impedance_pose_held",
           "FixtureShallowInsertion-v1": "pd_ee_planar_pitch_gripper, pd_ee_impedance_planar_pitch_gripper"}
"""The control modes each task is defined for (the impedance modes opt-in), as its errors list them."""
SHAPE_ALLOWED = r"must have shape \({d},\) or \(num_envs, {d}\)"


def _make(task_id: str, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ManiSkill's notices about the CPU backend
        return gym.make(task_id, **{**CPU, **kwargs})


# --------------------------------------------------------------------------------------------- #
# Construction: refused before ManiSkill builds anything
# --------------------------------------------------------------------------------------------- #
def _other_mode(task_id: str) -> str:
    return next(m for t, m in MODES.items() if t != task_id)


CONSTRUCTION = [
    # id, kwargs (a callable of the task id where they depend on it), exception, message pattern
    ("num_envs-0", dict(num_envs=0), ValueError, r"num_envs must be an int >= 1, got 0"),
    ("num_envs-negative", dict(num_envs=-2), ValueError, r"num_envs must be an int >= 1, got -2"),
    ("num_envs-float", dict(num_envs=1.5), ValueError, r"num_envs must be an int >= 1, got 1\.5"),
    ("num_envs-bool", dict(num_envs=True), ValueError, r"num_envs must be an int >= 1, got True"),
    ("sim_backend-bogus", dict(sim_backend="bogus"), ValueError, r"unknown sim_backend 'bogus'; allowed: auto, cpu, physx_cpu"),
    ("sim_backend-bad-device", dict(sim_backend="physx_cuda:x"), ValueError, r"unknown sim_backend 'physx_cuda:x'; allowed:"),
    ("sim_backend-cpu-device", dict(sim_backend="physx_cpu:0"), ValueError, r"unknown sim_backend 'physx_cpu:0'; allowed:"),
    ("sim_backend-not-str", dict(sim_backend=3), ValueError, r"unknown sim_backend 3; allowed:"),
    ("cpu-two-envs", dict(sim_backend="physx_cpu", num_envs=2), ValueError,
     r"sim_backend='physx_cpu' simulates one env per process, got num_envs=2; use a CUDA backend or .*make_vec_env"),
    ("schedule-str", dict(fixture_schedule="bogus"), ValueError,
     r"fixture_schedule must be a schedule such as fixture_bench\.scene\.fixtures\.StepwiseRetreat .*, got 'bogus'"),
    ("schedule-teleports", dict(fixture_schedule=StepwiseRetreat(speed_m_per_s=1e6)), ValueError,
     r"fixture_schedule\.speed_m_per_s=1000000\.0 m/s moves the fixture more than its thinnest dimension .*allowed: up to"),
    ("control-pd_joint_pos", dict(control_mode="pd_joint_pos"), ValueError,
     r"control_mode 'pd_joint_pos' is not one \w+ is defined for; allowed: {mode} \(.*allow_unsupported_control_mode=True"),
    ("control-maniskill-ee", dict(control_mode="pd_ee_delta_pos"), ValueError,
     r"control_mode 'pd_ee_delta_pos' is not one \w+ is defined for; allowed: {mode} "),
    ("control-other-task", lambda t: dict(control_mode=_other_mode(t)), ValueError,
     r"control_mode '\w+' is not one \w+ is defined for; allowed: {mode} "),
    ("control-bogus-opted-in", dict(control_mode="bogus", allow_unsupported_control_mode=True), ValueError,
     r"unknown control_mode 'bogus'; the robot's modes: pd_ee_delta_pos, "),
    ("opt-in-not-bool", dict(control_mode="pd_joint_pos", allow_unsupported_control_mode="yes"), TypeError,
     r"allow_unsupported_control_mode must be a bool, got 'yes'"),
    ("opt-in-with-field", dict(control_mode="pd_joint_pos", allow_unsupported_control_mode=True, potential_field=True),
     ValueError, r"potential_field=True acts on the translation command of \w+'s own control modes \({mode}\), not on "
     r"control_mode 'pd_joint_pos'"),
    ("opt-in-with-motor-noise", dict(control_mode="pd_joint_pos", allow_unsupported_control_mode=True,
                                     uncertainty={"motor_noise": 0.1}),
     ValueError, r"motor_noise=0\.1 perturbs the translation command of \w+'s own control modes \({mode}\); with "
     r"control_mode 'pd_joint_pos' pass uncertainty="),
]


@pytest.mark.parametrize("task_id", TASK_IDS)
@pytest.mark.parametrize("kwargs, exc, pattern", [c[1:] for c in CONSTRUCTION], ids=[c[0] for c in CONSTRUCTION])
def test_construction_refuses(task_id, kwargs, exc, pattern):
    kwargs = kwargs(task_id) if callable(kwargs) else kwargs
    with pytest.raises(exc, match=pattern.replace("{mode}", OFFERED[task_id])):
        _make(task_id, **kwargs)


# --------------------------------------------------------------------------------------------- #
# Step, reset and move_fixture on a made env
# --------------------------------------------------------------------------------------------- #
ACTIONS = [
    # id, action from the action dim d, exception, message pattern
    ("string", lambda d: "abc", TypeError, r"action must be an array of real numbers \(a float or int .*\), got str 'abc'"),
    ("object", lambda d: object(), TypeError, r"action must be an array of real numbers .*, got object <object object"),
    ("none-in-list", lambda d: [None] * d, TypeError, r"action must hold real numbers \(a float or int array\), got an "
     r"array of dtype object: list \[None"),
    ("complex-numpy", lambda d: np.zeros(d, np.complex64), TypeError,
     r"action must hold real numbers \(a float or int array\), got an array of dtype complex64"),
    ("complex-tensor", lambda d: torch.zeros(1, d, dtype=torch.complex64), TypeError,
     r"action must hold real numbers \(a float or int array\), got a tensor of dtype torch\.complex64"),
    ("complex-python", lambda d: [1j] * d, TypeError, r"got an array of dtype complex128: list \[1j"),
    ("bool-array", lambda d: np.ones(d, bool), TypeError, r"got an array of dtype bool"),
    ("strings-in-list", lambda d: ["0.1"] * d, TypeError, r"got an array of dtype <U3: list \['0\.1'"),
    ("ragged", lambda d: [[0.0] * d, [0.0]], ValueError, r"action must be a rectangular array of numbers, got list"),
    ("shape-two-rows", lambda d: np.zeros((2, d)), ValueError, SHAPE_ALLOWED + r", got \(2, {d}\) \(num_envs=1\)"),
    ("shape-2x3", lambda d: np.zeros((2, 3)), ValueError, SHAPE_ALLOWED + r", got \(2, 3\) \(num_envs=1\)"),
    ("shape-short", lambda d: np.zeros(d - 1), ValueError, SHAPE_ALLOWED + r", got \({dm1},\) \(num_envs=1\)"),
    ("shape-scalar", lambda d: 0.5, ValueError, SHAPE_ALLOWED + r", got \(\) \(num_envs=1\)"),
    ("shape-3d", lambda d: np.zeros((1, d, 1)), ValueError, SHAPE_ALLOWED + r", got \(1, {d}, 1\) \(num_envs=1\)"),
    ("nan", lambda d: [float("nan")] * d, ValueError, r"action contains NaN or inf: \[\[nan"),
]
RESETS = [
    ("options-str", dict(options="str"), TypeError, r"reset options must be a dict or None, got str 'str'"),
    ("options-list", dict(options=[("fixture", "none")]), TypeError, r"reset options must be a dict or None, got list"),
    ("options-unknown", dict(options={"fixtrue": "none"}), ValueError,
     r"unknown reset option\(s\) \['fixtrue'\]; allowed: fixture, fixture_pose, layout_seed"),
    ("env_idx-out-of-range", dict(options={"env_idx": [1]}), ValueError,
     r"reset option env_idx must be a non-empty 1-D sequence of env indices in \[0, 0\] \(num_envs=1\), got \[1\]"),
    ("env_idx-negative", dict(options={"env_idx": torch.tensor([-1])}), ValueError,
     r"env_idx must be a non-empty 1-D sequence of env indices in \[0, 0\] .*got tensor\(\[-1\]\)"),
    ("env_idx-float", dict(options={"env_idx": [0.0]}), ValueError, r"env indices in \[0, 0\] .*got \[0\.0\]"),
    ("env_idx-empty", dict(options={"env_idx": []}), ValueError, r"env indices in \[0, 0\] .*got \[\]"),
    ("env_idx-2d", dict(options={"env_idx": [[0]]}), ValueError, r"env indices in \[0, 0\] .*got \[\[0\]\]"),
]


@pytest.fixture(scope="module")
def made(request):
    """Per task, one env of each maker (gym.make, make_single_env, make_vec_env), reset once; closed at the end."""
    envs = {}
    yield lambda task_id, maker: envs.setdefault((task_id, maker), _made(task_id, maker))
    for e in envs.values():
        e.close()


def _made(task_id: str, maker: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if maker == "gym.make":
            env = _make(task_id, obs_mode="state")
        elif maker == "single":
            env = make_single_env(task_id, obs_mode="state")
        else:
            env = make_vec_env(task_id, 1, backend=maker)
    env.reset(seed=0)
    return env


def _action_dim(env) -> int:
    space = env.single_action_space if hasattr(env, "single_action_space") else env.action_space
    return int(space.shape[-1])


@pytest.mark.parametrize("task_id", TASK_IDS)
@pytest.mark.parametrize("action, exc, pattern", [c[1:] for c in ACTIONS], ids=[c[0] for c in ACTIONS])
def test_step_refuses_bad_action(made, task_id, action, exc, pattern):
    env = made(task_id, "gym.make")
    d = _action_dim(env)
    with pytest.raises(exc, match=pattern.format(d=d, dm1=d - 1)):
        env.step(action(d))


# the makers' own paths: the single env's numpy wrapper and the vec envs' torch interface (whose shape is
# always (num_envs, d))
# (the single env's wrapper hands numpy arrays on: the message names the array)
REFUSED = r"action must (be an array of|hold) real numbers \(a float or int .*\), got "
MAKER_ACTIONS = [
    ("string", lambda d: "abc", TypeError, REFUSED + r".*'abc'"),
    ("object", lambda d: object(), TypeError, REFUSED + r".*<object object at"),
    ("complex-numpy", lambda d: np.zeros((1, d), np.complex64), TypeError, REFUSED + r".*complex64"),
    ("complex-tensor", lambda d: torch.zeros(1, d, dtype=torch.complex64), TypeError, REFUSED + r".*complex64"),
    ("strings-in-list", lambda d: [["0.1"] * d], TypeError, REFUSED + r".*<U3.*'0\.1'"),
]


@pytest.mark.parametrize("maker", ["single", "cpu"])
@pytest.mark.parametrize("task_id", TASK_IDS)
@pytest.mark.parametrize("action, exc, pattern", [c[1:] for c in MAKER_ACTIONS], ids=[c[0] for c in MAKER_ACTIONS])
def test_makers_refuse_bad_action(made, maker, task_id, action, exc, pattern):
    env = made(task_id, maker)
    with pytest.raises(exc, match=pattern):
        env.step(action(_action_dim(env)))


@pytest.mark.parametrize("maker, shape", [("single", (2, 3)), ("cpu", (2, 3)), ("batched-cpu", (2, 3)), ("cpu", (3,)),
                                          ("batched-cpu", (1, 3, 1))],
                         ids=["single-2x3", "vec-cpu-2x3", "vec-batched-2x3", "vec-cpu-unbatched", "vec-batched-3d"])
def test_makers_refuse_bad_action_shape(made, maker, shape):
    env = made("FixturePegInsertion-v2", maker)
    with pytest.raises(ValueError, match=rf"action must have shape .*got {tuple(shape)!r}".replace("(", r"\(").replace(")", r"\)")):
        env.step(np.zeros(shape, np.float32))


@pytest.mark.parametrize("task_id", TASK_IDS)
@pytest.mark.parametrize("kwargs, exc, pattern", [c[1:] for c in RESETS], ids=[c[0] for c in RESETS])
def test_reset_refuses_bad_options(made, task_id, kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        made(task_id, "gym.make").reset(seed=0, **kwargs)


@pytest.mark.parametrize("maker", ["single", "cpu", "batched-cpu"])
def test_makers_refuse_bad_reset_options(made, maker):
    env = made("FixturePegInsertion-v2", maker)
    with pytest.raises(TypeError, match=r"reset options must be a dict or None, got str 'str'"):
        env.reset(seed=0, options="str")
    with pytest.raises(ValueError, match=r"env_idx must be a non-empty 1-D sequence of env indices in \[0, 0\] .*got \[3\]"):
        env.reset(seed=0, options={"env_idx": [3]})


@pytest.mark.parametrize("task_id", TASK_IDS)
@pytest.mark.parametrize("speed", [1e6, "bound+1%"], ids=["1e6-m-per-s", "just-above-the-bound"])
def test_move_fixture_refuses_teleporting_speed(made, task_id, speed):
    u = made(task_id, "gym.make").unwrapped
    thinnest = 2 * min(u.fixture_spec.geometry.half_size_m)
    assert u.max_fixture_speed_m_per_s == pytest.approx(thinnest * u.sim_freq)
    v = u.max_fixture_speed_m_per_s * 1.01 if speed == "bound+1%" else speed
    moving, target = u._fixture_moving, u._fx_target.clone()
    with pytest.raises(ValueError, match=rf"speed_m_per_s={v!r} m/s moves the fixture more than its thinnest dimension "
                                         rf"\({thinnest * 1000:g} mm\) in one physics step.*allowed: up to "
                                         rf"{u.max_fixture_speed_m_per_s:g} m/s"):
        u.move_fixture(u.optimal_fixture_pose, v)
    assert u._fixture_moving == moving and torch.equal(u._fx_target, target)  # refused before anything changed
    u.move_fixture(u.fixture_pose, u.max_fixture_speed_m_per_s)  # the bound itself is allowed (a move onto itself)
    assert u._fixture_moving
    u.reset(seed=0)  # the move is spent at the next physics step; the shared env starts clean anyway


# --------------------------------------------------------------------------------------------- #
# What still works
# --------------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("task_id", TASK_IDS)
def test_normal_episode_runs(made, task_id):
    """A whole episode of the task's own mode, with each action form a user may pass, and ``None`` (ManiSkill's
    step without a new action)."""
    env = made(task_id, "gym.make")
    u = env.unwrapped
    assert (u.control_mode, u.control_mode_supported) == (MODES[task_id], True)
    assert u.control_mode_record == {"control_mode": MODES[task_id], "control_mode_supported": True}
    assert default_control_mode_record(task_id) == u.control_mode_record  # what the outer loop's result records
    env.reset(seed=1)
    d = _action_dim(env)
    forms = [None, np.zeros(d, np.float64), torch.zeros(1, d), [0.0] * d, np.zeros((1, d), np.int64)]
    steps = REGISTERED_ENVS[task_id].max_episode_steps
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(forms[t % len(forms)])
        assert bool(torch.isfinite(obs).all())
        assert bool(truncated) == (t == steps - 1)


@pytest.mark.parametrize("maker", ["single", "cpu", "batched-cpu"])
def test_makers_still_step(made, maker):
    env = made("FixturePegInsertion-v2", maker)
    env.reset(seed=2)
    for action in (np.zeros((1, 3), np.float32) if maker != "single" else np.zeros(3, np.float32),
                   torch.zeros(1, 3, dtype=torch.float64)):
        env.step(action)
    if maker != "single":
        assert env.control_mode_record() == {"control_mode": "pd_ee_delta_pos_held", "control_mode_supported": True}


def test_unsupported_control_mode_opt_in_is_recorded():
    """``allow_unsupported_control_mode=True`` runs another of the robot's modes; the env, the vec env and the result
    rows the harness writes say so."""
    from fixture_bench.cards import load_card
    from fixture_bench.harness.evaluate import EpisodeStats
    from fixture_bench.results.store import build_result

    assert "pd_joint_pos" in control_modes()
    kwargs = dict(control_mode="pd_joint_pos", allow_unsupported_control_mode=True)
    env = _make("FixturePegInsertion-v2", obs_mode="state", **kwargs)
    try:
        u = env.unwrapped
        assert (u.control_mode, u.control_mode_supported, u.allow_unsupported_control_mode) == ("pd_joint_pos", False, True)
        env.reset(seed=0)
        assert env.action_space.shape == (8,)  # 7 joints and the gripper
        for _ in range(3):
            env.step(env.action_space.sample())
        record = u.control_mode_record
    finally:
        env.close()
    assert record == {"control_mode": "pd_joint_pos", "control_mode_supported": False}
    with make_vec_env("FixturePegInsertion-v2", 1, env_kwargs=kwargs) as vec:
        assert vec.control_mode_record() == record

    card = load_card("peg_insertion")
    stats = EpisodeStats(seeds=(10000,), success_once=(False,), success_at_end=(False,), returns=(-1.0,), wall_time_s=0.1,
                         control=record)
    row = stats.summary(0)
    assert (row["control_mode"], row["control_mode_supported"]) == ("pd_joint_pos", False)
    result = build_result(card, learner="probe", condition="optimal", profile=card.profile("quick"), seed=0,
                          reward_mode="sparse", env_steps=0, finished=True, curves={"optimal": [row]}, training=None,
                          evaluation_wall_time_s=0.1, training_wall_time_s=0.0, evaluation_num_envs=1)
    assert (result["control_mode"], result["control_mode_supported"]) == ("pd_joint_pos", False)
    other = EpisodeStats(seeds=(10000,), success_once=(False,), success_at_end=(False,), returns=(-1.0,), wall_time_s=0.1,
                         control={"control_mode": "pd_ee_delta_pos_held", "control_mode_supported": True}).summary(0)
    with pytest.raises(ValueError, match=r"the evaluated conditions ran different control modes: \[\('pd_ee_delta_pos_held', "
                                         r"True\), \('pd_joint_pos', False\)\]"):
        build_result(card, learner="probe", condition="optimal", profile=card.profile("quick"), seed=0, reward_mode="sparse",
                     env_steps=0, finished=True, curves={"optimal": [row], "none": [other]}, training=None,
                     evaluation_wall_time_s=0.1, training_wall_time_s=0.0, evaluation_num_envs=1)


def test_evaluator_rows_record_the_control_mode():
    """The harness's evaluation path end to end: the Evaluator reads its envs' record and every curve row holds it."""
    from fixture_bench.cards import load_card
    from fixture_bench.harness.evaluate import Evaluator

    card = load_card("peg_insertion")
    with Evaluator(card, "optimal", num_envs=1) as ev:
        assert ev.control_mode_record == {"control_mode": "pd_ee_delta_pos_held", "control_mode_supported": True}
        row = ev.run(lambda obs: torch.zeros(obs.shape[0], 3), 1).summary(0)
    assert (row["control_mode"], row["control_mode_supported"]) == ("pd_ee_delta_pos_held", True)
