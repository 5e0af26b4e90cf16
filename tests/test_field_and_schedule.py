"""The potential field (unit and in the simulator) and moving fixtures (``move_fixture``, ``StepwiseRetreat``):
the field pushes a peg away from where the fixture was, by a measured distance, and does nothing far from it;
a fixture moving into a peg pushes it and never passes through it."""

from __future__ import annotations

import math

import pytest
import torch

from fixture_bench.scene.agents import EE_DELTA_POS_LIMIT_M
from fixture_bench.scene.fixtures import BoxGeometry, FixtureSpec, PlanarXYYaw, StepwiseRetreat, yaw_to_quat
from fixture_bench.scene.potential_field import PotentialFieldConfig, field_displacement
from fixture_bench.tasks import TASK_IDS

pytestmark = pytest.mark.timeout(120)  # a hang fails instead of blocking (the slowest test takes ~15 s)

PEG_ID = "FixturePegInsertion-v2"
assert PEG_ID in TASK_IDS

HALF = (0.005, 0.04, 0.0075)
SPEC = FixtureSpec(BoxGeometry(HALF), PlanarXYYaw(), (-0.08, -0.08, -1.6), (0.08, 0.08, 1.6), (0.04, 0.04), z_rest_m=HALF[2])


# --------------------------------------------------------------------------------------------- #
# the field, unit tests (pure torch)
# --------------------------------------------------------------------------------------------- #
def _field(points, yaw=0.0, active=True, scale=None, cfg=PotentialFieldConfig(gain_m=0.02, influence_m=0.01)):
    pts = torch.as_tensor(points, dtype=torch.float32)[None]
    pos = torch.tensor([[0.0, 0.0, HALF[2]]])
    quat = yaw_to_quat(torch.tensor([yaw]))
    s = None if scale is None else torch.tensor([scale])
    disp, mag = field_displacement(SPEC, cfg, pts, pos, quat, torch.tensor([active]), s)
    return disp[0], float(mag[0])


def test_field_pushes_along_the_outward_normal_with_linear_falloff():
    z = HALF[2]
    disp, mag = _field([[-0.009, 0.0, z]])  # 4 mm from the thin face
    assert mag == pytest.approx(0.02 * (1 - 0.4), abs=1e-6)
    torch.testing.assert_close(disp, torch.tensor([-mag, 0.0, 0.0]), atol=1e-5, rtol=0)
    # the nearest of several points decides: 2 mm from the face, the other 3 cm away
    disp, mag = _field([[-0.007, 0.0, z], [-0.035, 0.0, z]])
    assert mag == pytest.approx(0.02 * 0.8, abs=1e-6)
    # above the top face the push is upward
    disp, mag = _field([[0.0, 0.0, 2 * z + 0.005]])
    assert mag == pytest.approx(0.01, abs=1e-6)
    torch.testing.assert_close(disp, torch.tensor([0.0, 0.0, 0.01]), atol=1e-5, rtol=0)


def test_field_is_zero_beyond_influence_and_when_off():
    z = HALF[2]
    for x in (-0.0151, -0.05):  # beyond 1 cm of the face
        disp, mag = _field([[x, 0.0, z]])
        assert mag == 0.0 and bool((disp == 0).all())
    disp, mag = _field([[-0.009, 0.0, z]], active=False)
    assert mag == 0.0 and bool((disp == 0).all())
    disp, mag = _field([[-0.009, 0.0, z]], scale=0.0)
    assert mag == 0.0 and bool((disp == 0).all())
    _, half = _field([[-0.009, 0.0, z]], scale=0.5)
    assert half == pytest.approx(0.5 * 0.02 * 0.6, abs=1e-6)
    disp, mag = _field([[-0.009, 0.0, z]], cfg=PotentialFieldConfig(gain_m=0.0, influence_m=0.01))
    assert mag == 0.0


