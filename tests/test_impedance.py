"""The compliant Cartesian controller (fixture_bench/impedance.py) measured as a controller, on the bare Panda in
ManiSkill's empty scene at the tasks' rates (100 Hz physics, 20 Hz control): a known force or torque on the TCP
deflects it by F/K, a 2 cm step settles within the time its gains predict, the hand does not drift at rest, and
random actions leave it finite and bounded."""

from __future__ import annotations

import contextlib
import io
import math
from copy import deepcopy

import gymnasium as gym
import mani_skill.envs  # noqa: F401  (registers Empty-v1)
import numpy as np
import pytest
import torch
from mani_skill.agents.registration import register_agent
from mani_skill.utils.geometry.rotation_conversions import quaternion_invert, quaternion_multiply, quaternion_to_axis_angle

from fixture_bench.scene.agents import PANDA_REST_QPOS, PANDA_REST_TCP_OFFSET, PandaFixtureBench
from fixture_bench.scene.impedance import EEImpedanceControllerConfig

pytestmark = pytest.mark.timeout(120)

SIM_HZ, CONTROL_HZ = 100, 20
WORKSPACE_HALF_M = 0.10
"""Half-width of the target box of the random-action test's mode, around the rest TCP."""


@register_agent()
class PandaImpedanceTest(PandaFixtureBench):
    """The bench's Panda plus the operational-space form and a workspace-clamped pose mode, for these tests only."""

    uid = "panda_impedance_test"

    @property
    def _controller_configs(self):
        configs = super()._controller_configs
        base = configs["pd_ee_impedance_pose_held"]
        osc = deepcopy(base)
        osc["arm"].operational_space = True
        osc["arm"].translational_stiffness, osc["arm"].rotational_stiffness = (150.0,) * 3, (150.0,) * 3
        osc["arm"].translational_damping = osc["arm"].rotational_damping = (2 * math.sqrt(150.0),) * 3
        configs["osc_pose_test"] = osc
        boxed = deepcopy(base)
        boxed["arm"].target_low_m = tuple(c - WORKSPACE_HALF_M for c in PANDA_REST_TCP_OFFSET)
        boxed["arm"].target_high_m = tuple(c + WORKSPACE_HALF_M for c in PANDA_REST_TCP_OFFSET)
        configs["boxed_pose_test"] = boxed
        explicit = deepcopy(configs["pd_ee_impedance_pos_held"])
        explicit["arm"].explicit_damping = True
        configs["explicit_pos_test"] = explicit
        unbounded = deepcopy(base)
        unbounded["arm"].target_lead_limit_m = unbounded["arm"].target_lead_limit_rad = None
        configs["unbounded_pose_test"] = unbounded
        return configs


@contextlib.contextmanager
def scene(control_mode: str, sim_hz: int = SIM_HZ):
    env = gym.make("Empty-v1", robot_uids=PandaImpedanceTest.uid, control_mode=control_mode, obs_mode="state",
                   sim_backend="physx_cpu", render_backend="cpu", sim_config=dict(sim_freq=sim_hz, control_freq=CONTROL_HZ))
    try:
        u = env.unwrapped
        env.reset(seed=0)
        u.agent.robot.set_qpos(torch.tensor([[*PANDA_REST_QPOS, 0.0, 0.0]]))
        u.agent.robot.set_qvel(torch.zeros(1, 9))
        u.agent.controller.reset()  # the target and the posture from the rest pose
        yield env
    finally:
        env.close()


def arm(env):
    return env.unwrapped.agent.controller.controllers["arm"]


def rotation_error(q_now: torch.Tensor, q_ref: torch.Tensor) -> torch.Tensor:
    """Axis-angle (base frame, radians) that takes ``q_ref`` to ``q_now``."""
    d = quaternion_multiply(q_now, quaternion_invert(q_ref))
    return quaternion_to_axis_angle(torch.where(d[:, :1] < 0, -d, d))[0]


def run(env, steps: int, action=None, wrench=None) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Step ``steps`` control steps; ``wrench`` = (force N, torque N·m), world frame, is applied at the TCP before
    every physics step. Returns the TCP's base-frame pose after each control step."""
    u = env.unwrapped
    hand = u.agent.robot.links_map["panda_hand"]._objs[0]
    tcp = u.agent.tcp
    if wrench is not None:
        force, torque = (np.asarray(w, np.float32) for w in wrench)

        task_step = u._before_simulation_step  # the task's own (the fixture's motion) still runs

        def push():
            task_step()
            hand.add_force_at_point(force, tcp.pose.p[0].numpy())
            hand.add_force_torque(np.zeros(3, np.float32), torque)
        u._before_simulation_step = push
    a = np.zeros(u.action_space.shape[-1], np.float32) if action is None else action
    out = []
    try:
        for _ in range(steps):
            env.step(a(len(out)) if callable(a) else a)
            out.append(arm(env).tcp_pose_at_base())
    finally:
        vars(u).pop("_before_simulation_step", None)  # back to the class's method, nothing left on the env
    return out


