"""PhysX 5's compliant contacts as SAPIEN 3 reaches them (the fact studies/soft_contact_study.py and docs/tasks/ rest on):
a negative restitution is roughly a contact spring of that stiffness per contact point, and a pair of materials
averages its two restitutions. Checked at PhysX's default solver settings (10 position iterations, 1 cm contact
offset): the effective stiffness depends on them (at the tasks' 50 iterations a cube sinks ~20% further)."""

from __future__ import annotations

import pytest
import sapien

pytestmark = pytest.mark.timeout(120)
G = 9.81


@pytest.fixture
def default_solver():
    """PhysX's own defaults for the scenes this test builds (a ManiSkill env made earlier in the process changes the
    process-wide configs), restored afterwards."""
    body, shape = sapien.physx.get_body_config(), sapien.physx.get_shape_config()
    saved = (body.solver_position_iterations, body.solver_velocity_iterations, shape.contact_offset, shape.rest_offset)
    body.solver_position_iterations, body.solver_velocity_iterations = 10, 1
    shape.contact_offset, shape.rest_offset = 0.01, 0.0
    sapien.physx.set_body_config(body)
    sapien.physx.set_shape_config(shape)
    yield
    body.solver_position_iterations, body.solver_velocity_iterations, shape.contact_offset, shape.rest_offset = saved
    sapien.physx.set_body_config(body)
    sapien.physx.set_shape_config(shape)


def _settled_sink_m(ground_restitution: float, box_restitution: float) -> float:
    """How far a 1 kg, 10 cm cube resting on a kinematic slab sinks into it after 3 s, metres."""
    scene = sapien.Scene()
    scene.set_timestep(1 / 100)
    b = scene.create_actor_builder()
    b.add_box_collision(half_size=[0.5, 0.5, 0.05], material=sapien.physx.PhysxMaterial(0.5, 0.5, ground_restitution))
    b.build_kinematic("ground").set_pose(sapien.Pose([0, 0, -0.05]))
    b = scene.create_actor_builder()
    b.add_box_collision(half_size=[0.05, 0.05, 0.05], material=sapien.physx.PhysxMaterial(0.5, 0.5, box_restitution), density=1000.0)
    box = b.build("box")
    box.set_pose(sapien.Pose([0, 0, 0.05]))
    for _ in range(300):
        scene.step()
    return 0.05 - float(box.pose.p[2])


@pytest.mark.parametrize("ground, box, pair_stiffness", [(0.0, 0.0, None), (-1000.0, -1000.0, 1000.0), (-4000.0, -4000.0, 4000.0),
                                                          (-1000.0, 0.0, 500.0), (-1000.0, -4000.0, 2500.0)],
                         ids=["rigid", "both-1000", "both-4000", "soft-on-rigid", "mixed-1000-4000"])
def test_negative_restitution_is_a_contact_spring(default_solver, ground, box, pair_stiffness):
    sink = _settled_sink_m(ground, box)
    if pair_stiffness is None:
        assert abs(sink) < 1e-4, f"rigid contact sank {sink * 1000:.3f} mm"
    else:
        expected = G / (4 * pair_stiffness)  # the cube rests on its four corners' contact points
        assert abs(sink - expected) < 0.15 * expected, f"sank {sink * 1000:.2f} mm, four springs of {pair_stiffness} N/m give {expected * 1000:.2f}"


def test_soften_sets_every_shape_and_refuses_a_bad_stiffness(load_script):
    study = load_script("soft_contact_study")
    scene = sapien.Scene()
    b = scene.create_actor_builder()
    b.add_box_collision(half_size=[0.1, 0.1, 0.1], material=sapien.physx.PhysxMaterial(0.7, 0.6, 0.0))
    b.add_box_collision(sapien.Pose([0.3, 0, 0]), half_size=[0.1, 0.1, 0.1], material=sapien.physx.PhysxMaterial(0.7, 0.6, 0.0))
    entity = b.build("two_boxes")

    class _Actor:  # the shape of a ManiSkill Actor the function reads: its PhysX bodies
        _bodies = [entity.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)]

    study.soften(_Actor, 2000.0)
    mats = [s.get_physical_material() for s in _Actor._bodies[0].get_collision_shapes()]
    assert [(m.static_friction, m.dynamic_friction, m.restitution) for m in mats] == [(pytest.approx(0.7), pytest.approx(0.6), -2000.0)] * 2
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="stiffness_n_per_m must be a finite number > 0"):
            study.soften(_Actor, bad)