def test_field_follows_the_yaw_and_saturates_inside():
    z = HALF[2]
    disp, mag = _field([[0.0, -0.009, z]], yaw=math.pi / 2)  # the thin face now looks along -y
    torch.testing.assert_close(disp, torch.tensor([0.0, -0.02 * 0.6, 0.0]), atol=1e-5, rtol=0)
    disp, mag = _field([[-0.003, 0.0, z]])  # inside the box, 2 mm from the face: full gain, outward
    assert mag == pytest.approx(0.02, abs=1e-6)
    assert float(disp[0]) == pytest.approx(-0.02, abs=1e-5)


@pytest.mark.parametrize("kwargs, name", [(dict(gain_m=-0.01), "gain_m"), (dict(influence_m=float("nan")), "influence_m"),
                                          (dict(gain_m=float("inf")), "gain_m")])
def test_field_config_validation(kwargs, name):
    with pytest.raises(ValueError, match=f"PotentialFieldConfig.{name} must be a finite number >= 0"):
        PotentialFieldConfig(**kwargs)
    with pytest.raises(ValueError, match="influence_m must be > 0 when gain_m > 0"):
        PotentialFieldConfig(gain_m=0.01, influence_m=0.0)


COVERAGE = PotentialFieldConfig().command_coverage


def _barrier(points, command, yaw=0.0, scale=None, radii=None):
    """The barrier's new command (metres) and the change's magnitude, for one env."""
    pts = torch.as_tensor(points, dtype=torch.float32)[None]
    c = torch.as_tensor(command, dtype=torch.float32)[None]
    s = None if scale is None else torch.tensor([scale])
    r = None if radii is None else torch.as_tensor(radii, dtype=torch.float32)
    disp, mag = field_displacement(SPEC, PotentialFieldConfig(model="barrier"), pts, torch.tensor([[0.0, 0.0, HALF[2]]]),
                                   yaw_to_quat(torch.tensor([yaw])), torch.tensor([True]), s, command_m=c, radii_m=r)
    return (c + disp)[0], float(mag[0])


def test_the_field_keeps_spheres_out_of_the_box_a_thick_object_cannot_straddle_it():
    z = HALF[2]
    # a 1 cm sphere's centre 14 mm from the thin face: its surface is 4 mm away, as the point's above
    new, _ = _barrier([[-0.019, 0.0, z]], [0.02, 0.0, 0.0], radii=[0.01])
    torch.testing.assert_close(new, torch.tensor([0.004 / COVERAGE, 0.0, 0.0]), atol=1e-5, rtol=0)
    # a peg-like pair: an axis point (1 cm sphere) and a rim point 1 cm from it, either side of the 1 cm box: as bare
    # points both are outside (neither inside the box), as the object it is deep in it and is moved out
    pts, radii = [[-0.0105, 0.0, z], [0.0055, 0.0, z]], [0.01, 0.0]
    d = SPEC.signed_distance_world(torch.tensor([pts]), torch.tensor([[0.0, 0.0, z]]), yaw_to_quat(torch.zeros(1)))
    assert bool((d > 0).all())
    new, mag = _barrier(pts, [0.0, 0.0, 0.0], radii=radii)
    assert mag > 0.004
    disp, _ = field_displacement(SPEC, PotentialFieldConfig(gain_m=0.02, influence_m=0.01), torch.tensor([pts]),
                                 torch.tensor([[0.0, 0.0, z]]), yaw_to_quat(torch.zeros(1)), torch.tensor([True]),
                                 radii_m=torch.tensor(radii))
    assert float(disp[0].norm()) == pytest.approx(0.02, abs=1e-6)  # the displacement model: inside, full gain


