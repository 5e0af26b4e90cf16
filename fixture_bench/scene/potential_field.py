"""A repulsive potential field shaped like a fixture: the soft constraint that replaces the hard one when the
physical fixture is removed (paper, Section IV-C).

How it acts, and why
--------------------
The field changes the end-effector's commanded translation at every control step, from the held object's
sample points and the fixture box's signed distance. Two models (``PotentialFieldConfig.model``):

- ``"displacement"``: where the nearest point is within ``influence_m`` of the box surface, the command is
  pushed along the box's outward normal at that point by ``gain_m * (1 - d / influence_m)`` (metres per
  control step, zero at the edge of the influence region, largest at contact). A spring-like field: it holds
  the object off the face where the push balances the command, so it cannot be leaned on.
- ``"barrier"``: the infinitely stiff limit of that potential, applied to the motion rather than the
  position: the translation the command achieves this step (``command_coverage`` of it) is swept from the
  object's current pose (``BARRIER_SUBSTEPS`` samples) and stopped where it would first reach the box's
  surface; the rest of the command keeps its part along the face (the object slides, as along a wall), and an
  object already inside is moved back out to the surface. The object can rest against the field's face and be
  guided by it, as by the physical fixture (peg insertion: the card's ``removed_field`` comment, docs/removal.md).

The held object is sample points, or spheres about them (``radii_m``: a thick object's axis, which a thin fixture
could otherwise pass between).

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
from typing import Literal, Optional

import torch

from fixture_bench.scene.fixtures import FixtureSpec


FIELD_MODELS = ("displacement", "barrier")
BARRIER_SUBSTEPS = 16
"""Samples of the commanded translation the barrier sweeps (at most 2 cm per axis: ~2 mm apart, finer than
any fixture's thickness, so a command cannot carry a point through a wall between two samples)."""


@dataclass(frozen=True)
class PotentialFieldConfig:
    """Parameters of the repulsive field."""

    model: Literal["displacement", "barrier"] = "displacement"
    """How the field acts on the command (module docstring): a push that falls off over ``influence_m``, or a
    barrier at the box's surface that stops the commanded motion there and lets it slide along the face."""
    gain_m: float = 0.02
    """``displacement``: largest displacement of the end-effector command per control step (at the surface),
    metres. ``barrier``: unused (its stiffness is unbounded)."""
    influence_m: float = 0.01
    """``displacement``: distance from the fixture's surface beyond which the field is zero, metres.
    ``barrier``: unused (it acts at the surface)."""
    command_coverage: float = 0.39
    """``barrier``: the fraction of a commanded end-effector translation the arm covers in one control step (it
    stops when the command stops). Measured for the peg task's pd_ee_delta_pos: 0.37-0.40 for commands of 2 to
    20 mm, none carried into the next step (tests/test_field_and_schedule.py checks it)."""

    def __post_init__(self):
        if self.model not in FIELD_MODELS:
            raise ValueError(f"PotentialFieldConfig.model must be one of {', '.join(FIELD_MODELS)}, got {self.model!r}")
        c = self.command_coverage
        if not (isinstance(c, (int, float)) and math.isfinite(c) and 0 < c <= 1):
            raise ValueError(f"PotentialFieldConfig.command_coverage must be in (0, 1], got {c!r}")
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
    gain_scale: Optional[torch.Tensor] = None,
    command_m: Optional[torch.Tensor] = None,
    radii_m: Optional[torch.Tensor] = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Displacement (metres) to add to each env's end-effector command, ``(n, 3)``, and its magnitude ``(n,)``.

    ``points_world`` ``(n, p, 3)``: sample points on the held object. ``field_pos`` / ``field_quat``: the
    field's box pose per env. ``active`` ``(n,)`` bool. ``gain_scale`` ``(n,)`` multiplies the field (fading:
    the barrier's change of the command is scaled by it). ``command_m`` ``(n, 3)``: the commanded translation
    of this control step, world frame, metres (the barrier needs it). ``radii_m`` ``(p,)``: each point is the
    centre of a sphere of that radius on the held object (a thick object's axis; default 0: surface points).
    """
    n = points_world.shape[0]
    if (cfg.model == "displacement" and cfg.gain_m == 0) or not bool(active.any()):
        z = torch.zeros(n, 3, device=points_world.device)
        return z, z[:, 0]
    sdf = lambda p: spec.signed_distance_world(p, field_pos, field_quat)  # noqa: E731
    radii = torch.zeros(points_world.shape[1], device=points_world.device) if radii_m is None else radii_m
    if cfg.model == "barrier":
        if command_m is None:
            raise ValueError("the barrier field needs the commanded translation (command_m)")
        disp = _barrier(cfg, sdf, points_world, radii, command_m)
    else:
        disp = _displacement(sdf, cfg, points_world, radii)
    if gain_scale is not None:
        disp = disp * gain_scale[:, None]
    disp = disp * active.to(disp.dtype)[:, None]
    return disp, torch.linalg.norm(disp, dim=-1)


def _nearest_and_normal(sdf, points: torch.Tensor, radii: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For each env, the signed distance of the nearest sphere's surface ``(n,)`` (spheres of ``radii`` ``(p,)`` about
    the points) and the box's outward normal at that sphere's centre ``(n, 3)``. The normal is the
    gradient of the signed distance by central differences on the analytic SDF: exact on faces, blended at edges
    and corners, and no special cases."""
    n = points.shape[0]
    d = sdf(points) - radii  # (n, p)
    nearest = d.argmin(dim=1)
    idx = torch.arange(n, device=points.device)
    p0 = points[idx, nearest]  # (n, 3)
    eps = 1e-4
    grads = []
    for axis in range(3):
        e = torch.zeros(3, device=p0.device)
        e[axis] = eps
        grads.append((sdf((p0 + e)[:, None]) - sdf((p0 - e)[:, None]))[:, 0] / (2 * eps))
    normal = torch.stack(grads, dim=-1)
    return d[idx, nearest], normal / torch.linalg.norm(normal, dim=-1, keepdim=True).clamp(min=1e-9)


def _displacement(sdf, cfg: PotentialFieldConfig, points: torch.Tensor, radii: torch.Tensor) -> torch.Tensor:
    dmin, normal = _nearest_and_normal(sdf, points, radii)
    strength = cfg.gain_m * (1.0 - dmin / cfg.influence_m).clamp(min=0.0, max=1.0)
    strength = torch.where(dmin < cfg.influence_m, strength, torch.zeros_like(strength))
    return normal * strength[:, None]


def _first_contact(sdf, points: torch.Tensor, radii: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sweep the spheres about ``points`` ``(n, p, 3)`` (outside the box or touching it) along ``command``
    ``(n, 3)``: the fraction ``t`` in [0, 1] of it at which the first reaches the box's surface (1: none does), and
    the outward normal where it does."""
    n, p, _ = points.shape
    k_all = BARRIER_SUBSTEPS + 1
    ts = torch.linspace(0.0, 1.0, k_all, device=points.device)
    swept = points[:, None] + ts[None, :, None, None] * command[:, None, None, :]  # (n, k, p, 3)
    d = (sdf(swept.reshape(n, -1, 3)).view(n, k_all, p) - radii).amin(dim=2)  # (n, k)
    # a sample past the surface (10 um of slack: a point resting on the face, sliding along it, stays free)
    hit = d[:, 1:] < -1e-5
    any_hit = hit.any(dim=1)
    k = 1 + hit.to(torch.int64).argmax(dim=1)  # the first sample past it (1 where none is: unused then)
    idx = torch.arange(n, device=points.device)
    d_out, d_in = d[idx, k - 1].clamp(min=0.0), d[idx, k]
    t = ts[k - 1] + (d_out / (d_out - d_in).clamp(min=1e-12)).clamp(0.0, 1.0) * (ts[1] - ts[0])
    t = torch.where(any_hit, t, torch.ones_like(t))
    _, normal = _nearest_and_normal(sdf, swept[idx, k], radii)
    return t, normal


def _barrier(cfg: PotentialFieldConfig, sdf, points: torch.Tensor, radii: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
    # The arm covers a fraction (cfg.command_coverage) of a commanded translation per control step and stops
    # when the command stops, so a command that ends at the face would leave a gap that only shrinks by that
    # fraction a step, and the object would never rest against the face as it does at a wall. The barrier
    # therefore sets the command for the motion it wants *achieved*: to the face, in one step.
    f = cfg.command_coverage
    # a point already inside (contacts turning the object in the grasp) goes back out to the face first
    d0, n0 = _nearest_and_normal(sdf, points, radii)
    out = n0 * (-d0).clamp(min=0.0)[:, None]
    start = points + out[:, None]
    t, normal = _first_contact(sdf, start, radii, command * f)  # where the achieved motion would meet the face
    into = (command * normal).sum(-1, keepdim=True).clamp(max=0.0) * normal
    along = command - into
    # the part into the face stops there; the part along it is kept (a slide); a second sweep stops the slide
    # where it would meet another face (an edge, a corner)
    reached = start + (t[:, None] * f * command)[:, None]
    t2, _ = _first_contact(sdf, reached, radii, (1.0 - t)[:, None] * f * along)
    new_command = out / f + t[:, None] * command + (1.0 - t)[:, None] * t2[:, None] * along
    return new_command - command
