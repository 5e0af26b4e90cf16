"""A learner checkpoint's episodes step by step, for any task: the task's per-step diagnostics (entries of its
``evaluate()``), the TCP's height above the reference (the hole, the bolt head's centre, the slot floor), how far the
held object has moved in the gripper since reset, and the policy's actions, summarised over episodes at chosen steps
(median and 10th-90th percentiles), to see where and how a policy fails. A look at a checkpoint, not part of the
benchmark's tables:

    python studies/policy_trace.py RUN/checkpoints/step_00017500.pt --fixture none \\
        --keys bolt_angle_deg jaw_height_offset wrench_head_bolt_distance --episodes 20 --steps 1 5 10 20 30 40 50

The episodes are the card's held-out evaluation seeds from ``--first-seed`` (default 10000), run to the time limit
(terminations ignored), the actions deterministic as in the harness's evaluation. ``--out FILE.json`` keeps every
episode's every step.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.io import atomic_write_json
from fixture_bench.results.provenance import describe_machine
from fixture_bench.learners import load_checkpoint
from fixture_bench.harness.record import checkpoint_env_kwargs, state_checkpoint_policy
from fixture_bench.vector.single_env import make_single_env

TCP_KEY = "tcp_height_mm"
"""The TCP's height above the task's reference point (its true position), mm: one row per step for every task."""
GRASP_KEY = "grasp_slip_mm"
"""How far the held object has moved in the gripper since reset, mm: the largest displacement, in the TCP's frame, of
the task's sample points on the held object (``held_object_points``), so a slide and a pivot both show. The fingers
settle in the first steps (about 1-1.5 mm for the peg under a zero action); a grasp that gives way grows."""
BUILT_IN = (TCP_KEY, GRASP_KEY)


def held_points_in_tcp(u) -> torch.Tensor:
    """The held object's sample points in the TCP's frame, ``(p, 3)`` m (env 0)."""
    T = u.agent.tcp.pose.inv().to_transformation_matrix()[0]
    return u.held_object_points()[0] @ T[:3, :3].T + T[:3, 3]


def trace(checkpoint: Path, fixture: str, seeds: list[int], keys: list[str]) -> list[dict]:
    """One dict per episode: ``seed``, ``first_success`` (1-based step, or None), and per step (``steps``, a list)
    each of ``keys`` from the step's info, ``tcp_height_mm``, ``grasp_slip_mm`` and ``action`` (the list the env got)."""
    env_id = load_checkpoint(checkpoint)["config"]["env_id"]
    policy, _ = state_checkpoint_policy(checkpoint, env_id)  # refuses an RGB checkpoint
    env = make_single_env(env_id, fixture=fixture, obs_mode="state", ignore_terminations=True,
                          **checkpoint_env_kwargs(checkpoint, env_id))  # its own control mode and task variant
    u = env.unwrapped
    episodes = []
    try:
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            missing = [k for k in keys if k not in info]
            if missing:
                allowed = sorted(k for k, v in info.items() if np.ndim(v) == 0 and not isinstance(v, str))
                raise ValueError(f"{env_id} has no per-step info {missing}; its scalar entries: {', '.join(allowed)}")
            grasp0 = held_points_in_tcp(u)
            steps, first, done = [], None, False
            while not done:
                with torch.no_grad():
                    action = policy(torch.as_tensor(obs)[None])[0]
                obs, _, _, truncated, info = env.step(action.numpy())
                tcp_z = float(u.agent.tcp.pose.p[0, 2] - u.reference_pos_true()[0, 2]) * 1000
                slip = float(torch.linalg.norm(held_points_in_tcp(u) - grasp0, dim=-1).max()) * 1000
                steps.append({**{k: float(info[k]) for k in keys}, TCP_KEY: tcp_z, GRASP_KEY: slip,
                              "action": action.tolist()})
                if first is None and bool(info["success"]):
                    first = len(steps)
                done = bool(truncated)
            episodes.append(dict(seed=seed, first_success=first, steps=steps))
    finally:
        env.close()
    return episodes


def summarize(episodes: list[dict], keys: list[str], at_steps: list[int]) -> list[dict]:
    """Per step in ``at_steps`` (1-based): each key's median and 10th / 90th percentiles over episodes, and each action
    dimension's median."""
    rows = []
    for t in at_steps:
        at = [ep["steps"][t - 1] for ep in episodes if len(ep["steps"]) >= t]
        if not at:
            continue
        row = {"step": t, "episodes": len(at)}
        for k in (*keys, *BUILT_IN):
            v = np.array([s[k] for s in at])
            row[k] = tuple(float(x) for x in np.percentile(v, [50, 10, 90]))
        row["action_median"] = [float(x) for x in np.median(np.array([s["action"] for s in at]), axis=0)]
        rows.append(row)
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, help="a SAC or PPO checkpoint (state observations)")
    ap.add_argument("--fixture", default="none", help="the fixture mode to run it with")
    ap.add_argument("--keys", nargs="+", required=True, help="per-step info entries of the task's evaluate()")
    ap.add_argument("--first-seed", type=int, default=10000, help="first reset seed (default: the cards' held-out 10000)")
    ap.add_argument("--episodes", type=int, default=20, help="how many episodes (seeds from --first-seed)")
    ap.add_argument("--steps", type=int, nargs="+", default=[1, 5, 10, 20, 30, 40, 50], help="steps to summarise")
    ap.add_argument("--out", type=Path, help="a JSON file for every episode's every step (refuses to overwrite)")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    if any(t < 1 for t in a.steps):
        ap.error(f"--steps are 1-based, got {a.steps}")
    seeds = list(range(a.first_seed, a.first_seed + a.episodes))
    machine = describe_machine()  # the git state now, before any edit during the run
    episodes = trace(a.checkpoint, a.fixture, seeds, a.keys)
    rows = summarize(episodes, a.keys, sorted(set(a.steps)))
    k = sum(ep["first_success"] is not None for ep in episodes)
    print(f"{a.checkpoint} with fixture={a.fixture}, seeds {seeds[0]}..{seeds[-1]}: success_once {k}/{len(episodes)}")
    print("step | " + " | ".join(f"{key} median [p10, p90]" for key in (*a.keys, *BUILT_IN)) + " | action median")
    for r in rows:
        cells = [f"{r[key][0]:.4g} [{r[key][1]:.4g}, {r[key][2]:.4g}]" for key in (*a.keys, *BUILT_IN)]
        print(f"{r['step']} | " + " | ".join(cells) + " | " + ", ".join(f"{x:+.2f}" for x in r["action_median"]))
    out = dict(checkpoint=str(a.checkpoint), fixture=a.fixture, seeds=seeds, keys=a.keys, summary=rows,
               episodes=episodes, machine=machine, command="python " + " ".join(shlex.quote(x) for x in sys.argv))
    if a.out:
        atomic_write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
