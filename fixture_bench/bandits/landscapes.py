"""Fixture-like reward landscapes in 3-D for the bandit benchmark: a fixture pose -> the probability that the
inner loop succeeds (the benchmark draws Bernoulli rewards from it).

Each is modelled on one of the paper's tasks and shares what makes fixture placement hard: a *good band*
only a few millimetres wide right next to a region where the fixture *blocks* the task (reward 0: it
covers the hole, sits on the slot, collides with the bolt), a gradual decay on the far side to the
no-fixture success rate, and large flat regions where the fixture does nothing. Where the target is
(the hole, the bolt and the handle's direction, the slot) changes from instance to instance, drawn from the
instance seed, as the scene changes between contexts. The numbers (band widths, decay lengths, success
rates) were set from the geometry of the tasks before any algorithm was run on them, and were not changed
afterwards.

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Landscape:
    """A family of reward landscapes over a pose box; ``instance(seed)`` picks one member."""

    name: str
    description: str
    """Why it is fixture-like (goes into the leaderboard)."""
    dims: tuple[str, ...]
    units: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    best: float
    """The largest success probability of every instance (reached in its good band)."""
    params: dict = field(default_factory=dict)
    """The model's constants (documented in each builder)."""

    def instance(self, seed: int) -> dict:
        """The target's position for one instance (a context)."""
        return _INSTANCES[self.name](self, np.random.default_rng([seed, 7919]))

    def mean(self, poses: np.ndarray, inst: dict) -> np.ndarray:
        """Success probability of poses ``(n, 3)`` (box units) in instance ``inst`` -> ``(n,)`` in [0, 1]."""
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        if poses.shape[1] != len(self.dims):
            raise ValueError(f"{self.name}: poses must have shape (n, {len(self.dims)}), got {poses.shape}")
        return _MEANS[self.name](self, poses, inst)

    def describe_box(self) -> str:
        return ", ".join(f"{n} in [{lo:g}, {hi:g}] {u}" for n, u, lo, hi in zip(self.dims, self.units, self.low, self.high))


def _wrap_half_turn_deg(a: np.ndarray) -> np.ndarray:
    """An angle in degrees folded to [-90, 90): a block is the same after half a turn."""
    return (a + 90.0) % 180.0 - 90.0


# --------------------------------------------------------------------------------------------- #
# Peg insertion: a wall behind the hole
# --------------------------------------------------------------------------------------------- #
PEG_WALL = Landscape(
    name="peg_wall",
    description=(
        "Peg insertion with a wall (x, y, yaw) that stops the sliding peg over the hole. The wall funnels only "
        "when its face is 0-3 mm beyond the hole's far edge: 1 mm closer it covers the hole (success 0), and on "
        "the approach side of the hole it stops the peg before the hole (0). Beyond the band the funnel fades "
        "over ~4 mm to the no-fixture rate (0.1); a yawed wall deflects the peg (0.9 falls to 0.5 at 30 deg); a "
        "wall shifted sideways so that the hole is off its face does nothing."),
    dims=("x", "y", "yaw"), units=("mm", "mm", "deg"), low=(-40.0, -40.0, -30.0), high=(40.0, 40.0, 30.0), best=0.9,
    params=dict(hole_radius_mm=5.0, wall_thickness_mm=10.0, wall_half_length_mm=30.0, band_mm=3.0, decay_mm=4.0,
                p_good=0.9, p_yaw_loss=0.4, p_none=0.1, hole_offset_mm=15.0),
)


def _peg_instance(ls: Landscape, rng: np.random.Generator) -> dict:
    off = ls.params["hole_offset_mm"]
    return {"hole_xy_mm": rng.uniform(-off, off, size=2).tolist()}


def _peg_mean(ls: Landscape, p: np.ndarray, inst: dict) -> np.ndarray:
    c = ls.params
    hx, hy = inst["hole_xy_mm"]
    psi = np.deg2rad(p[:, 2])
    # The wall's face passes through (x, y), its normal (-cos, -sin) points at the approaching peg; s: how far
    # the hole's centre is in front of the face, l: its offset along the face from the wall's middle.
    s = (p[:, 0] - hx) * np.cos(psi) + (p[:, 1] - hy) * np.sin(psi)
    lat = np.abs(-(p[:, 0] - hx) * np.sin(psi) + (p[:, 1] - hy) * np.cos(psi))
    r, thick, half = c["hole_radius_mm"], c["wall_thickness_mm"], c["wall_half_length_mm"]
    gap = s - r  # from the hole's far edge to the face
    overlaps_side = lat < half + r
    covers = overlaps_side & (gap < 0) & (s > -thick - r)
    before = overlaps_side & (s <= -thick - r)  # the wall lies between the approaching peg and the hole
    # The hole must lie on the face to funnel; the wall's last 10 mm funnel less and less.
    on_face = np.clip((half + r - lat) / 10.0, 0.0, 1.0)
    p_good = c["p_good"] - c["p_yaw_loss"] * (p[:, 2] / 30.0) ** 2
    fade = np.where(gap <= c["band_mm"], 1.0, np.exp(-(gap - c["band_mm"]) / c["decay_mm"]))
    out = c["p_none"] + (p_good - c["p_none"]) * fade * on_face
    out = np.where(covers | before, 0.0, out)
    return np.clip(out, 0.0, 1.0)