def test_barrier_commands_the_motion_to_the_face_and_keeps_the_slide():
    # The arm covers COVERAGE of a command per step: to end a step at the face g away, the command is g / COVERAGE.
    z = HALF[2]
    new, mag = _barrier([[-0.009, 0.0, z]], [0.02, 0.0, 0.0])  # 4 mm from the thin face, 2 cm into it
    torch.testing.assert_close(new, torch.tensor([0.004 / COVERAGE, 0.0, 0.0]), atol=1e-5, rtol=0)
    assert mag == pytest.approx(0.02 - 0.004 / COVERAGE, abs=1e-5)
    # a command whose achieved part stops short of the face is left alone (6 mm commanded: ~2.3 mm covered)
    new, mag = _barrier([[-0.009, 0.0, z]], [0.006, 0.0, 0.0])
    assert mag == 0.0
    # diagonal: the part into the face stops there, the part along it is kept
    new, _ = _barrier([[-0.009, 0.0, z]], [0.02, 0.01, 0.0])
    torch.testing.assert_close(new, torch.tensor([0.004 / COVERAGE, 0.01, 0.0]), atol=1e-5, rtol=0)
    # resting on the face: a push into it is cancelled, the slide kept, a pull away is free
    new, _ = _barrier([[-0.005, 0.0, z]], [0.01, 0.01, 0.0])
    torch.testing.assert_close(new, torch.tensor([0.0, 0.01, 0.0]), atol=1e-5, rtol=0)
    for c in ([-0.02, 0.0, 0.0], [-0.01, 0.005, 0.003]):
        new, mag = _barrier([[-0.005, 0.0, z]], c)
        torch.testing.assert_close(new, torch.tensor(c), atol=1e-6, rtol=0)
        assert mag == 0.0
    # from above, onto the top face; and a far point does not meet the box at all
    new, _ = _barrier([[0.0, 0.0, 2 * z + 0.005]], [0.0, 0.0, -0.02])
    torch.testing.assert_close(new, torch.tensor([0.0, 0.0, -0.005 / COVERAGE]), atol=1e-5, rtol=0)
    new, mag = _barrier([[-0.05, 0.0, z]], [0.02, 0.0, 0.0])
    assert mag == 0.0
    # the first of several points to reach the face decides
    new, _ = _barrier([[-0.012, 0.0, z], [-0.007, 0.0, z]], [0.02, 0.0, 0.0])
    torch.testing.assert_close(new, torch.tensor([0.002 / COVERAGE, 0.0, 0.0]), atol=1e-5, rtol=0)


def test_barrier_follows_the_yaw_pushes_out_of_the_box_and_fades():
    z = HALF[2]
    new, _ = _barrier([[0.0, -0.009, z]], [0.0, 0.02, 0.0], yaw=math.pi / 2)  # the thin face now looks along -y
    torch.testing.assert_close(new, torch.tensor([0.0, 0.004 / COVERAGE, 0.0]), atol=1e-5, rtol=0)
    new, mag = _barrier([[-0.003, 0.0, z]], [0.0, 0.0, 0.0])  # 2 mm inside: back out to the face in one step
    torch.testing.assert_close(new, torch.tensor([-0.002 / COVERAGE, 0.0, 0.0]), atol=1e-5, rtol=0)
    _, half = _barrier([[-0.009, 0.0, z]], [0.02, 0.0, 0.0], scale=0.5)
    assert half == pytest.approx(0.5 * (0.02 - 0.004 / COVERAGE), abs=1e-5)
    _, off = _barrier([[-0.009, 0.0, z]], [0.02, 0.0, 0.0], scale=0.0)
    assert off == 0.0
    with pytest.raises(ValueError, match="PotentialFieldConfig.model must be one of displacement, barrier, got 'spring'"):
        PotentialFieldConfig(model="spring")
    with pytest.raises(ValueError, match=r"PotentialFieldConfig.command_coverage must be in \(0, 1\], got 0"):
        PotentialFieldConfig(model="barrier", command_coverage=0)
    with pytest.raises(ValueError, match="needs the commanded translation"):
        field_displacement(SPEC, PotentialFieldConfig(model="barrier"), torch.zeros(1, 1, 3), torch.zeros(1, 3),
                           yaw_to_quat(torch.zeros(1)), torch.tensor([True]))


