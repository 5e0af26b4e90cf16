"""FixtureWrench-v1's own mechanics: the bolt turns only under torque, at the configured rate; the jaw's convex
decomposition is computed once and read from the cache after; the turning-rate metric. (The shared task contract
runs over this task in tests/test_tasks.py.)"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.structs.pose import Pose

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.scene.meshes import CoacdParams, OpenJawGeometry, convex_decomposition
from fixture_bench.tasks.wrench import SUCCESS_ANGLE_DEG, turning_rate

WRENCH_ID = "FixtureWrench-v1"


@pytest.fixture(scope="module")
def wrench_env():
    env = gym.make(WRENCH_ID, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   max_episode_steps=200)
    yield env
    env.close()


def test_bolt_does_not_turn_without_torque(wrench_env):
    """100 idle control steps with the jaw engaged and the hand still (zero action: the arm's own sag is all that
    moves): the bolt turns less than 0.5 degrees."""
    env = wrench_env
    base = env.unwrapped
    env.reset(seed=3, options={"fixture": "none"})
    a0 = float(base.bolt_angle[0])
    zero = torch.zeros(env.action_space.shape)
    drift = 0.0
    for _ in range(100):
        env.step(zero)
        drift = max(drift, abs(math.degrees(float(base.bolt_angle[0]) - a0)))
    assert drift < 0.5, f"the bolt drifted {drift:.3f} degrees with no torque on it"


@pytest.mark.parametrize("torque_nm", [0.2, 1.0, 4.0])
def test_a_known_torque_turns_the_bolt_at_the_configured_rate(wrench_env, torque_nm):
    """A tightening torque T on the head alone (the wrench moved away) turns it at T / bolt_damping_nms, within 10%
    (measured: 0.95 of it), and the head stays upright on its stud."""
    env = wrench_env
    base = env.unwrapped
    env.reset(seed=4, options={"fixture": "none"})
    base.wrench.set_pose(Pose.create_from_pq(torch.tensor([[0.3, 0.3, 0.4]]), torch.tensor([[1.0, 0, 0, 0]])))
    head = base.head._bodies[0]
    a0 = float(base.bolt_angle[0])
    sim_steps = 30
    for _ in range(sim_steps):
        head.add_force_torque([0.0, 0.0, 0.0], [0.0, 0.0, -torque_nm])  # clockwise from above: tightening
        base.scene.px.step()
    rate = (float(base.bolt_angle[0]) - a0) / (sim_steps / base.sim_freq)
    up = quaternion_to_matrix(base.head.pose.q)[0, :, 2]
    assert float(up[2]) > math.cos(math.radians(0.1)), f"the head tilted by {math.degrees(math.acos(float(up[2]))):.2f} degrees"
    want = torque_nm / base.cfg.bolt_damping_nms
    assert rate == pytest.approx(want, rel=0.1), f"{torque_nm} N·m turned the bolt at {rate:.3f} rad/s, want {want:.3f}"
    # and it stops when the torque stops
    a1 = float(base.bolt_angle[0])
    for _ in range(sim_steps):
        base.scene.px.step()
    assert abs(math.degrees(float(base.bolt_angle[0]) - a1)) < 0.05


def test_jaw_decomposition_runs_coacd_once_then_reads_the_cache(tmp_path):
    geometry = OpenJawGeometry(slot_width_m=0.0132, slot_back_m=0.0077, slot_front_m=0.016, arm_width_m=0.006,
                               back_thickness_m=0.006, thickness_m=0.005)
    first = convex_decomposition(geometry, CoacdParams(threshold=0.05), tmp_path)
    assert not first.from_cache and len(first.part_files) >= 3
    assert all(f.is_file() and f.parent.is_relative_to(tmp_path) for f in first.part_files)
    mtimes = [f.stat().st_mtime_ns for f in first.part_files]
    second = convex_decomposition(geometry, CoacdParams(threshold=0.05), tmp_path)
    assert second.from_cache and second.part_files == first.part_files
    assert [f.stat().st_mtime_ns for f in second.part_files] == mtimes
    # another geometry is another cache entry
    wider = convex_decomposition(OpenJawGeometry(0.0142, 0.0082, 0.016, 0.006, 0.006, 0.005), CoacdParams(threshold=0.05), tmp_path)
    assert not wider.from_cache and wider.part_files[0].parent != first.part_files[0].parent


def test_turning_rate_definition():
    assert turning_rate([30.0, 45.0, 15.0, -10.0]) == pytest.approx((1 + 1 + 0.5 + 0) / 4)
    assert turning_rate([SUCCESS_ANGLE_DEG]) == 1.0
    with pytest.raises(ValueError, match="at least one"):
        turning_rate([])
    with pytest.raises(ValueError, match="non-finite"):
        turning_rate([1.0, float("nan")])
    with pytest.raises(ValueError, match="target_deg"):
        turning_rate([1.0], target_deg=0.0)
    assert np.isfinite(turning_rate(np.zeros(3)))


def test_bolt_head_stays_upright_under_the_turning_jaw(wrench_env):
    """The jaw's contact forces tilted the head by up to 125 degrees about its stud when only a zero cone limit
    held it (seeds 1001-1004, no support); the swing drive keeps it upright."""
    from fixture_bench.scripted import WRENCH_POLICIES, observation_extras

    env = wrench_env
    base = env.unwrapped
    for seed in (1001, 1002):
        env.reset(seed=seed, options={"fixture": "none"})
        policy = WRENCH_POLICIES["turn_about_grasp_level"](num_envs=1)
        worst = 0.0
        for _ in range(50):
            env.step(policy(observation_extras(base)))
            up = float(quaternion_to_matrix(base.head.pose.q)[0, 2, 2])
            worst = max(worst, math.degrees(math.acos(min(1.0, up))))
        assert worst < 0.5, f"seed {seed}: the head tilted {worst:.2f} degrees"


def test_wrench_tilt_reads_the_faces_tilt_from_level(wrench_env):
    """info's ``wrench_tilt_deg``: level at reset; a wrench set down pitched by 20 degrees about the handle's
    cross axis, or rolled by 35 about the handle, reads 20 or 35; a turn about the vertical tilts nothing."""
    env, u = wrench_env, wrench_env.unwrapped
    env.reset(seed=5, options={"fixture": "optimal"})
    assert float(u.evaluate()["wrench_tilt_deg"][0]) < 2.0, "the wrench starts level in the hand"
    p = u.wrench.pose.p
    for axis, deg in (((0.0, 1.0, 0.0), 20.0), ((1.0, 0.0, 0.0), 35.0), ((0.0, 0.0, 1.0), 50.0)):
        half = math.radians(deg) / 2
        q = torch.tensor([[math.cos(half), *(math.sin(half) * a for a in axis)]])
        u.wrench.set_pose(Pose.create_from_pq(p, q))
        want = 0.0 if axis[2] else deg
        assert float(u.evaluate()["wrench_tilt_deg"][0]) == pytest.approx(want, abs=1e-3), (axis, deg)
