"""FixtureShallowInsertion-v1 under its opt-in compliant mode ``pd_ee_impedance_planar_pitch_gripper`` (issue 32):
the task builds under it for both grasps, the target box is the IK mode's workspace box, a still hand holds still
(after the held battery's weight / K sag), and bad combinations are refused with clear errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import fixture_bench  # noqa: F401  (registers the tasks)

TASK, MODE = "FixtureShallowInsertion-v1", "pd_ee_impedance_planar_pitch_gripper"
FACE = {"grasp": "face_pinch", "jig_height_m": 0.08}
GRAVITY = 9.81

pytestmark = pytest.mark.timeout(180)


def _make(**kw):
    return gym.make(TASK, obs_mode="state_dict", sim_backend="physx_cpu", render_backend="cpu", **kw)


def test_the_default_stays_the_ik_mode():
    env = _make()
    try:
        assert env.unwrapped.control_mode == "pd_ee_planar_pitch_gripper"
        assert MODE in env.unwrapped.supported_control_modes
    finally:
        env.close()


@pytest.mark.parametrize("task_config", [{}, FACE], ids=["sides", "face-pinch"])
def test_the_task_builds_under_the_mode_and_a_still_hand_holds_still(task_config):
    """Zero arm action, gripper closed, motor noise off: the hand sags by the battery's weight / K (its weight is not
    compensated), then over 20 more steps moves < 1 mm; the battery stays grasped; the target box is the task's IK
    workspace box (base frame) and the null-space posture the reset posture."""
    env = _make(control_mode=MODE, task_config=task_config, uncertainty={"motor_noise": 0.0})
    try:
        u = env.unwrapped
        env.reset(seed=0)
        arm = u.agent.controller.controllers["arm"]
        assert env.action_space.shape == (4,) and arm.config.planar_pitch
        record = u.control_mode_record
        assert record["control_mode"] == MODE and record["controller"]["planar_pitch"] is True
        base = u.agent.robot.pose.p[0]
        low, high = (b[0] - base for b in u.tcp_workspace())
        assert arm.config.target_low_m == pytest.approx(low.tolist(), abs=1e-6)
        assert arm.config.target_high_m == pytest.approx(high.tolist(), abs=1e-6)
        assert torch.allclose(arm._posture, u.agent.robot.get_qpos()[:, :7], atol=1e-6)
        p0 = u.agent.tcp.pose.p.clone()
        still = np.array([0.0, 0.0, 0.0, -1.0], np.float32)
        for _ in range(20):
            env.step(still)
        p_settled = u.agent.tcp.pose.p.clone()
        sag = float(u.battery.mass[0]) * GRAVITY / arm.config.translational_stiffness[2]
        assert float(p0[0, 2] - p_settled[0, 2]) == pytest.approx(sag, abs=0.5e-3)
        for _ in range(20):
            env.step(still)
        drift = float(torch.linalg.norm(u.agent.tcp.pose.p - p_settled))
        assert drift < 1e-3, drift
        assert bool(u.agent.is_grasping(u.battery)[0])
    finally:
        env.close()


def test_the_gripper_command_opens_under_the_face_pinch():
    """The face pinch's open command (thickness + its gap), as under the IK mode."""
    env = _make(control_mode=MODE, task_config=FACE, uncertainty={"motor_noise": 0.0})
    try:
        u = env.unwrapped
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.array([0.0, 0.0, 0.0, 1.0], np.float32))
        gap = float(u.agent.robot.get_qpos()[0, -2:].sum())
        c = u.cfg
        assert gap == pytest.approx(c.battery_thickness_m + c.face_pinch_open_gap_m, abs=5e-4)
    finally:
        env.close()


BAD = [
    ("pos-mode-not-offered", dict(control_mode="pd_ee_impedance_pos_held"),
     "control_mode 'pd_ee_impedance_pos_held' is not one FixtureShallowInsertionEnv is defined for; allowed: "
     "pd_ee_planar_pitch_gripper, pd_ee_impedance_planar_pitch_gripper"),
    ("too-slow-physics", dict(control_mode=MODE, task_config={"sim_freq": 40}),
     "needs a physics rate of at least 100 Hz .* got sim_freq 40 Hz"),
]