# --------------------------------------------------------------------------------------------- #
# peg helpers
# --------------------------------------------------------------------------------------------- #
def _quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``v`` (p, 3) by one wxyz quaternion ``q`` (4,)."""
    w, xyz = q[0], q[1:].expand_as(v)
    t = 2 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


def peg_surface_points(u) -> torch.Tensor:
    """Points on the peg's whole cylinder surface and end faces, world frame, ``(1, p, 3)``: denser than the
    field's own sample points, so a peg passing into the wall anywhere shows up."""
    c = u.cfg
    zs = torch.linspace(-c.peg_length_m / 2, c.peg_length_m / 2, 33)
    ang = torch.arange(24) * (2 * math.pi / 24)
    Z, A = torch.meshgrid(zs, ang, indexing="ij")
    side = torch.stack([c.peg_radius_m * torch.cos(A), c.peg_radius_m * torch.sin(A), Z], -1).reshape(-1, 3)
    rr = torch.linspace(0, c.peg_radius_m, 4)
    R, A2 = torch.meshgrid(rr, ang, indexing="ij")
    disc = torch.stack([R * torch.cos(A2), R * torch.sin(A2), torch.zeros_like(R)], -1).reshape(-1, 3)
    ends = torch.cat([disc + torch.tensor([0, 0, -c.peg_length_m / 2]), disc + torch.tensor([0, 0, c.peg_length_m / 2])])
    local = torch.cat([side, ends])
    p = u.peg.pose
    return (p.p[0] + _quat_rotate(p.q[0], local))[None]


def fixture_sdf(u, points) -> float:
    """Smallest signed distance (metres) of ``points`` to the physical fixture where it is now."""
    pose = u.fixture.pose
    return float(u.fixture_spec.signed_distance_world(points, pose.p, pose.q).min())


def held_sdf(u) -> float:
    """Smallest signed distance of the held object, as the field samples it (its points, less their spheres'
    radii), to the potential field's box."""
    pos, quat = u.fixture_spec.to_world(u._field_pose, u._ref_origin)
    d = u.fixture_spec.signed_distance_world(u.held_object_points(), pos, quat)
    radii = u.held_object_radii_m()
    return float((d if radii is None else d - radii).min())


def lower_to_hover(obs, hole, hover_m):
    """Action: hold the tip ``hover_m`` above the box top (at most 2 cm per step)."""
    a = torch.zeros(3)
    a[2] = ((hole[2] + hover_m) - obs["extra"]["peg_tip_pos"][0, 2]).clamp(-0.02, 0.02) / EE_DELTA_POS_LIMIT_M
    return a


# --------------------------------------------------------------------------------------------- #
# the field in the simulator
# --------------------------------------------------------------------------------------------- #
GAIN, INFLUENCE, SLIDE = 0.02, 0.01, 0.005
"""The field's defaults and the slide's commanded advance per step (metres). Against a command of SLIDE the
field balances where gain * (1 - d / influence) = SLIDE, at d* = influence * (1 - SLIDE / gain) = 7.5 mm."""
D_STAR = INFLUENCE * (1 - SLIDE / GAIN)