FORCE_N = 3.0
TORQUE_NM = 0.3
AXES = {"x": 0, "y": 1, "z": 2}


PLANAR = "pd_ee_impedance_planar_pitch_gripper"
"""The shallow task's planar mode (dx, dz, dpitch, gripper): measured on the axes it commands (x, z, pitch about y)."""
FORCE_CASES = [("pd_ee_impedance_pose_held", a) for a in AXES] + [(PLANAR, "x"), (PLANAR, "z")]
TORQUE_CASES = [("pd_ee_impedance_pose_held", a) for a in AXES] + [(PLANAR, "y")]


def _mode_id(mode: str) -> str:
    return "planar" if mode == PLANAR else "pose"


@pytest.mark.parametrize("mode,axis", FORCE_CASES, ids=[f"{_mode_id(m)}-force-{a}" for m, a in FORCE_CASES])
def test_force_on_tcp_deflects_by_f_over_k(mode, axis):
    with scene(mode) as env:
        k = arm(env).config.translational_stiffness[AXES[axis]]
        p0, _ = arm(env).tcp_pose_at_base()
        force = np.zeros(3)
        force[AXES[axis]] = FORCE_N
        p, _ = run(env, 80, wrench=(force, np.zeros(3)))[-1]
        deflection = float((p - p0)[0, AXES[axis]])
        assert deflection == pytest.approx(FORCE_N / k, rel=0.15), (deflection, FORCE_N / k)


@pytest.mark.parametrize("mode,axis", TORQUE_CASES, ids=[f"{_mode_id(m)}-torque-{a}" for m, a in TORQUE_CASES])
def test_torque_on_tcp_deflects_by_m_over_k(mode, axis):
    with scene(mode) as env:
        k = arm(env).config.rotational_stiffness[AXES[axis]]
        _, q0 = arm(env).tcp_pose_at_base()
        torque = np.zeros(3)
        torque[AXES[axis]] = TORQUE_NM
        _, q = run(env, 80, wrench=(np.zeros(3), torque))[-1]
        deflection = float(rotation_error(q, q0)[AXES[axis]])
        assert deflection == pytest.approx(TORQUE_NM / k, rel=0.15), (deflection, TORQUE_NM / k)


def settling_time_s(xs: np.ndarray, final: float, band: float) -> float:
    """Time after the step (the step is commanded in control step 1) from which ``xs`` stays within ``band``
    of ``final``."""
    outside = np.nonzero(np.abs(xs - final) > band)[0]
    return (0 if len(outside) == 0 else outside[-1] + 1) / CONTROL_HZ


STEP_M = 0.02


@pytest.mark.parametrize("mode", ["pd_ee_impedance_pose_held", "osc_pose_test"], ids=["impedance", "operational-space"])
def test_two_cm_step_settles_in_the_time_its_gains_predict(mode):
    with scene(mode) as env:
        c = arm(env)
        p0, _ = c.tcp_pose_at_base()
        step = np.zeros(6, np.float32)
        step[0] = STEP_M / c.config.pos_limit_m
        track = run(env, 100, action=lambda i: step if i == 0 else np.zeros(6, np.float32))
        xs = np.array([float((p - p0)[0, 0]) for p, _ in track])
        k, d = c.config.translational_stiffness[0], c.config.translational_damping[0]
        if c.config.operational_space:
            # per unit task-space inertia: x'' = -K x - D x', critically damped at D = 2 sqrt(K)
            wn, zeta = math.sqrt(k), d / (2 * math.sqrt(k))
            expected = 5.83 / wn  # 2 % settling of a critically damped second-order system
            assert xs.max() < STEP_M * 1.02, "the critically damped form overshot"
        else:
            # the spring-damper on the hand's apparent mass along x (Lambda_xx at the start)
            m = float(c.operational_space_inertia()[0, 0, 0])
            wn, zeta = math.sqrt(k / m), d / (2 * math.sqrt(k * m))
            expected = 4.0 / (zeta * wn)  # 2 % settling envelope of an underdamped second-order system
        assert abs(xs[-1] - STEP_M) < 0.02 * STEP_M, xs[-1]
        assert settling_time_s(xs, STEP_M, 0.02 * STEP_M) <= expected, (settling_time_s(xs, STEP_M, 0.02 * STEP_M), expected)


