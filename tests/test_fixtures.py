"""Unit tests of the fixture primitives (fixture_bench.scene.fixtures): pure torch, no simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fixture_bench.scene.fixtures import (BoxGeometry, FixtureSpec, PlanarXYYaw, PoseSpace, StepwiseRetreat, TranslationXYZ, as_pose_batch, boxes_overlap_sat, check_frame, footprint_inside_rect, quat_to_yaw, rotate_z, yaw_to_quat)

pytestmark = pytest.mark.timeout(120)  # a hang fails instead of blocking (the slowest test takes ~15 s)

HALF = (0.005, 0.04, 0.0075)  # a wall: 1 cm thick, 8 cm long, 1.5 cm tall


def wall_spec(parameterization=None) -> FixtureSpec:
    p = parameterization or PlanarXYYaw()
    if isinstance(p, PlanarXYYaw):
        low, high, margin = (-0.08, -0.08, -math.pi / 2), (0.08, 0.08, math.pi / 2), (0.04, 0.04)
    else:
        low, high, margin = (-0.08, -0.08, 0.0), (0.08, 0.08, 0.1), (0.04, 0.04, 0.0)
    return FixtureSpec(BoxGeometry(HALF), p, low, high, margin, z_rest_m=HALF[2])


# --------------------------------------------------------------------------------------------- #
# Pose spaces and frames
# --------------------------------------------------------------------------------------------- #
def test_pose_space_box_names_and_description():
    space = wall_spec().pose_space("task")
    assert space.dim == 3 and space.names == ("x", "y", "theta") and space.units == ("m", "m", "rad")
    box = space.box()
    assert box.dtype == np.float32 and box.shape == (3,)
    np.testing.assert_allclose(box.low, [-0.08, -0.08, -math.pi / 2], rtol=1e-6)
    np.testing.assert_allclose(box.high, [0.08, 0.08, math.pi / 2], rtol=1e-6)
    text = space.describe()
    for token in ("x in [-0.08, 0.08] m", "y in [-0.08, 0.08] m", "theta in", "rad"):
        assert token in text, text


def test_table_frame_space_widens_translations_only():
    spec = wall_spec()
    task, table = spec.pose_space("task"), spec.pose_space("table")
    np.testing.assert_allclose(np.subtract(task.low, table.low), [0.04, 0.04, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.subtract(table.high, task.high), [0.04, 0.04, 0.0], atol=1e-12)
    spec3 = wall_spec(TranslationXYZ())
    np.testing.assert_allclose(np.subtract(spec3.pose_space("table").high, spec3.pose_space("task").high), [0.04, 0.04, 0.0], atol=1e-12)


@pytest.mark.parametrize("frame", ["world", "Task", "", "hole"])
def test_unknown_frame_is_rejected(frame):
    with pytest.raises(ValueError, match=r"unknown fixture frame .*allowed: task, table"):
        check_frame(frame)
    with pytest.raises(ValueError, match="unknown fixture frame"):
        wall_spec().pose_space(frame)


def test_frame_conversion_round_trip_moves_translations_by_the_offset():
    spec = wall_spec()
    g = torch.Generator().manual_seed(0)
    poses = torch.rand(16, 3, generator=g) * 0.1 - 0.05
    offset = torch.rand(16, 3, generator=g) * 0.08 - 0.04
    table = spec.convert_frame(poses, offset, "task", "table")
    torch.testing.assert_close(table[:, :2], poses[:, :2] + offset[:, :2])
    torch.testing.assert_close(table[:, 2], poses[:, 2])  # a yaw is the same in both frames
    back = spec.convert_frame(table, offset, "table", "task")
    torch.testing.assert_close(back, poses, atol=1e-7, rtol=0)
    assert spec.convert_frame(poses, offset, "task", "task") is poses
    # the input is not modified in place
    before = poses.clone()
    spec.convert_frame(poses, offset, "task", "table")
    assert torch.equal(before, poses)


def test_to_world_planar_and_translation():
    spec = wall_spec()
    poses = torch.tensor([[0.016, 0.0, 0.0], [-0.02, 0.03, math.pi / 4]])
    origin = torch.tensor([[0.01, -0.02, 0.06], [0.0, 0.0, 0.06]])
    pos, quat = spec.to_world(poses, origin)
    torch.testing.assert_close(pos, torch.tensor([[0.026, -0.02, 0.0675], [-0.02, 0.03, 0.0675]]))
    torch.testing.assert_close(quat[1], torch.tensor([math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)]))
    torch.testing.assert_close(torch.linalg.norm(quat, dim=-1), torch.ones(2))
    spec3 = wall_spec(TranslationXYZ())
    pos3, quat3 = spec3.to_world(torch.tensor([[0.01, 0.02, 0.03]]), torch.tensor([[1.0, 2.0, 3.0]]))
    torch.testing.assert_close(pos3, torch.tensor([[1.01, 2.02, 3.03]]))
    torch.testing.assert_close(quat3, torch.tensor([[1.0, 0.0, 0.0, 0.0]]))


def test_yaw_quaternion_round_trip_and_rotation():
    yaw = torch.linspace(-math.pi / 2, math.pi / 2, 13)
    torch.testing.assert_close(quat_to_yaw(yaw_to_quat(yaw)), yaw, atol=1e-6, rtol=0)
    v = torch.tensor([[[1.0, 0.0, 0.5]]]).expand(2, 1, 3)
    out = rotate_z(v, torch.tensor([math.pi / 2, -math.pi / 2]))
    torch.testing.assert_close(out, torch.tensor([[[0.0, 1.0, 0.5]], [[0.0, -1.0, 0.5]]]), atol=1e-6, rtol=0)


# --------------------------------------------------------------------------------------------- #
# Signed distance of the box
# --------------------------------------------------------------------------------------------- #
def test_box_signed_distance_values():
    geo = BoxGeometry(HALF)
    pts = torch.tensor(
        [
            [0.0, 0.0, 0.0],  # centre: minus the smallest half extent
            [0.005, 0.0, 0.0],  # on a face
            [0.015, 0.0, 0.0],  # 1 cm outside the thin face
            [0.0, 0.05, 0.0],  # 1 cm beyond the end
            [0.008, 0.044, 0.0],  # outside a vertical edge: sqrt(3^2 + 4^2) mm
            [0.003, 0.0, 0.0],  # inside, 2 mm from the near face
            [0.0, 0.0, 0.0175],  # 1 cm above the top
        ]
    )
    d = geo.signed_distance(pts)
    torch.testing.assert_close(d, torch.tensor([-0.005, 0.0, 0.01, 0.01, 0.005, -0.002, 0.01]), atol=1e-7, rtol=0)


def test_world_signed_distance_follows_pose_and_yaw():
    spec = wall_spec()
    pos = torch.tensor([[0.1, 0.2, 0.0675]])
    quat = yaw_to_quat(torch.tensor([math.pi / 2]))  # the wall's thin axis now points along world y
    pts = torch.tensor([[[0.1, 0.215, 0.0675], [0.13, 0.2, 0.0675], [0.1, 0.2, 0.0675]]])
    d = spec.signed_distance_world(pts, pos, quat)
    torch.testing.assert_close(d, torch.tensor([[0.01, -0.005, -0.005]]), atol=1e-6, rtol=0)
    # (0.13, 0.2): 3 cm along the wall's length (half 4 cm), at its centre line: 5 mm inside the thin faces


# --------------------------------------------------------------------------------------------- #
# Overlap and containment
# --------------------------------------------------------------------------------------------- #
def _sat(pa, ya, ha, pb, yb, hb):
    t = lambda v: torch.tensor(v, dtype=torch.float32)  # noqa: E731
    return boxes_overlap_sat(t([pa]), t([ya]), t(ha), t([pb]), t([yb]), t(hb))


def test_sat_overlap_separation_and_touching():
    h = (0.005, 0.04, 0.0075)
    assert bool(_sat((0, 0, 0), 0, h, (0.009, 0, 0), 0, h)[0])  # 1 mm overlap
    assert not bool(_sat((0, 0, 0), 0, h, (0.011, 0, 0), 0, h)[0])  # 1 mm gap
    assert not bool(_sat((0, 0, 0), 0, h, (0.010, 0, 0), 0, h)[0])  # touching faces are allowed
    assert not bool(_sat((0, 0, 0), 0, h, (0, 0, 0.016), 0, h)[0])  # stacked with a gap
    assert bool(_sat((0, 0, 0), 0, h, (0, 0, 0.014), 0, h)[0])  # stacked, 1 mm into each other


def test_sat_uses_the_rotated_axes():
    # Unit squares (half 0.5); B is turned 45 degrees, so its corners point along x and y (0.707 out).
    h = (0.5, 0.5, 0.5)
    r45 = math.sqrt(2) / 2
    # B beside A along x: only A's x axis separates them (gap iff x > 0.5 + 0.707)
    assert not bool(_sat((0, 0, 0), 0, h, (0.5 + r45 + 0.01, 0, 0), math.pi / 4, h)[0])
    assert bool(_sat((0, 0, 0), 0, h, (0.5 + r45 - 0.01, 0, 0), math.pi / 4, h)[0])
    # B along A's diagonal at centre distance d: A's axes see an overlap for d < 1.707, but B's face normal
    # (the diagonal) separates them for d > 0.707 + 0.5 = 1.207
    for d, overlap in ((1.4, False), (1.1, True)):
        p = (d * r45, d * r45, 0)
        assert bool(_sat((0, 0, 0), 0, h, p, math.pi / 4, h)[0]) is overlap, d
        assert bool(_sat(p, math.pi / 4, h, (0, 0, 0), 0, h)[0]) is overlap, d  # symmetric in A and B


def test_sat_is_batched():
    n = 5
    pa = torch.zeros(n, 3)
    pb = torch.tensor([[0.009, 0, 0], [0.011, 0, 0], [0, 0.079, 0], [0, 0.081, 0], [0, 0, 0]])
    out = boxes_overlap_sat(pa, torch.zeros(n), torch.tensor(HALF), pb, torch.zeros(n), torch.tensor(HALF))
    assert out.tolist() == [True, False, True, False, True]


def test_footprint_inside_rect():
    spec = wall_spec()
    n = 5
    pos = torch.tensor([[0.0, 0.0], [0.075, 0.0], [0.076, 0.0], [0.0, 0.04], [0.0, 0.0]])
    yaw = torch.tensor([0.0, 0.0, 0.0, 0.0, math.pi / 2])
    centre = torch.zeros(n, 2)
    half = torch.full((n, 2), 0.08)
    out = footprint_inside_rect(spec, pos, yaw, centre, half)
    # centred; thin face flush with the edge (touching is allowed); 1 mm over; the end flush; turned 90 deg
    assert out.tolist() == [True, True, False, True, True]
    # a rectangle 9 cm along x, 7.8 cm along y: the 8 cm wall fits only when turned to lie along x
    narrow = torch.tensor([[0.045, 0.039]]).expand(n, 2)
    out = footprint_inside_rect(spec, torch.zeros(n, 2), yaw, centre, narrow)
    assert out.tolist() == [False, False, False, False, True]


# --------------------------------------------------------------------------------------------- #
# as_pose_batch: the validation behind every placement entry point
# --------------------------------------------------------------------------------------------- #
SPACE = PoseSpace(("x", "y", "theta"), ("m", "m", "rad"), (-0.08, -0.08, -1.5), (0.08, 0.08, 1.5))


def test_as_pose_batch_expands_and_casts():
    out = as_pose_batch([0.01, -0.02, 0.3], 4, SPACE, "cpu")
    assert out.shape == (4, 3) and out.dtype == torch.float32
    torch.testing.assert_close(out, torch.tensor([[0.01, -0.02, 0.3]]).expand(4, 3))
    batch = np.array([[0.0, 0.0, 0.0], [0.08, 0.08, 1.5]])
    torch.testing.assert_close(as_pose_batch(batch, 2, SPACE, "cpu"), torch.as_tensor(batch, dtype=torch.float32))
    torch.testing.assert_close(as_pose_batch(torch.tensor(batch), 2, SPACE, "cpu"), torch.as_tensor(batch, dtype=torch.float32))


@pytest.mark.parametrize(
    "poses, n, pattern",
    [
        ([0.0, 0.0], 1, r"shape \(3,\) or \(1, 3\) for \(x, y, theta\), got shape \(2,\)"),
        ([[0.0, 0.0, 0.0]] * 2, 3, r"got shape \(2, 3\)"),
        (np.zeros((1, 1, 3)), 1, r"got shape \(1, 1, 3\)"),
        (5.0, 1, r"got shape \(\)"),
        ("abc", 1, r"must be numeric, got 'abc'"),
        ([0.0, float("nan"), 0.0], 1, r"NaN or inf: \[0\.0, nan, 0\.0\]"),
        ([[0.0, 0.0, 0.0], [float("inf"), 0.0, 0.0]], 2, r"NaN or inf: \[inf, 0\.0, 0\.0\]"),
        ([0.5, 0.0, 0.0], 1, r"x=0\.5 m is outside the pose space \[-0\.08, 0\.08\]"),
        ([[0.0, 0.0, 0.0], [0.0, 0.0, -2.0]], 2, r"theta=-2 rad is outside the pose space \[-1\.5, 1\.5\] \(env 1\)"),
    ],
    ids=["short", "wrong-count", "3d", "scalar", "string", "nan", "inf", "x-out", "theta-out-env1"],
)
def test_as_pose_batch_rejects_bad_poses(poses, n, pattern):
    with pytest.raises(ValueError, match=pattern):
        as_pose_batch(poses, n, SPACE, "cpu", what="fixture_pose")


def test_as_pose_batch_message_names_the_whole_space():
    with pytest.raises(ValueError) as e:
        as_pose_batch([0.0, 0.09, 0.0], 1, SPACE, "cpu")
    assert "y=0.09 m" in str(e.value) and SPACE.describe() in str(e.value)


def test_as_pose_batch_accepts_the_bounds():
    out = as_pose_batch([[-0.08, -0.08, -1.5], [0.08, 0.08, 1.5]], 2, SPACE, "cpu")
    assert out.shape == (2, 3)


# --------------------------------------------------------------------------------------------- #
# The removal schedule
# --------------------------------------------------------------------------------------------- #
def test_stepwise_retreat_displacement():
    s = StepwiseRetreat(step_m=0.01, interval_steps=2000, max_distance_m=0.05, speed_m_per_s=0.02)
    steps = torch.tensor([0, 1999, 2000, 3999, 4000, 9999, 10000, 50000])
    torch.testing.assert_close(s.displacement_m(steps), torch.tensor([0.0, 0.0, 0.01, 0.01, 0.02, 0.04, 0.05, 0.05]))
    assert s.displacement_m(steps).dtype == torch.float32
    # the paper's default: 1 cm every 2k steps
    d = StepwiseRetreat()
    assert (d.step_m, d.interval_steps) == (0.01, 2000)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(step_m=0.0), "step_m"),
        (dict(step_m=-0.01), "step_m"),
        (dict(max_distance_m=float("nan")), "max_distance_m"),
        (dict(speed_m_per_s=float("inf")), "speed_m_per_s"),
        (dict(interval_steps=0), "interval_steps"),
    ],
)
def test_stepwise_retreat_rejects_bad_parameters(kwargs, name):
    with pytest.raises(ValueError, match=f"StepwiseRetreat.{name}"):
        StepwiseRetreat(**kwargs)


def test_a_pose_on_the_advertised_float32_bound_is_inside():
    """The env's pose space is a float32 Box; float32(pi/2) is 4e-8 above pi/2 and must still be accepted,
    while anything clearly beyond the bound is refused."""
    space = PoseSpace(names=("x", "theta"), units=("m", "rad"), low=(-0.1, -math.pi / 2), high=(0.1, math.pi / 2))
    box = space.box()
    for corner in (box.low, box.high):
        t = as_pose_batch(corner, 1, space, "cpu")
        assert torch.equal(t, torch.as_tensor(corner)[None])
    with pytest.raises(ValueError, match="theta=1.5708"):
        as_pose_batch([0.0, math.pi / 2 + 1e-6], 1, space, "cpu")