def test_peg_field_pushes_the_peg_away_from_the_fixture_pose(shared_env, make_env):
    kw = dict(obs_mode="state_dict", fixture="optimal", physical_fixture=False)
    plain = shared_env(PEG_ID, **kw)  # no wall, no field
    fielded = make_env(PEG_ID, potential_field=True, field_config=dict(gain_m=GAIN, influence_m=INFLUENCE), **kw)
    u_plain, u = plain.unwrapped, fielded.unwrapped
    seed = 1
    obs, info = plain.reset(seed=seed)
    hole = info["hole_pos_true"][0]
    wall_x = float(u_plain._reference_fixture_poses_task()["optimal"][0, 0])
    # Drive the field-free peg along the approach at 7 mm above the box top into the middle of where the
    # wall would be; record the actions and the path.
    actions, plain_tips = [], []
    for t in range(55):
        a = lower_to_hover(obs, hole, 0.007)
        if t >= 12:
            a[0] = (hole[0] + wall_x - obs["extra"]["peg_tip_pos"][0, 0]).clamp(0.0, SLIDE) / EE_DELTA_POS_LIMIT_M
        actions.append(a)
        obs, *_ = plain.step(a[None])
        plain_tips.append(obs["extra"]["peg_tip_pos"][0].clone())
    assert held_sdf(u_plain) < 0, "the field-free peg never entered the fixture's place"
    assert abs(float(plain_tips[-1][0] - hole[0]) - wall_x) < 0.003
    # The same seed and actions with the field on, and with the field faded to zero.
    for scale in (None, 0.0):
        obs, info = fielded.reset(seed=seed)
        if scale is not None:
            u.set_field_gain_scale(scale)
        assert u.field_active.tolist() == [True] and u.fixture_present.tolist() == [False]
        assert float(u.fixture.pose.p[0, 2]) < -1.0  # no physical wall
        tips, far_steps, first_active = [], 0, None
        for t, a in enumerate(actions):
            d_before = held_sdf(u)
            obs, _, _, _, info = fielded.step(a[None])
            tips.append(obs["extra"]["peg_tip_pos"][0].clone())
            if d_before > INFLUENCE:
                assert float(info["field_magnitude"][0]) == 0.0, f"step {t}: field acted {d_before:.4f} m away"
                if first_active is None:
                    far_steps += 1
            elif first_active is None:
                first_active = t
        if scale == 0.0:
            for t, (a_tip, b_tip) in enumerate(zip(tips, plain_tips)):
                torch.testing.assert_close(a_tip, b_tip, atol=1e-6, rtol=0, msg=f"faded field changed step {t}")
            continue
        # far from the fixture the field does nothing: the two pegs move identically until it is in reach
        assert far_steps >= 20 and first_active is not None
        for t in range(first_active):
            torch.testing.assert_close(tips[t], plain_tips[t], atol=1e-6, rtol=0)
        # near it, it holds the peg off: at most a slide command of SLIDE meets it, which balances at D_STAR;
        # 2.5 mm allow for the controller covering ~40% of a command per step
        d_end = held_sdf(u)
        assert d_end > D_STAR - 0.0025, f"the field let the peg within {d_end * 1000:.1f} mm of the fixture"
        assert float(info["field_magnitude"][0]) > 0
        # measured displacement along the approach against the field-free run: the field-free tip reached the
        # wall's centre; held D_STAR - 2.5 mm off the face, the tip is half a wall + a radius + 5 mm behind
        behind = float(plain_tips[-1][0] - tips[-1][0])
        need = u.cfg.wall_thickness_m / 2 + u.cfg.peg_radius_m + 0.005
        assert behind > need, f"the field moved the peg only {behind * 1000:.1f} mm (need > {need * 1000:.1f})"


def test_peg_arm_covers_the_barriers_command_coverage_per_step(shared_env):
    # The barrier's command_coverage is a property of the arm's controller: measure it. From rest, four steps of
    # the same command, then zero: each commanded step moves the hand COVERAGE of the command, a zero step none.
    env = shared_env(PEG_ID, obs_mode="state_dict", fixture="none")
    u = env.unwrapped
    for cmd_m in (0.002, 0.02):
        env.reset(seed=3)
        zero = torch.zeros(1, u.single_action_space.shape[0])
        for _ in range(5):
            env.step(zero)
        a = zero.clone()
        a[0, 0] = cmd_m / EE_DELTA_POS_LIMIT_M
        for k in range(5):
            x0 = float(u.agent.tcp.pose.p[0, 0])
            env.step(a if k < 4 else zero)
            frac = (float(u.agent.tcp.pose.p[0, 0]) - x0) / cmd_m
            want = COVERAGE if k < 4 else 0.0
            assert abs(frac - want) < 0.03, f"command {cmd_m * 1000:.0f} mm, step {k}: covered {frac:.3f} (want {want})"