@pytest.mark.parametrize("mode,sim_hz", [("pd_ee_impedance_pos_held", SIM_HZ), ("pd_ee_impedance_pose_held", SIM_HZ),
                                         (PLANAR, SIM_HZ), ("explicit_pos_test", 1000)],
                         ids=["pos", "pose", "planar", "explicit-damping-1kHz"])
def test_no_drift_at_rest(mode, sim_hz):
    with scene(mode, sim_hz) as env:
        p0, q0 = arm(env).tcp_pose_at_base()
        p, q = run(env, 200)[-1]
        assert float(torch.linalg.norm(p - p0)) < 1e-3
        assert float(torch.linalg.norm(rotation_error(q, q0))) < math.radians(0.1)


def test_random_actions_stay_finite_and_bounded():
    rng = np.random.default_rng(0)
    with scene("boxed_pose_test") as env:
        track = run(env, 200, action=lambda i: rng.uniform(-1, 1, 6).astype(np.float32))
        robot = env.unwrapped.agent.robot
        assert bool(torch.isfinite(robot.get_qpos()).all() and torch.isfinite(robot.get_qvel()).all())
        p = torch.cat([p for p, _ in track])
        low, high = (torch.tensor(arm(env).config.target_low_m), torch.tensor(arm(env).config.target_high_m))
        # the target never leaves its box; the hand lags it by at most one 2 cm action and its spring's overshoot
        assert bool((p > low - 0.05).all() and (p < high + 0.05).all()), (p.min(0).values, p.max(0).values)
        assert float(robot.get_qvel()[0, :7].abs().max()) < 2.0  # rad/s: Franka's joint speed limits are 2.2-2.6


