"""FixtureShallowInsertion-v1's own physics: a seated battery stays put, and the gripper command lets go of it.
(The shared task contract runs over this task from tests/test_tasks.py.)"""

from __future__ import annotations

import pytest
import torch
from mani_skill.utils.structs.pose import Pose

ENV_ID = "FixtureShallowInsertion-v1"
pytestmark = pytest.mark.timeout(120)

HOLD, OPEN = -1.0, 1.0


def _step(env, dx=0.0, dz=0.0, dpitch=0.0, grip=HOLD):
    return env.step(torch.tensor([[dx, dz, dpitch, grip]], dtype=torch.float32))


def test_battery_at_rest_in_the_slot_stays_put(make_env):
    env = make_env(ENV_ID, obs_mode="state_dict", fixture="optimal", uncertainty=dict(motor_noise=0.0))
    u = env.unwrapped
    c = u.cfg
    _, info = env.reset(seed=0)
    slot = info["slot_pos_true"]
    # lay the battery flat in the slot, centred, and take the open hand up and away from it
    u.battery.set_pose(Pose.create_from_pq(slot + torch.tensor([0.0, 0.0, c.battery_thickness_m / 2 + 1e-4]), torch.tensor([[1.0, 0, 0, 0]])))
    for _ in range(8):
        _step(env, dz=0.5, grip=OPEN)
    for _ in range(10):  # settle the 0.1 mm drop
        _step(env, grip=OPEN)
    p0 = u.battery.pose.p.clone()
    for _ in range(100):
        *_, info = _step(env, grip=OPEN)
    drift = float(torch.linalg.norm(u.battery.pose.p - p0))
    assert drift < 1e-3, f"a battery at rest in the slot drifted {drift * 1000:.2f} mm in 100 steps"
    assert float(info["battery_tilt_deg"][0]) < 0.5
    assert info["battery_released"].tolist() == [True] and info["success"].tolist() == [True]


def test_releasing_in_the_air_drops_the_battery_and_holding_keeps_it(make_env):
    env = make_env(ENV_ID, obs_mode="state_dict", fixture="none", uncertainty=dict(motor_noise=0.0))
    u = env.unwrapped
    for grip, dropped in ((HOLD, False), (OPEN, True)):
        env.reset(seed=1)
        for _ in range(5):  # lift it well clear of the phone
            _step(env, dz=0.5)
        z0 = float(u.battery.pose.p[0, 2])
        for _ in range(15):
            *_, info = _step(env, grip=grip)
        fall = z0 - float(u.battery.pose.p[0, 2])
        if dropped:
            assert fall > 0.03, f"the open gripper kept the battery: it fell {fall * 1000:.1f} mm"
            assert info["battery_released"].tolist() == [True]
        else:
            assert abs(fall) < 0.002, f"the closed gripper let the battery move {fall * 1000:.1f} mm"
            assert info["battery_released"].tolist() == [False]


@pytest.mark.parametrize("approach", ["along", "side"])
def test_a_face_pinch_puts_the_panda_hand_into_the_table(make_env, load_script, approach):
    """The reason the task keeps the side grasp (docs/tasks/shallow_insertion.md): pinched by its faces (Kim & Seo's
    grasp), the battery at any of the task's start tilts (20-40 degrees) and flatter would need the hand's body below
    the phone's top."""
    study = load_script("shallow_face_pinch_clearance")
    env = make_env(ENV_ID, obs_mode="state_dict")
    env.reset(seed=0)
    c = env.unwrapped.cfg
    hand = study.hand_points_in_tcp_frame(env)
    lowest = [study.face_pinch_lowest_point_m(c, hand, t, approach) for t in (0.0, 10.0, 20.0, 30.0, c.tilt_deg[1])]
    assert max(lowest) < c.phone_height_m, f"lowest hand points {lowest} m; the phone's top is at {c.phone_height_m} m"
    # the same computation clears the table once the battery stands steep enough (it is not always negative)
    assert study.face_pinch_lowest_point_m(c, hand, 60.0, "along") > c.phone_height_m
    with pytest.raises(ValueError, match="unknown approach 'above'"):
        study.face_pinch_lowest_point_m(c, hand, 20.0, "above")
