"""Why a held object jumps over one physics step in a robustness run: each listed episode re-run exactly as the run
ran it (``fixture_bench.benchmarks.robustness.run_episode``, every check, the same seeds and actions), with the held
object, the TCP, the finger gap and the joint speeds recorded after every physics step. At the recorded jump it
gives the object's and the TCP's displacement speeds, the TCP's angular speed, the object's rotation in the grasp
(in the TCP's frame, from its pose at the reset) just before and just after, and the finger gap; then a class:

- ``twist_snap``: the object had turned in the grasp about an axis the pads' faces resist (it prises the fingers
  open), and the fingers' drive snapped it back within the jump: the turn about that axis shrinks by >= 3 degrees
  and the gap had opened >= 1 mm beyond its value at the reset;
- ``hand_fast``: no such snap, the TCP itself moved >= 1 m/s over that physics step (the point the check tracks
  is carried by the hand's own translation and rotation);
- ``other``.

The axis the pads resist is the TCP's z (the approach axis): the fingers close along y, so a turn about y is the
object sliding in the pinch (friction), and a turn about z swings the held handle's length toward a pad.

    python studies/held_object_jump_trace.py --run leaderboards/results/robustness/20261225T135036Z_cpu-2core.json \\
        --json-out leaderboards/experiments/wrench_robustness_jumps/wrench__study__jump_trace_shipped_grip.json
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Optional

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_json import StudyRecord  # noqa: E402

LIBFRANKA_MAX_ROTATIONAL_VELOCITY_RAD_S = 2.5
"""libfranka ``include/franka/rate_limiting.h``, ``kMaxRotationalVelocity`` (before its packet-loss margin)."""
LIBFRANKA_MAX_JOINT_VELOCITY_RAD_S = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
"""libfranka ``kMaxJointVelocity`` per joint (before its margins)."""
SNAP_TURN_DEG = 3.0
SNAP_GAP_M = 0.001
HAND_FAST_M_S = 1.0
JUMP_CHECKS = ("physics_step_too_fast", "too_fast")


def _relative_turn_deg(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """The rotation taking grasp orientation ``q0`` to ``q1`` (both the object in the TCP's frame, wxyz), degrees."""
    from scipy.spatial.transform import Rotation

    r = lambda q: Rotation.from_quat([q[1], q[2], q[3], q[0]])  # noqa: E731
    return np.degrees((r(q1) * r(q0).inv()).as_rotvec())


def classify(turn_z_before_deg: float, turn_z_after_deg: float, gap_opened_m: float, tcp_speed_m_s: float) -> str:
    """The jump's class (module docstring) from the turn in the grasp about the TCP's z just before and after it, how
    far the fingers had opened beyond their gap at the reset, and the TCP's own speed over the jump."""
    if abs(turn_z_before_deg) - abs(turn_z_after_deg) >= SNAP_TURN_DEG and gap_opened_m >= SNAP_GAP_M:
        return "twist_snap"
    if tcp_speed_m_s >= HAND_FAST_M_S:
        return "hand_fast"
    return "other"


def trace_episode(cfg, env, cond, episode: int, recorded: Optional[float]) -> dict:
    """Re-run one episode with every check and a physics-step log; the row described in the module docstring."""
    from fixture_bench.benchmarks.robustness import Tally, run_episode

    u = env.unwrapped
    log: list[dict] = []

    def hook(e):
        tcp, obj = u.agent.tcp.pose, getattr(u, cfg.held_actor).pose
        rel = tcp.inv() * obj
        qpos, qvel = u.agent.robot.get_qpos()[0].double().cpu().numpy(), u.agent.robot.get_qvel()[0].double().cpu().numpy()
        log.append(dict(p=obj.p[0].double().cpu().numpy(), tcp=tcp.p[0].double().cpu().numpy(),
                        rel_q=rel.q[0].double().cpu().numpy(), gap=float(qpos[7] + qpos[8]), qvel=qvel[:7],
                        tcp_w=u.agent.tcp.angular_velocity[0].double().cpu().numpy()))

    tally = Tally(cfg.max_violation_records)
    with u.physics_step_hook(hook):  # added before run_episode's own: it also logs the reset's physics steps, if any
        run_episode(cfg, env, cond, episode, tally)
    jumps = [v for v in tally.violations if v["check"] in JUMP_CHECKS]
    dt = 1.0 / float(u.sim_freq)
    P, T = np.array([x["p"] for x in log]), np.array([x["tcp"] for x in log])
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt
    tcp_speed = np.linalg.norm(np.diff(T, axis=0), axis=1) / dt
    # the jump: the physics step whose displacement the run recorded (its first violation), else the fastest
    k = int(np.argmax(speed))
    if recorded is not None:
        close = np.flatnonzero(np.abs(speed - recorded) < 5e-4)
        k = int(close[0]) if len(close) else k
    before, after = log[k], log[k + 1]
    g0 = log[0]["gap"]
    turn_before = _relative_turn_deg(log[0]["rel_q"], before["rel_q"])
    turn_after = _relative_turn_deg(log[0]["rel_q"], after["rel_q"])
    gap_open = max(x["gap"] for x in log[max(0, k - 30):k + 1]) - g0
    kind = classify(float(turn_before[2]), float(turn_after[2]), gap_open, float(tcp_speed[k]))
    qvel = np.abs(np.array([x["qvel"] for x in log]))
    return {
        "episode": episode, "condition": cond.name, "recorded_speed_m_s": recorded,
        "reproduced": recorded is not None and bool(np.any(np.abs(speed - recorded) < 5e-4)),
        "violations_now": [{k2: v[k2] for k2 in ("check", "step") if k2 in v} for v in jumps],
        "jump_physics_step": k + 1, "speed_m_s": round(float(speed[k]), 4), "tcp_speed_m_s": round(float(tcp_speed[k]), 4),
        "tcp_angular_speed_rad_s": round(float(np.linalg.norm(after["tcp_w"])), 3),
        "turn_in_grasp_before_deg": np.round(turn_before, 2).tolist(), "turn_in_grasp_after_deg": np.round(turn_after, 2).tolist(),
        "gap_at_reset_m": round(g0, 5), "gap_opened_before_m": round(gap_open, 5), "gap_after_m": round(after["gap"], 5),
        "kind": kind,
        "episode_max_tcp_angular_speed_rad_s": round(float(max(np.linalg.norm(x["tcp_w"]) for x in log)), 3),
        "episode_max_joint_speed_rad_s": np.round(qvel.max(axis=0), 3).tolist(),
    }


@dataclass
class JumpTraceConfig:
    run: Path
    """A robustness result file (``leaderboards/results/robustness/*.json``) whose run is re-run episode by episode."""
    episodes: Optional[tuple[int, ...]] = None
    """Episode indices to trace; default every episode the file lists under a jump check (too fast per physics step
    or per control step)."""
    limit: Optional[int] = None
    """Trace only the first this many of them."""
    json_out: Optional[Path] = None
    """Write the record (``study_json``) here; refused if the file exists."""


def main(argv: Optional[list[str]] = None) -> int:
    cfg = tyro.cli(JumpTraceConfig, args=argv)
    run_trace(cfg)
    return 0


def run_trace(cfg: JumpTraceConfig) -> list[dict]:
    from fixture_bench.benchmarks.robustness import RobustnessConfig, conditions, make_envs

    if not cfg.run.is_file():
        raise SystemExit(f"--run {cfg.run}: no such file")
    result = json.loads(cfg.run.read_text())
    if result.get("kind") != "robustness":
        raise SystemExit(f"--run {cfg.run} is not a robustness result (kind {result.get('kind')!r})")
    if cfg.limit is not None and cfg.limit < 1:
        raise SystemExit(f"--limit must be >= 1, got {cfg.limit}")
    stored = result["config"]
    if not stored.get("rebuild_scene_each_episode", False):
        raise SystemExit(f"{cfg.run}: its episodes did not each start from a rebuilt scene, so one cannot be re-run alone")
    recorded: dict[int, float] = {}
    for v in result["violations"]:
        if v["check"] in JUMP_CHECKS:
            recorded.setdefault(v["episode"], v["displacement_speed_m_s"])
    episodes = list(cfg.episodes) if cfg.episodes is not None else sorted(recorded)
    bad = [e for e in episodes if not 0 <= e < stored["episodes"]]
    if bad:
        raise SystemExit(f"--episodes {bad}: the run has episodes 0..{stored['episodes'] - 1}")
    if cfg.limit is not None:
        episodes = episodes[:cfg.limit]
    if not episodes:
        raise SystemExit(f"{cfg.run} lists no jump to trace")
    names = {f.name for f in fields(RobustnessConfig)}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()
          if k in names and k not in ("only_episodes", "resume", "write", "leaderboards_dir", "accept_dirty")}
    rcfg = RobustnessConfig(**kw, write=False)
    rec = None
    if cfg.json_out:
        rec = StudyRecord.start("held_object_jump_trace", sys.argv, cfg.json_out)
    conds = conditions()
    envs = make_envs(rcfg)
    rows = []
    try:
        for e in episodes:
            cond = conds[e % len(conds)]
            row = trace_episode(rcfg, envs[cond.env_key], cond, e, recorded.get(e))
            rows.append(row)
            print(f"episode {e} ({cond.name}): {row['kind']}, {row['speed_m_s']:.2f} m/s (recorded {row['recorded_speed_m_s']}), "
                  f"TCP {row['tcp_speed_m_s']:.2f} m/s, turn about the TCP's z {row['turn_in_grasp_before_deg'][2]:+.1f} -> "
                  f"{row['turn_in_grasp_after_deg'][2]:+.1f} deg, gap opened {row['gap_opened_before_m'] * 1000:.1f} mm", flush=True)
    finally:
        for env in envs.values():
            env.close()
    kinds = {k: sum(r["kind"] == k for r in rows) for k in ("twist_snap", "hand_fast", "other")}
    print(f"{len(rows)} episodes: {kinds}; reproduced {sum(r['reproduced'] for r in rows)}")
    if rec is not None:
        rec.write(rows)
    return rows


if __name__ == "__main__":
    sys.exit(main())