def sticky_actions(dim: int, steps: int, hold: int, seed: int):
    """Random full-scale actions (each axis -1 or +1), each held for ``hold`` control steps: the robustness run's
    sticky kind at its most demanding, so the lead reaches the bound within a short rollout."""
    rng = np.random.default_rng(seed)
    return np.repeat(rng.choice([-1.0, 1.0], (steps // hold + 1, dim)).astype(np.float32), hold, axis=0)[:steps]


@pytest.mark.parametrize("mode", ["pd_ee_impedance_pos_held", "pd_ee_impedance_pose_held"], ids=["peg-mode", "wrench-mode"])
def test_the_target_never_leads_the_tcp_by_more_than_the_bound(mode):
    """Over a sticky-action rollout the new target stays within the bound of the TCP the action saw (per axis in
    metres; the axis-angle's norm in radians), and the bound is reached, so it is what limits the lead."""
    with scene(mode) as env:
        c = arm(env)
        bound_m, bound_rad = c.config.target_lead_limit_m, c.config.target_lead_limit_rad
        assert (bound_m, bound_rad) == pytest.approx((20.0 / 150.0, 0.75))  # SERL's 20 N and 7.5 N·m caps at K
        dim = env.unwrapped.action_space.shape[-1]
        _, q_reset = c.target_pose_at_base
        leads_m, leads_rad = [], []
        for a in sticky_actions(dim, 60, hold=15, seed=2):
            tcp_p, tcp_q = c.tcp_pose_at_base()  # the pose set_action sees: the step starts from it
            env.step(a)
            target_p, target_q = c.target_pose_at_base
            leads_m.append(float((target_p - tcp_p).abs().max()))
            leads_rad.append(float(torch.linalg.norm(rotation_error(target_q, tcp_q))))
        assert max(leads_m) <= bound_m + 1e-6 and max(leads_m) > 0.99 * bound_m, max(leads_m)
        if c.config.rotation_action:
            assert max(leads_rad) <= bound_rad + 1e-5 and max(leads_rad) > 0.99 * bound_rad, max(leads_rad)
        else:  # the position mode holds its orientation target where it was at reset, whatever the hand does
            assert torch.equal(target_q, q_reset)


def test_planar_mode_action_space_and_gripper_command():
    """4-D (dx, dz, dpitch, gripper); the gripper is the planar IK mode's command (> 0 opens fully, otherwise closed)."""
    with scene(PLANAR) as env:
        assert env.unwrapped.action_space.shape == (4,)
        robot = env.unwrapped.agent.robot
        run(env, 10, action=np.array([0.0, 0.0, 0.0, 1.0], np.float32))
        opened = robot.get_qpos()[0, -2:]
        run(env, 10, action=np.array([0.0, 0.0, 0.0, -1.0], np.float32))
        closed = robot.get_qpos()[0, -2:]
        assert bool((opened > 0.039).all()) and bool((closed < 0.001).all()), (opened, closed)


def test_planar_mode_moves_the_target_in_the_plane_and_holds_the_rest():
    """(dx, dz, dpitch) move the target's x, z and pitch about the base's y; its y stays at reset and its orientation
    is R_y(pitch) x the reset orientation (roll and yaw held), under a rollout that reaches the lead bound."""
    with scene(PLANAR) as env:
        c = arm(env)
        p_reset, q_reset = c.target_pose_at_base
        env.step(np.array([0.5, -0.5, 0.5, -1.0], np.float32))
        p, q = c.target_pose_at_base
        assert (p - p_reset)[0].tolist() == pytest.approx([0.01, 0.0, -0.01], abs=1e-6)
        assert rotation_error(q, q_reset).tolist() == pytest.approx([0.0, 0.05, 0.0], abs=1e-5)
        pitches = []
        for a in sticky_actions(3, 60, hold=15, seed=2):
            tcp_p, tcp_q = c.tcp_pose_at_base()
            env.step(np.append(a, -1.0).astype(np.float32))
            p, q = c.target_pose_at_base
            assert float(p[0, 1]) == pytest.approx(float(p_reset[0, 1]), abs=1e-7)
            assert float((p - tcp_p).abs().max()) <= c.config.target_lead_limit_m + 1e-6
            err = rotation_error(q, q_reset)
            assert abs(float(err[0])) < 1e-5 and abs(float(err[2])) < 1e-5, err  # only about y
            pitches.append(float(rotation_error(q, tcp_q)[1]))
        assert max(abs(v) for v in pitches) <= c.config.target_lead_limit_rad + 1e-4, max(pitches)


def test_without_a_bound_the_target_accumulates_as_before():
    """None keeps the unbounded target: the same rollout leads the TCP by more than the bound would allow."""
    with scene("unbounded_pose_test") as env:
        c = arm(env)
        assert (c.config.target_lead_limit_m, c.config.target_lead_limit_rad) == (None, None)
        leads_m, leads_rad = [], []
        for a in sticky_actions(6, 60, hold=15, seed=2):
            tcp_p, tcp_q = c.tcp_pose_at_base()
            env.step(a)
            target_p, target_q = c.target_pose_at_base
            leads_m.append(float((target_p - tcp_p).abs().max()))
            leads_rad.append(float(torch.linalg.norm(rotation_error(target_q, tcp_q))))
        assert max(leads_m) > 20.0 / 150.0 and max(leads_rad) > 0.75, (max(leads_m), max(leads_rad))


def test_cpu_jacobian_equals_batched_kinematics():
    import pytorch_kinematics as pk

    with scene("pd_ee_impedance_pos_held") as env:
        c = arm(env)
        robot = env.unwrapped.agent.robot
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            chain = pk.build_serial_chain_from_urdf(open(c.config.urdf_path, "rb").read(), end_link_name=c.config.ee_link)
        rng = np.random.default_rng(1)
        for _ in range(3):
            q = np.r_[np.array(PANDA_REST_QPOS) + rng.uniform(-0.4, 0.4, 7), 0.0, 0.0]
            robot.set_qpos(torch.tensor(q[None], dtype=torch.float32))
            p, _, J = c._kinematics()[:3]
            qt = torch.tensor(q[None, :7], dtype=torch.float32)
            assert torch.allclose(J, chain.jacobian(qt), atol=1e-5)
            assert torch.allclose(p, chain.forward_kinematics(qt).get_matrix()[:, :3, 3], atol=1e-5)


JOINTS = PandaFixtureBench.arm_joint_names
BAD_CONFIGS = [
    ("negative-stiffness", dict(translational_stiffness=(150.0, -1.0, 150.0)), "translational_stiffness"),
    ("two-damping-values", dict(rotational_damping=(1.0, 1.0)), "rotational_damping"),
    ("nan-pos-limit", dict(pos_limit_m=float("nan")), "pos_limit_m"),
    ("zero-sim-rate", dict(min_sim_freq_hz=0), "min_sim_freq_hz"),
    ("half-a-box", dict(target_low_m=(0.0, 0.0, 0.0)), "target_low_m"),
    ("box-inside-out", dict(target_low_m=(0.1, 0.0, 0.0), target_high_m=(0.0, 0.1, 0.1)), "low <= high"),
    ("torque-limit-length", dict(torque_limit_nm=(87.0, 87.0)), "torque_limit_nm"),
    ("stiffness-scalar", dict(translational_stiffness=150.0), "translational_stiffness"),
    ("bool-stiffness", dict(rotational_stiffness=(True, 10.0, 10.0)), "rotational_stiffness"),
    ("box-with-a-string", dict(target_low_m=(0.0, "0", 0.0), target_high_m=(1.0, 1.0, 1.0)), "target_low_m"),
    ("zero-lead-m", dict(target_lead_limit_m=0.0), "target_lead_limit_m must be a finite number > 0 or None"),
    ("negative-lead-m", dict(target_lead_limit_m=-0.1), "target_lead_limit_m"),
    ("inf-lead-m", dict(target_lead_limit_m=float("inf")), "target_lead_limit_m"),
    ("lead-m-per-axis-tuple", dict(target_lead_limit_m=(0.1, 0.1, 0.1)), "target_lead_limit_m"),
    ("bool-lead-m", dict(target_lead_limit_m=True), "target_lead_limit_m"),
    ("nan-lead-rad", dict(target_lead_limit_rad=float("nan")), "target_lead_limit_rad must be a finite number > 0 or None"),
    ("string-lead-rad", dict(target_lead_limit_rad="0.75"), "target_lead_limit_rad"),
    ("zero-lead-rad", dict(target_lead_limit_rad=0), "target_lead_limit_rad"),
    ("planar-and-pose-action", dict(planar_pitch=True, rotation_action=True), "two action spaces: give one"),
]


BAD_TYPES = [
    ("rotation-action-string", dict(rotation_action="yes"), "rotation_action"),
    ("operational-space-int", dict(operational_space=1), "operational_space"),
    ("planar-pitch-string", dict(planar_pitch="true"), "planar_pitch"),
]


@pytest.mark.parametrize("kwargs,message", [(k, m) for _, k, m in BAD_CONFIGS], ids=[i for i, _, _ in BAD_CONFIGS])
def test_bad_config_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EEImpedanceControllerConfig(JOINTS, ee_link="panda_hand_tcp", **kwargs)


@pytest.mark.parametrize("kwargs,message", [(k, m) for _, k, m in BAD_TYPES], ids=[i for i, _, _ in BAD_TYPES])
def test_bad_config_type_is_refused(kwargs, message):
    with pytest.raises(TypeError, match=message):
        EEImpedanceControllerConfig(JOINTS, ee_link="panda_hand_tcp", **kwargs)


@register_agent()
class PandaImpedanceBadLink(PandaFixtureBench):
    uid = "panda_impedance_bad_link"

    @property
    def _controller_configs(self):
        configs = super()._controller_configs
        configs["pd_ee_impedance_pos_held"]["arm"].ee_link = "panda_wrist"
        return configs


def test_unknown_ee_link_is_refused_with_the_links():
    with pytest.raises(ValueError, match="ee_link 'panda_wrist' is not a link of .*panda_hand_tcp"):
        gym.make("Empty-v1", robot_uids=PandaImpedanceBadLink.uid, control_mode="pd_ee_impedance_pos_held",
                 sim_backend="physx_cpu", render_backend="cpu", sim_config=dict(sim_freq=SIM_HZ, control_freq=CONTROL_HZ))


@pytest.mark.parametrize("mode,dim", [("pd_ee_impedance_pose_held", 6), (PLANAR, 4)], ids=["pose", "planar"])
def test_controller_state_round_trip_restores_the_target(mode, dim):
    with scene(mode) as env:
        c = arm(env)
        state = c.get_state()
        before = c.target_pose_at_base
        env.step(np.ones(dim, np.float32))
        assert not torch.allclose(c.target_pose_at_base[0], before[0])
        c.set_state(state)
        assert all(torch.equal(a, b) for a, b in zip(c.target_pose_at_base, before))


SLOW_PHYSICS = [
    ("implicit-60Hz", "pd_ee_impedance_pos_held", 60, "at least 100 Hz with implicit damping, got sim_freq 60 Hz"),
    ("explicit-500Hz", "explicit_pos_test", 500, "at least 1000 Hz with explicit damping .*, got sim_freq 500 Hz"),
]


@pytest.mark.parametrize("mode,sim_hz,message", [r[1:] for r in SLOW_PHYSICS], ids=[r[0] for r in SLOW_PHYSICS])
def test_too_slow_physics_is_refused_before_any_step(mode, sim_hz, message):
    with pytest.raises(ValueError, match=message):
        gym.make("Empty-v1", robot_uids=PandaImpedanceTest.uid, control_mode=mode,
                 sim_backend="physx_cpu", render_backend="cpu", sim_config=dict(sim_freq=sim_hz, control_freq=CONTROL_HZ))
