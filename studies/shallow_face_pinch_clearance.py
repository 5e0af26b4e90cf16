"""Can a Panda hand pinch FixtureShallowInsertion-v1's battery by its faces (Kim & Seo's grasp)? A study, not part of
the benchmark.

With the battery pinched by its faces, the fingers close along the battery's normal, so the hand's body, which is
wide along its closing axis, stands across the battery's plane. This reads the hand's and fingers' collision shapes
from the simulated Panda (fingers closed on the battery's thickness), puts the TCP where a face pinch holds the
battery (``grasp_from_end_m`` from its upper end, at mid-thickness) while the battery's lower edge rests on the slot
floor, and prints the lowest point of the hand for each tilt, relative to the table top, for the two approaches a
face pinch allows: along the battery toward its lower edge, and from the side (across the slot):

    python studies/shallow_face_pinch_clearance.py --tilts-deg 10 20 30 40 50
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.vector.single_env import make_single_env

HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
APPROACHES = ("along", "side")


def hand_points_in_tcp_frame(env) -> np.ndarray:
    """Corners of the Panda hand's and fingers' collision shapes in the TCP frame (z toward the fingertips, y the
    closing axis), fingers closed on the battery's thickness, ``(p, 3)`` metres."""
    u = env.unwrapped
    art = u.agent.robot._objs[0]
    model = art.create_pinocchio_model()
    names = [link.get_name() for link in art.links]
    q = np.asarray(art.get_qpos(), dtype=np.float64).copy()
    q[-2:] = u.cfg.battery_thickness_m / 2
    model.compute_forward_kinematics(q)
    idx = {n: i for i, n in enumerate(names)}
    tcp = model.get_link_pose(next(i for n, i in idx.items() if n.endswith("panda_hand_tcp")))
    pts = []
    for suffix in HAND_LINKS:
        i = next(i for n, i in idx.items() if n.endswith(suffix))
        rel = tcp.inv() * model.get_link_pose(i)
        for shape in art.links[i].collision_shapes:
            if hasattr(shape, "get_vertices"):
                v = shape.get_vertices() * shape.scale
            else:
                v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * shape.half_size
            m = (rel * shape.local_pose).to_transformation_matrix()
            pts.append(v @ m[:3, :3].T + m[:3, 3])
    return np.concatenate(pts)


def face_pinch_lowest_point_m(cfg, hand_points: np.ndarray, tilt_deg: float, approach: str) -> float:
    """Height above the table top of the hand's lowest point (``hand_points``, from :func:`hand_points_in_tcp_frame`)
    in a face pinch at ``tilt_deg`` of the battery of ``cfg`` (a ``ShallowInsertionConfig``), metres (negative: the
    pose is impossible, the hand would be inside the table)."""
    if approach not in APPROACHES:
        raise ValueError(f"unknown approach {approach!r}; allowed: {', '.join(APPROACHES)}")
    c = cfg
    t = math.radians(tilt_deg)
    e_len = np.array([-math.cos(t), 0.0, math.sin(t)])  # from the lower edge up along the battery
    normal = np.array([math.sin(t), 0.0, math.cos(t)])
    floor = c.phone_height_m - c.slot_depth_m  # the table top is z = 0; the phone stands on it
    tcp = np.array([0.0, 0.0, floor]) + (c.battery_length_m - c.grasp_from_end_m) * e_len + c.battery_thickness_m / 2 * normal
    if approach == "along":
        z_axis = -e_len  # fingertips toward the lower edge
    else:
        z_axis = np.array([0.0, 1.0, 0.0])  # fingertips across the battery's width
        tcp = tcp + np.array([0.0, -c.battery_width_m / 2, 0.0])
    rot = np.stack([np.cross(normal, z_axis), normal, z_axis], 1)  # TCP axes: closing axis (y) along the normal
    world = hand_points @ rot.T + tcp
    return float(world[:, 2].min())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tilts-deg", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0, 50.0])
    ap.add_argument("--json-out", type=Path, help="also write the rows to this JSON file (refuses to overwrite)")
    args = ap.parse_args()
    if args.json_out:
        from study_json import StudyRecord  # beside this script; imported only when a record is asked for

        rec = StudyRecord.start("shallow_face_pinch_clearance", sys.argv, args.json_out)
    rows = []
    env = make_single_env("FixtureShallowInsertion-v1", obs_mode="state_dict")
    try:
        env.reset(seed=0)
        pts = hand_points_in_tcp_frame(env)
        print(f"hand extent along the closing axis: {pts[:, 1].min() * 100:.1f} .. {pts[:, 1].max() * 100:.1f} cm; "
              f"along the fingers: {pts[:, 2].min() * 100:.1f} .. {pts[:, 2].max() * 100:.1f} cm from the TCP; "
              f"the phone's top stands {env.unwrapped.cfg.phone_height_m * 100:.1f} cm above the table")
        for tilt in args.tilts_deg:
            low = {a: face_pinch_lowest_point_m(env.unwrapped.cfg, pts, tilt, a) for a in APPROACHES}
            row = "  ".join(f"{a}: {low[a] * 100:6.1f} cm" for a in APPROACHES)
            print(f"tilt {tilt:4.1f} deg  lowest point of the hand above the table top  {row}", flush=True)
            rows.append({"tilt_deg": tilt, **{f"lowest_point_{a}_cm": round(low[a] * 100, 2) for a in APPROACHES}})
        extent = {"closing_axis_cm": [round(pts[:, 1].min() * 100, 2), round(pts[:, 1].max() * 100, 2)],
                  "phone_height_cm": round(env.unwrapped.cfg.phone_height_m * 100, 2)}
    finally:
        env.close()
    if args.json_out:
        rec.write([{"hand_extent": extent}, *rows])


if __name__ == "__main__":
    main()