def test_peg_barrier_field_stops_the_peg_at_the_face_and_lets_it_rest_there(shared_env, make_env):
    # The same drive into the wall's place as above, against the barrier model: the peg's sample points stop
    # at the field box's face (not short of it, as the displacement field holds them) and never go through.
    kw = dict(obs_mode="state_dict", fixture="optimal", physical_fixture=False)
    plain = shared_env(PEG_ID, **kw)
    fielded = make_env(PEG_ID, potential_field=True, field_config=dict(model="barrier"), **kw)
    u = fielded.unwrapped
    seed = 1
    obs, info = plain.reset(seed=seed)
    hole = info["hole_pos_true"][0]
    wall_x = float(plain.unwrapped._reference_fixture_poses_task()["optimal"][0, 0])
    obs_f, _ = fielded.reset(seed=seed)
    closest, touching_steps = math.inf, 0
    for t in range(55):
        a = lower_to_hover(obs_f, hole, 0.007)
        if t >= 12:  # the full 2 cm per step toward the middle of the wall's place: the hardest push
            a[0] = (hole[0] + wall_x - obs_f["extra"]["peg_tip_pos"][0, 0]).clamp(0.0, 0.02) / EE_DELTA_POS_LIMIT_M
        obs_f, _, _, _, info = fielded.step(a[None])
        d = held_sdf(u)
        closest = min(closest, d)
        # the controller follows a command only in part, and contact forces at the hole's rim tilt the peg in
        # the fingers: 1 mm inside is the bound, against the 1.75 cm the field-free peg goes in
        assert d > -1e-3, f"step {t}: the peg's points are {-d * 1000:.2f} mm inside the field's box"
        touching_steps += int(d < 1e-3)
    assert float(info["field_magnitude"][0]) > 0, "the field did not act on the last push"
    assert touching_steps >= 10, f"the peg rested against the field's face for {touching_steps} steps only"


def test_field_stays_where_the_fixture_was_placed(task_id, make_env):
    env = make_env(task_id, obs_mode="state", fixture="optimal", potential_field=True)
    u = env.unwrapped
    env.reset(seed=0)
    placed = u.fixture_pose.clone()
    assert torch.equal(u.field_pose, placed) and u.field_active.tolist() == [True]
    target = placed.clone()
    target[:, u.fixture_spec.parameterization.translation_dims[0]] += 0.01
    u.move_fixture(target, 0.05)
    for _ in range(8):  # 1 cm at 5 cm/s: 0.2 s = 4 control steps
        env.step(torch.zeros(1, u.single_action_space.shape[0]))
    torch.testing.assert_close(u.fixture_pose, target, atol=1e-6, rtol=0)
    assert torch.equal(u.field_pose, placed), "the field moved with the physical fixture"


def test_state_reports_the_scaffold(task_id, make_env):
    # fixture_pose / fixture_present in the state: the field's pose where it acts (it stays while the wall
    # moves), the physical fixture's where there is no field, absent where neither; a faded-out field is absent
    env = make_env(task_id, obs_mode="state_dict", fixture="optimal", potential_field=True)
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    placed = u.fixture_pose.clone()
    target = placed.clone()
    target[:, u.fixture_spec.parameterization.translation_dims[0]] += 0.01
    u.move_fixture(target, 0.05)
    zero = torch.zeros(1, u.single_action_space.shape[0])
    for _ in range(6):
        obs, *_ = env.step(zero)
    torch.testing.assert_close(u.fixture_pose, target, atol=1e-6, rtol=0)
    torch.testing.assert_close(obs["extra"]["fixture_pose"], placed)
    assert obs["extra"]["fixture_present"].tolist() == [[1.0]]
    u.set_field_gain_scale(0.0)
    obs, *_ = env.step(zero)
    torch.testing.assert_close(obs["extra"]["fixture_pose"], u.fixture_pose)  # the physical one again
    env_nf = make_env(task_id, obs_mode="state_dict", fixture="optimal")
    obs_nf, _ = env_nf.reset(seed=0)
    env_nf.unwrapped.move_fixture(target, 0.05)
    for _ in range(6):
        obs_nf, *_ = env_nf.step(zero)
    torch.testing.assert_close(obs_nf["extra"]["fixture_pose"], target, atol=1e-6, rtol=0)
    # the field alone (the removed_field condition): the state the policy had with the wall
    env_f = make_env(task_id, obs_mode="state_dict", fixture="optimal", physical_fixture=False, potential_field=True)
    obs_f, _ = env_f.reset(seed=0)
    assert not bool(env_f.unwrapped.fixture_present[0])
    torch.testing.assert_close(obs_f["extra"]["fixture_pose"], placed)
    assert obs_f["extra"]["fixture_present"].tolist() == [[1.0]]
    env_f.unwrapped.set_field_gain_scale(0.0)
    obs_f, *_ = env_f.step(zero)
    assert obs_f["extra"]["fixture_present"].tolist() == [[0.0]]
    assert obs_f["extra"]["fixture_pose"].abs().sum() == 0