# --------------------------------------------------------------------------------------------- #
# Wrench: a support block under the handle
# --------------------------------------------------------------------------------------------- #
WRENCH_SUPPORT = Landscape(
    name="wrench_support",
    description=(
        "Wrench manipulation with a support block (x, y, yaw) under the handle so that the wrench stays level "
        "while it turns the bolt. Within 45 mm of the bolt the block hits the bolt or the wrench's head "
        "(success 0); the best support is right next to that region, 48-100 mm out along the handle, and fades "
        "to nothing at the handle's end (150 mm); 8 mm beside the handle's axis the block starts to slip out from "
        "under it (nothing at 20 mm); a block turned across the handle supports it on an edge (0.85 falls to "
        "0.37 at 45 deg or more). The handle's direction changes with the instance (+-30 deg), so the good strip is a "
        "thin, oblique bar; without support the wrench tilts off (0.05)."),
    dims=("x", "y", "yaw"), units=("mm", "mm", "deg"), low=(-120.0, -120.0, -90.0), high=(120.0, 120.0, 90.0), best=0.85,
    params=dict(block_radius_mm=45.0, full_from_mm=48.0, full_to_mm=100.0, handle_end_mm=150.0, lateral_full_mm=8.0,
                lateral_none_mm=20.0, yaw_loss=0.6, p_good=0.85, p_none=0.05, bolt_offset_mm=20.0, handle_dir_deg=30.0),
)


def _wrench_instance(ls: Landscape, rng: np.random.Generator) -> dict:
    c = ls.params
    return {"bolt_xy_mm": rng.uniform(-c["bolt_offset_mm"], c["bolt_offset_mm"], size=2).tolist(),
            "handle_deg": float(rng.uniform(-c["handle_dir_deg"], c["handle_dir_deg"]))}


def _wrench_mean(ls: Landscape, p: np.ndarray, inst: dict) -> np.ndarray:
    c = ls.params
    bx, by = inst["bolt_xy_mm"]
    phi = math.radians(inst["handle_deg"])
    vx, vy = p[:, 0] - bx, p[:, 1] - by
    along = vx * math.cos(phi) + vy * math.sin(phi)
    lat = np.abs(-vx * math.sin(phi) + vy * math.cos(phi))
    q_along = np.where(along < c["full_from_mm"], 0.0,
                       np.where(along <= c["full_to_mm"], 1.0,
                                np.clip((c["handle_end_mm"] - along) / (c["handle_end_mm"] - c["full_to_mm"]), 0.0, 1.0)))
    q_lat = np.clip((c["lateral_none_mm"] - lat) / (c["lateral_none_mm"] - c["lateral_full_mm"]), 0.0, 1.0)
    dyaw = np.abs(_wrap_half_turn_deg(p[:, 2] - inst["handle_deg"]))
    q_yaw = 1.0 - c["yaw_loss"] * np.minimum(1.0, dyaw / 45.0)
    out = c["p_none"] + (c["p_good"] - c["p_none"]) * q_along * q_lat * q_yaw
    out = np.where(np.hypot(vx, vy) < c["block_radius_mm"], 0.0, out)
    return np.clip(out, 0.0, 1.0)


# --------------------------------------------------------------------------------------------- #
# Shallow-depth insertion: a stop block at the slot's far edge
# --------------------------------------------------------------------------------------------- #
SLOT_STOP = Landscape(
    name="slot_stop",
    description=(
        "Shallow-depth insertion with a stop block (x, y, z: its bottom's height) that keeps the released cuboid "
        "from sliding past the slot. Its face must be 0-4 mm past the slot's far edge: closer, the block sits on "
        "the slot (success 0); farther, the stop fades over ~5 mm to the no-fixture rate (0.15). It must reach "
        "down to within 6 mm of the table, or the cuboid slides under it (a step, not a slope); below the table "
        "the pose is infeasible (0). Sideways the slot is 24 mm wide, beyond which the stop misses the cuboid "
        "gradually."),
    dims=("x", "y", "z"), units=("mm", "mm", "mm"), low=(-30.0, -30.0, -5.0), high=(30.0, 30.0, 25.0), best=0.9,
    params=dict(band_mm=4.0, decay_mm=5.0, half_width_mm=12.0, block_half_width_mm=10.0, lateral_decay_mm=8.0, z_max_mm=6.0, p_good=0.9,
                p_none=0.15, edge_offset_mm=10.0),
)


def _slot_instance(ls: Landscape, rng: np.random.Generator) -> dict:
    off = ls.params["edge_offset_mm"]
    return {"edge_x_mm": float(rng.uniform(-off, off)), "centre_y_mm": float(rng.uniform(-off, off))}


def _slot_mean(ls: Landscape, p: np.ndarray, inst: dict) -> np.ndarray:
    c = ls.params
    gap = p[:, 0] - inst["edge_x_mm"]
    dy = np.abs(p[:, 1] - inst["centre_y_mm"])
    z = p[:, 2]
    fade = np.where(gap <= c["band_mm"], 1.0, np.exp(-(gap - c["band_mm"]) / c["decay_mm"]))
    q_lat = np.exp(-(np.maximum(dy - c["half_width_mm"], 0.0) / c["lateral_decay_mm"]) ** 2)
    stops = z <= c["z_max_mm"]
    out = c["p_none"] + (c["p_good"] - c["p_none"]) * fade * q_lat * stops
    on_slot = (gap < 0) & (dy < c["half_width_mm"] + c["block_half_width_mm"])
    out = np.where(gap < 0, c["p_none"], out)  # beside the slot, before its edge: no stop, no harm
    out = np.where(on_slot | (z < 0), 0.0, out)
    return np.clip(out, 0.0, 1.0)


LANDSCAPES: dict[str, Landscape] = {ls.name: ls for ls in (PEG_WALL, WRENCH_SUPPORT, SLOT_STOP)}
_INSTANCES = {"peg_wall": _peg_instance, "wrench_support": _wrench_instance, "slot_stop": _slot_instance}
_MEANS = {"peg_wall": _peg_mean, "wrench_support": _wrench_mean, "slot_stop": _slot_mean}