@pytest.mark.parametrize("kwargs, message", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_combinations_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _make(**kwargs)


def test_tcp_relative_actions_refuse_the_planar_mode():
    from fixture_bench.scripted import TcpRelativeActions, scripted_policies

    env = _make(control_mode=MODE)
    try:
        with pytest.raises(ValueError, match=r"TcpRelativeActions rebases \(dx, dy, dz\) actions; "
                                             "'pd_ee_impedance_planar_pitch_gripper' takes"):
            TcpRelativeActions(scripted_policies()["stop_probe"](num_envs=1), env)
    finally:
        env.close()


PROBE_CASES = [
    ("mapped", dict(probe="face_stop_probe", searches=("face_wall_search", "face_press_flat_fast")),
     ("face_stop_probe_accum", ("face_wall_search_accum", "face_press_flat_fast_accum"), ())),
]


@pytest.mark.parametrize("kwargs, expected", [c[1:] for c in PROBE_CASES], ids=[c[0] for c in PROBE_CASES])
def test_probe_and_searches_name_the_ik_policies_and_run_their_accumulated_versions(kwargs, expected):
    from fixture_bench.benchmarks.funnel import EvidenceConfig, policy_set
    from fixture_bench.scripted import funnel_plan

    cfg = EvidenceConfig(env_id=TASK, seeds=1, control_mode=MODE, accumulated_target_policies=True, **kwargs)
    assert policy_set(cfg, funnel_plan(TASK), cfg.searches) == expected


BAD_PROBES = [
    ("no-accumulated-version", dict(probe="stop_probe"), "--probe 'stop_probe' has no version written for the accumulated "
                                                         "target in FixtureShallowInsertion-v1's funnel plan; with "
                                                         "--accumulated-target-policies give one of face_stop_probe, "),
    ("ik-mode", dict(probe="face_stop_probe", control_mode="pd_ee_planar_pitch_gripper"),
     "--accumulated-target-policies .* needs --control-mode one of"),
]


@pytest.mark.parametrize("kwargs, message", [b[1:] for b in BAD_PROBES], ids=[b[0] for b in BAD_PROBES])
def test_a_probe_without_an_accumulated_version_is_refused(kwargs, message):
    from fixture_bench.benchmarks.funnel import EvidenceConfig

    with pytest.raises(ValueError, match=message):
        EvidenceConfig(**{"env_id": TASK, "control_mode": MODE, "accumulated_target_policies": True} | kwargs)


def test_without_probe_the_sides_plan_has_no_accumulated_version():
    from fixture_bench.benchmarks.funnel import EvidenceConfig, policy_set
    from fixture_bench.scripted import funnel_plan

    with pytest.raises(ValueError, match="funnel plan has no accumulated-target version of its probe 'stop_probe'; with "
                                         "--accumulated-target-policies give --probe one of face_stop_probe, "):
        cfg = EvidenceConfig(env_id=TASK, seeds=1, control_mode=MODE, accumulated_target_policies=True)
        policy_set(cfg, funnel_plan(TASK), funnel_plan(TASK).searches)


def test_the_accumulated_face_policies_need_the_commanded_target():
    from fixture_bench.scripted import WithCommandedTarget, observation_extras, scripted_policies

    env = _make(task_config=FACE, max_episode_steps=80)  # the IK mode
    try:
        env.reset(seed=2000)
        with pytest.raises(ValueError, match="extras lack 'tcp_target_pos'"):
            scripted_policies()["face_stop_probe_accum"](num_envs=1)(observation_extras(env.unwrapped))
        with pytest.raises(ValueError, match="WithCommandedTarget needs an impedance control mode"):
            WithCommandedTarget(scripted_policies()["face_stop_probe_accum"](num_envs=1), env)
    finally:
        env.close()


def test_the_accumulated_probe_arrives_without_winding_up_and_the_stop_holds_the_edge():
    """Development seed 2000, the optimal stop: the go-to to the start arrives (the target put there, not integrated
    past it: it ends within 5 mm of where the edge needs it), and the slide stalls with the edge against the stop,
    short of the slot's end wall, at the slot's rim height or below."""
    from fixture_bench.scripted import WithCommandedTarget, observation_extras, scripted_policies

    env = _make(control_mode=MODE, task_config=FACE, max_episode_steps=80)
    try:
        u = env.unwrapped
        policy = WithCommandedTarget(scripted_policies()["face_stop_probe_accum"](num_envs=1), env)
        env.reset(seed=2000, options={"fixture": "optimal"})
        policy.reset()
        arm = u.agent.controller.controllers["arm"]
        seat_edge, go_to_lead = None, None
        for t in range(60):
            before = int(policy.policy.phase[0])
            env.step(policy(observation_extras(u)))
            after = int(policy.policy.phase[0])
            if before == 0 and after == 1:
                go_to_lead = float(torch.linalg.norm((arm.target_pose_at_base[0] - arm.tcp_pose_at_base()[0])[0, [0, 2]]))
            if before == 1 and after == 2:
                slot = u.reference_pos_true()[0]
                edge = u.battery_edge_pos[0]
                seat_edge = (float(edge[0] - slot[0] - u.slot_half_m[0]), float(edge[2] - slot[2]))
                break
        assert go_to_lead is not None and go_to_lead < 0.005, go_to_lead
        assert seat_edge is not None, "the slide never stalled"
        beyond_wall, above_floor = seat_edge
        assert beyond_wall <= 0.0005 and above_floor <= u.cfg.slot_depth_m + 0.003, seat_edge
    finally:
        env.close()