# --------------------------------------------------------------------------------------------- #
# moving fixtures
# --------------------------------------------------------------------------------------------- #
def test_move_fixture_is_smooth_and_arrives(task_id, make_env):
    env = make_env(task_id, obs_mode="state_dict", fixture="optimal")
    u = env.unwrapped
    env.reset(seed=0)
    speed = 0.02
    per_step = speed / u.control_freq  # 1 mm per control step
    start = u.fixture_pose.clone()
    target = start.clone()
    tdim = u.fixture_spec.parameterization.translation_dims[0]
    target[:, tdim] += 0.01
    u.move_fixture(target, speed)
    prev = u.fixture.pose.p.clone()
    for t in range(14):
        obs, *_ = env.step(torch.zeros(1, u.single_action_space.shape[0]))
        now = u.fixture.pose.p.clone()
        moved = float(torch.linalg.norm(now - prev))
        assert moved <= per_step + 1e-6, f"step {t}: the fixture jumped {moved * 1000:.2f} mm (limit {per_step * 1000:.2f})"
        if t < 9:
            assert moved >= per_step - 1e-6, f"step {t}: the fixture moved only {moved * 1000:.2f} mm"
        prev = now
        torch.testing.assert_close(obs["extra"]["fixture_pose"], u.fixture_pose)  # the obs follows the motion
    torch.testing.assert_close(u.fixture_pose, target, atol=1e-6, rtol=0)


def _push_run(env, seed: int, steps: int, move_at: int | None):
    """Peg and a wall standing between it and the hole (custom pose x = -5 mm): hover the tip 5 mm above the
    box top, then let the wall come (``move_fixture`` at step ``move_at``, else the env's schedule). Checks
    every control step that no part of the peg is inside the wall or beyond its near face."""
    u = env.unwrapped
    obs, info = env.reset(seed=seed)
    hole = info["hole_pos_true"][0]
    half_t = u.cfg.wall_thickness_m / 2
    start_front = None
    for t in range(steps):
        if t == move_at:
            u.move_fixture([-0.065, 0.0, 0.0], 0.05)
        a = lower_to_hover(obs, hole, 0.005)
        obs, *_ = env.step(a[None])
        pts = peg_surface_points(u)
        d = fixture_sdf(u, pts)
        fx = u.fixture.pose.p[0]
        near_face = float(fx[0]) - half_t
        # the peg tilts in the fingers as it is pushed, its upper part leaning over the wall's top: only the
        # part at the wall's height must stay before the face
        low = pts[0, :, 2] <= fx[2] + u.fixture_spec.geometry.half_size_m[2]
        front = float(pts[0, low, 0].max()) if bool(low.any()) else -math.inf  # all above the wall: nothing to check
        # PhysX resolves contact with a small overlap (measured < 0.04 mm here); 0.5 mm is far below a
        # pass-through, which would put the 1 cm-radius peg's points centimetres inside or beyond the wall
        assert d > -5e-4, f"seed {seed} step {t}: the peg is {-d * 1000:.2f} mm inside the wall"
        assert front < near_face + 5e-4, f"seed {seed} step {t}: the peg reached {front:.4f} past the face {near_face:.4f}"
        if t == 11:  # hovering beside the wall's height, before the wall comes
            assert math.isfinite(front), f"seed {seed}: the peg is not down beside the wall after the descent"
            start_front = front
    final_face = float(u.fixture.pose.p[0, 0]) - half_t
    # the wall ended well past where the peg's front was: passing through would have shown above
    assert final_face < start_front - 0.015, "the wall never swept through where the peg was"
    assert front < start_front - 0.015, f"seed {seed}: the wall did not push the peg (front {start_front:.4f} -> {front:.4f})"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_peg_move_fixture_pushes_never_passes_through(seed, make_env):
    env = make_env(PEG_ID, obs_mode="state_dict", fixture="custom", fixture_pose=(-0.005, 0.0, 0.0))
    _push_run(env, seed, steps=45, move_at=12)


