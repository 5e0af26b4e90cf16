"""What a recording shows of the scene, read from SAPIEN's own objects so that every task is drawn the same way: each
body's collision shapes as one triangle mesh in the body's frame, its colour from its visual material, the contact
forces between bodies, and 3-D points projected into a camera's image with markers drawn on it (numpy only)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import sapien

_BOX_TRIANGLES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                           [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.uint32)
"""The 12 triangles of a box whose 8 corners are numbered by their sign bits (x: 4, y: 2, z: 1), faces outward."""
ROUND_SEGMENTS = 24
"""Segments around a cylinder's, capsule's or sphere's axis (a 1 cm peg's facets then deviate < 0.1 mm)."""
DEFAULT_RGBA = (150, 150, 150, 255)


def _round_mesh(radius: float, half_length: float, caps: bool) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder (``caps=False``: flat ends) or a capsule (hemispherical ends) about the local x axis, which is the
    axis of PhysX's cylinders and capsules; a sphere is a capsule of half length 0."""
    n = ROUND_SEGMENTS
    phi = 2 * math.pi * np.arange(n) / n
    rings = []  # (x, ring radius) from the -x end to the +x end
    if caps:
        lat = np.linspace(-math.pi / 2, math.pi / 2, n // 2 + 1)[1:-1]
        rings = [(x + (half_length if x > 0 else -half_length if x < 0 else 0), r)
                 for x, r in zip(radius * np.sin(lat), radius * np.cos(lat))]
        if half_length > 0:  # the equator splits into the cylinder's two ends
            rings = [r for r in rings if r[0] < 0] + [(-half_length, radius), (half_length, radius)] + [r for r in rings if r[0] > 0]
        tips = (-half_length - radius, half_length + radius)
    else:
        rings = [(-half_length, radius), (half_length, radius)]
        tips = (-half_length, half_length)
    verts = [[x, r * math.cos(p), r * math.sin(p)] for x, r in rings for p in phi]
    tris = []
    for k in range(len(rings) - 1):
        a, b = k * n, (k + 1) * n
        for i in range(n):
            j = (i + 1) % n
            tris += [[a + i, a + j, b + j], [a + i, b + j, b + i]]
    lo, hi = len(verts), len(verts) + 1
    verts += [[tips[0], 0.0, 0.0], [tips[1], 0.0, 0.0]]
    last = (len(rings) - 1) * n
    for i in range(n):
        j = (i + 1) % n
        tris += [[lo, j, i], [hi, last + i, last + j]]
    return np.asarray(verts, dtype=np.float64), np.asarray(tris, dtype=np.uint32)


def shape_mesh(shape) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """A SAPIEN collision shape as ``(vertices (v, 3), triangles (t, 3))`` in its body's frame (its local pose applied),
    or None for a plane (the ground: unbounded). Boxes, cylinders, capsules, spheres, convex and triangle meshes."""
    px = sapien.physx
    if isinstance(shape, px.PhysxCollisionShapePlane):
        return None
    if isinstance(shape, px.PhysxCollisionShapeBox):
        signs = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * 2.0 - 1.0
        verts, tris = signs * np.asarray(shape.get_half_size()), _BOX_TRIANGLES
    elif isinstance(shape, px.PhysxCollisionShapeCylinder):
        verts, tris = _round_mesh(shape.get_radius(), shape.get_half_length(), caps=False)
    elif isinstance(shape, px.PhysxCollisionShapeCapsule):
        verts, tris = _round_mesh(shape.get_radius(), shape.get_half_length(), caps=True)
    elif isinstance(shape, px.PhysxCollisionShapeSphere):
        verts, tris = _round_mesh(shape.get_radius(), 0.0, caps=True)
    elif isinstance(shape, (px.PhysxCollisionShapeConvexMesh, px.PhysxCollisionShapeTriangleMesh)):
        verts = np.asarray(shape.get_vertices(), dtype=np.float64) * np.asarray(shape.get_scale())
        tris = np.asarray(shape.get_triangles(), dtype=np.uint32)
    else:
        raise TypeError(f"no mesh for collision shape {type(shape).__name__}")
    m = shape.get_local_pose().to_transformation_matrix()
    return verts @ m[:3, :3].T + m[:3, 3], tris


@dataclass(frozen=True)
class BodyMesh:
    """A body's collision shapes as one flat-shaded mesh in the body's frame (every triangle its own three vertices,
    so that each face has its own normal)."""

    vertices: np.ndarray
    """(3t, 3) float32, metres."""
    normals: np.ndarray
    """(3t, 3) float32, the face normal at each of its vertices."""
    rgba: tuple[int, int, int, int]
    """The body's first visual material's base colour."""

    @property
    def triangles(self) -> np.ndarray:
        return np.arange(len(self.vertices), dtype=np.uint32).reshape(-1, 3)


def body_color(entity) -> tuple[int, int, int, int]:
    """The base colour of the first visual part of ``entity`` (a SAPIEN entity), as 0-255 RGBA; grey without one."""
    body = entity.find_component_by_type(sapien.render.RenderBodyComponent)
    for shape in (body.render_shapes if body is not None else ()):
        for part in shape.get_parts():
            color = part.material.base_color if part.material is not None else None
            if color is not None:
                return tuple(int(round(255 * min(max(c, 0.0), 1.0))) for c in color)  # type: ignore[return-value]
    return DEFAULT_RGBA


def body_mesh(component) -> Optional[BodyMesh]:
    """The collision shapes of a SAPIEN rigid body or articulation link component as one :class:`BodyMesh`, or None
    when it has none (a plane only, or a link without collision such as the TCP frame)."""
    parts = [m for m in (shape_mesh(s) for s in component.get_collision_shapes()) if m is not None]
    if not parts:
        return None
    corners = np.concatenate([v[t] for v, t in parts]).astype(np.float32)  # (t, 3, 3)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    return BodyMesh(corners.reshape(-1, 3), np.repeat(normal, 3, axis=0).astype(np.float32), body_color(component.entity))


def contact_forces_n(contacts, dt: float, bodies: dict[str, object], pairs: Sequence[tuple[str, str]]) -> dict[str, np.ndarray]:
    """From one list of PhysX contacts (``scene.px.get_contacts()``, the last physics substep's): the net contact
    force on each named body entity (key ``name``) and between each pair (key ``"a|b"``, the force on ``a``), newtons
    ``(3,)``, the impulses divided by the substep ``dt`` as ManiSkill's ``get_net_contact_forces`` computes them."""
    index = {id(e): name for name, e in bodies.items()}
    net = {name: np.zeros(3) for name in bodies}
    pair = {f"{a}|{b}": np.zeros(3) for a, b in pairs}
    for c in contacts:
        n0, n1 = index.get(id(c.bodies[0].entity)), index.get(id(c.bodies[1].entity))
        if n0 is None and n1 is None:
            continue
        impulse = np.sum([p.impulse for p in c.points], axis=0) if c.points else np.zeros(3)
        # the impulse acts on the first body, its opposite on the second
        if n0 is not None:
            net[n0] += impulse
        if n1 is not None:
            net[n1] -= impulse
        if f"{n0}|{n1}" in pair:
            pair[f"{n0}|{n1}"] += impulse
        if f"{n1}|{n0}" in pair:
            pair[f"{n1}|{n0}"] -= impulse
    return {k: v / dt for k, v in (net | pair).items()}


def project_points(points: np.ndarray, extrinsic_cv: np.ndarray, intrinsic_cv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(n, 3)`` into a camera's image: pixel coordinates ``(n, 2)`` (x right, y down, the centre of the
    top-left pixel at (0.5, 0.5)) and depth along the optical axis ``(n,)`` (<= 0: behind the camera), from OpenCV
    matrices (world -> camera ``(3, 4)``, camera matrix ``(3, 3)``) as ManiSkill's ``Camera.get_params()`` gives them."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cam = p @ np.asarray(extrinsic_cv)[:3, :3].T + np.asarray(extrinsic_cv)[:3, 3]
    z = cam[:, 2]
    uv = cam @ np.asarray(intrinsic_cv).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uv[:, :2] / z[:, None], z


MARKERS = ("cross", "ring")


def draw_marker(image: np.ndarray, xy: Sequence[float], value, kind: str, radius: int = 7, width: int = 2) -> bool:
    """Draw a ``cross`` (+) or a ``ring`` (o) of ``radius`` pixels centred on pixel coordinates ``xy`` (as
    :func:`project_points` gives them) into ``image`` in place, setting its pixels to ``value`` (an RGB triple for an
    (H, W, 3) image, a palette index for an (H, W) one); pixels off the image are skipped. Returns whether the
    centre lies on the image."""
    if kind not in MARKERS:
        raise ValueError(f"unknown marker {kind!r}; allowed: {', '.join(MARKERS)}")
    h, w = image.shape[:2]
    cx, cy = float(xy[0]) - 0.5, float(xy[1]) - 0.5  # pixel-centre coordinates -> column/row indices
    if not (math.isfinite(cx) and math.isfinite(cy)):
        return False
    reach = radius + width
    x0, x1 = max(int(math.floor(cx - reach)), 0), min(int(math.ceil(cx + reach)) + 1, w)
    y0, y1 = max(int(math.floor(cy - reach)), 0), min(int(math.ceil(cy + reach)) + 1, h)
    if x0 < x1 and y0 < y1:
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dx, dy = xx - cx, yy - cy
        if kind == "cross":
            mask = ((np.abs(dx) <= width / 2) & (np.abs(dy) <= radius)) | ((np.abs(dy) <= width / 2) & (np.abs(dx) <= radius))
        else:
            mask = np.abs(np.hypot(dx, dy) - radius) <= width / 2
        image[y0:y1, x0:x1][mask] = np.asarray(value, dtype=image.dtype)
    return 0 <= float(xy[0]) < w and 0 <= float(xy[1]) < h
