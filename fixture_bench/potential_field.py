"""A repulsive potential field shaped like a fixture: the soft constraint that replaces the hard one when the
physical fixture is removed (paper, Section IV-C).

How it acts, and why
--------------------
The field is a displacement added to the end-effector's commanded position at every control step: for each
env, the held object's sample points are tested against the fixture box by signed distance; where the
nearest point is within ``influence_m`` of the box surface, the command is pushed along the box's outward
normal at that point by ``gain_m * (1 - d / influence_m)`` (metres per control step, zero at the edge of
the influence region, largest at contact).

We push the *command*, not the held body, because (1) the grasp is the weakest link: an external force on
the peg is resisted by the fingers and pivots the peg in the grasp, which the physical fixture never does,
while a displaced command moves hand and peg together, as the paper's operational-space controller does;
(2) it is one batched tensor operation that works the same on the CPU and GPU backends (no per-body force
API); (3) like a wall, it bounds how far the policy can drive the object into the region, but cannot pull.

Everything is batched over envs: ``(n, p, 3)`` points -> ``(n, 3)`` displacement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from fixture_bench.fixtures import FixtureSpec


@dataclass(frozen=True)
class PotentialFieldConfig:
    """Parameters of the repulsive field."""

    gain_m: float = 0.02
    """Largest displacement of the end-effector command per control step (at the surface), metres."""
    influence_m: float = 0.01
    """Distance from the fixture's surface beyond which the field is zero, metres."""

    def __post_init__(self):
        for k in ("gain_m", "influence_m"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"PotentialFieldConfig.{k} must be a finite number >= 0, got {v!r}")
        if self.influence_m == 0 and self.gain_m > 0:
            raise ValueError("PotentialFieldConfig.influence_m must be > 0 when gain_m > 0")


@dataclass(frozen=True)
class FieldFade:
    """The removal curriculum's ``removal+pf-fade``: the field's gain (1 = full) stays 1 for the first
    ``start_steps`` control steps of the fixture schedule (the env's ``schedule_steps``), then falls linearly to 0
    over ``duration_steps`` and stays 0."""

    start_steps: int
    """Schedule steps at full gain (e.g. until the physical fixture is out of reach)."""
    duration_steps: int
    """Schedule steps over which the gain falls from 1 to 0."""

    def __post_init__(self):
        for k in ("start_steps", "duration_steps"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if k == "start_steps" else 1):
                raise ValueError(f"FieldFade.{k} must be an int >= {0 if k == 'start_steps' else 1}, got {v!r}")

    def gain(self, schedule_steps: torch.Tensor) -> torch.Tensor:
        """``(n,)`` schedule steps -> ``(n,)`` gain in [0, 1]."""
        return (1.0 - (schedule_steps.to(torch.float32) - self.start_steps) / self.duration_steps).clamp(0.0, 1.0)


def field_displacement(
    spec: FixtureSpec,
    cfg: PotentialFieldConfig,
    points_world: torch.Tensor,
    field_pos: torch.Tensor,
    field_quat: torch.Tensor,
    active: torch.Tensor,
    gain_scale: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Displacement (metres) to add to each env's end-effector command, ``(n, 3)``, and its magnitude ``(n,)``.

    ``points_world`` ``(n, p, 3)``: sample points on the held object. ``field_pos`` / ``field_quat``: the
    field's box pose per env. ``active`` ``(n,)`` bool. ``gain_scale`` ``(n,)`` multiplies the gain (fading).
    """
    n = points_world.shape[0]
    if cfg.gain_m == 0 or not bool(active.any()):
        z = torch.zeros(n, 3, device=points_world.device)
        return z, z[:, 0]
    # Gradient of the signed distance by central differences on the analytic SDF: exact normals on faces,
    # blended at edges and corners, and no special cases. Four evaluations of a few points: cheap.
    sdf = lambda p: spec.signed_distance_world(p, field_pos, field_quat)  # noqa: E731
    d = sdf(points_world)  # (n, p)
    nearest = d.argmin(dim=1)
    idx = torch.arange(n, device=points_world.device)
    p0 = points_world[idx, nearest]  # (n, 3)
    dmin = d[idx, nearest]
    eps = 1e-4
    grads = []
    for axis in range(3):
        e = torch.zeros(3, device=p0.device)
        e[axis] = eps
        grads.append((sdf((p0 + e)[:, None]) - sdf((p0 - e)[:, None]))[:, 0] / (2 * eps))
    normal = torch.stack(grads, dim=-1)
    normal = normal / torch.linalg.norm(normal, dim=-1, keepdim=True).clamp(min=1e-9)
    strength = cfg.gain_m * (1.0 - dmin / cfg.influence_m).clamp(min=0.0, max=1.0)
    strength = torch.where(dmin < cfg.influence_m, strength, torch.zeros_like(strength))
    if gain_scale is not None:
        strength = strength * gain_scale
    strength = strength * active.to(strength.dtype)
    return normal * strength[:, None], strength