@pytest.mark.parametrize("seed", [0, 1])
def test_peg_schedule_pushes_never_passes_through(seed, make_env):
    # 1 cm every 13 control steps at 5 cm/s (a move takes 4 steps), 6 cm in all: the first move starts once
    # the peg hovers (after 12 steps), the last ends at step 82
    schedule = StepwiseRetreat(step_m=0.01, interval_steps=13, max_distance_m=0.06, speed_m_per_s=0.05)
    env = make_env(PEG_ID, obs_mode="state_dict", fixture="custom", fixture_pose=(-0.005, 0.0, 0.0), fixture_schedule=schedule)
    u = env.unwrapped
    torch.testing.assert_close(u._fx_retreat_dir, torch.tensor([[-1.0, 0.0, 0.0]]))  # away from the hole = at the peg
    _push_run(env, seed, steps=84, move_at=None)
    assert u.schedule_steps.tolist() == [84]
    torch.testing.assert_close(u.fixture_pose, torch.tensor([[-0.065, 0.0, 0.0]]), atol=1e-6, rtol=0)


def test_schedule_spans_episodes_and_moves_smoothly(task_id, make_env):
    schedule = StepwiseRetreat(step_m=0.01, interval_steps=5, max_distance_m=0.03, speed_m_per_s=0.05)
    env = make_env(task_id, obs_mode="state", fixture="optimal", fixture_schedule=schedule)
    u = env.unwrapped
    env.reset(seed=0)
    base = u.fixture_pose.clone()
    horizontal = list(u.fixture_spec.parameterization.translation_dims)[:2]  # x, y; a z (the wrench's) stays
    direction = base[0, horizontal] / torch.linalg.norm(base[0, horizontal])  # horizontally away from the task origin

    def expected(dist):
        p = base.clone()
        p[0, horizontal] += direction * dist
        return p

    per_step = schedule.speed_m_per_s / u.control_freq
    prev = u.fixture.pose.p.clone()
    for t in range(20):
        env.step(torch.zeros(1, u.single_action_space.shape[0]))
        now = u.fixture.pose.p.clone()
        assert float(torch.linalg.norm(now - prev)) <= per_step + 1e-6, f"step {t}: the schedule teleported the fixture"
        prev = now
    assert u.schedule_steps.tolist() == [20]
    # 15 // 5 = 3 cm (the cap) from step 15, travelled in 4 steps of 2.5 mm
    torch.testing.assert_close(u.fixture_pose, expected(0.03), atol=1e-6, rtol=0)
    env.reset(seed=1)  # the schedule's distance carries into the next episode
    torch.testing.assert_close(u.fixture_pose, expected(0.03), atol=1e-6, rtol=0)
    u.set_schedule_steps(7)  # a resumed run: 7 // 5 = 1 cm
    env.reset(seed=1)
    torch.testing.assert_close(u.fixture_pose, expected(0.01), atol=1e-6, rtol=0)
    assert u.schedule_steps.tolist() == [7]


def test_schedule_that_removes_the_fixture_at_its_end(make_env):
    # the removal curriculum's schedule: once the last retreat is reached, the next reset takes the fixture away
    # (what the removed conditions evaluate), the field stays at the original pose
    schedule = StepwiseRetreat(step_m=0.01, interval_steps=5, max_distance_m=0.02, speed_m_per_s=0.05, remove_at_end=True)
    env = make_env(PEG_ID, obs_mode="state_dict", fixture="optimal", potential_field=True, fixture_schedule=schedule)
    u = env.unwrapped
    env.reset(seed=0)
    for _ in range(12):
        _, _, _, _, info = env.step(torch.zeros(1, u.single_action_space.shape[0]))
    assert bool(info["fixture_present"][0])  # at 2 cm, still there until the episode ends
    obs, info = env.reset(seed=1)
    assert not bool(u.fixture_present[0]) and not bool(info["fixture_present"][0])
    assert bool(info["field_active"][0])
    # the state reports the scaffold the policy is given: the field, at the wall's original pose
    assert float(obs["extra"]["fixture_present"][0, 0]) == 1.0
    torch.testing.assert_close(obs["extra"]["fixture_pose"], u.field_pose)
    u.set_schedule_steps(3)  # a resumed run from before the end: the fixture is back at its first distance
    env.reset(seed=1)
    assert bool(u.fixture_present[0])
