#!/usr/bin/env python
"""The GPU checks, as one script with one time budget (default 540 s, for an H100 machine; the impedance step's
120 s come out of the last step's share):

  1. preflight: nvidia-smi, a CUDA build of torch, the PhysX GPU library SAPIEN loads, a Vulkan device;
  2. the GPU throughput bench at 1,024 envs (a different feasible fixture pose per env, against
     PegInsertionSide-v1 at the same count);
  3. ``pytest -m gpu tests/test_gpu.py``;
  4. a tiny SAC run and a tiny PPO run on the GPU backend (256 envs, 110 steps each: the learners' loop with its
     tensors left on the GPU, checkpoints and summary; ``tests/test_gpu_check.py`` runs the same commands on the
     ``batched-cpu`` backend);
  5. the impedance control mode on physx_cuda (``impedance_cmd``): the peg task at 256 envs, opted in to
     ``pd_ee_impedance_pos_held`` at the 1 kHz physics its explicit damping needs, 100 random-action control steps:
     finite, the hand no further from its start than its target went (+5 cm), arm joints under 3 rad/s, and steps/s
     against the IK mode at the task's 100 Hz and at 1 kHz (``impedance.json``; ``tests/test_gpu_check.py`` runs
     the same command on ``batched-cpu``);
  6. the GPU bench at 4,096 envs, with what is left of the budget.

Each step runs in its own process with its own time limit (a hung step cannot eat the next one's time, and a
bench that dies at 4,096 envs keeps the 1,024 result). Everything goes under the output folder: one log per
step, the bench result JSON (``leaderboards/results/throughput/*.json``, with its generated table), pytest's
junit XML, and ``summary.json``.

    python scripts/gpu_check.py --out "$OUT"          # or: OUT=/some/dir python scripts/gpu_check.py

Afterwards, to publish the figures: copy ``$OUT/leaderboards/results/throughput/*.json`` into the repository's
``leaderboards/results/throughput/`` and run ``fixture-bench tables throughput``.

SAPIEN loads PhysX's GPU library from ``~/.sapien/physx/<version>/libPhysXGpu_64.so`` and downloads it from
GitHub when missing; a machine without network needs it there already, or ``--physx-gpu-lib PATH`` (or
``FIXTURE_BENCH_PHYSX_GPU_LIB``) pointing at a copy, which is then put in place.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parent.parent


def run_step(name: str, cmd: list[str], out: Path, limit_s: float, env: dict | None = None) -> dict:
    """Run ``cmd`` in its own process group, output to ``out/<name>.log``, killed (the whole group) at ``limit_s``."""
    log = out / f"{name}.log"
    t0 = time.time()
    print(f"[gpu_check] {name}: {' '.join(cmd)} (limit {limit_s:.0f} s)", flush=True)
    if limit_s < 5:
        print(f"[gpu_check] {name}: skipped, no time left in the budget", flush=True)
        return dict(name=name, cmd=cmd, rc=None, skipped="no time left in the budget", seconds=0.0, log=None)
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, **(env or {})})
        try:
            rc = proc.wait(timeout=limit_s)
            timed_out = False
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            rc, timed_out = proc.returncode, True
    dt = time.time() - t0
    tail = log.read_text(errors="replace").splitlines()[-15:]
    print(f"[gpu_check] {name}: rc={rc}{' (timed out)' if timed_out else ''} in {dt:.0f} s", flush=True)
    for line in tail:
        print(f"    {line}", flush=True)
    return dict(name=name, cmd=cmd, rc=rc, timed_out=timed_out, seconds=dt, log=log.name, tail=tail)


LEARNER_STEPS_PER_ENV = 110
"""Env steps per env of each tiny learner run: past the end of the peg's 100-step episodes (an autoreset)."""


def learner_cmds(runs_dir: Path, backend: str, num_envs: int) -> dict[str, list[str]]:
    """The tiny SAC and PPO runs of step 4: ``{name: command}``, on ``backend`` with ``num_envs`` envs (the GPU check's
    256 on ``gpu``; the CPU test's 1 on ``batched-cpu``). Each run writes its folder ``runs_dir/<name>``. SAC at 0.05
    updates per env step on batches of 32 (so that one env's 110 steps update too): ~1,000 updates at 256 envs, a
    check of the loop, not of learning."""
    n, per = int(num_envs), LEARNER_STEPS_PER_ENV
    total = per * n
    common = ["--backend", backend, "--num-envs", str(n), "--total-timesteps", str(total),
              "--checkpoint-interval-steps", str(total // 2), "--log-interval-steps", str(total // 2),
              "--runs-dir", str(runs_dir), "--fixture", "optimal"]
    return {
        "sac": [sys.executable, "-m", "fixture_bench.learners.sac", *common, "--run-name", "sac",
                "--learning-starts", str(total // 4), "--utd-ratio", "0.05", "--batch-size", "32"],
        "ppo": [sys.executable, "-m", "fixture_bench.learners.ppo", *common, "--run-name", "ppo",
                "--num-steps", str(per // 2), "--num-minibatches", "4", "--update-epochs", "2"],
    }


IMPEDANCE_ENV_ID = "FixturePegInsertion-v2"
IMPEDANCE_MODE = "pd_ee_impedance_pos_held"
IK_MODE = "pd_ee_delta_pos_held"
IMPEDANCE_SIM_FREQ_HZ = 1000
"""The physics rate of step 5: physx_cuda has no mass matrix, so the controller's damping is explicit and needs 1 kHz."""
IMPEDANCE_STEPS = 100
IMPEDANCE_MAX_JOINT_SPEED = 3.0
"""rad/s: random 6-D actions stay under 1.5 rad/s on physx_cpu (docs/impedance.md); an unstable loop grows past it."""
IMPEDANCE_TRACK_MARGIN_M = 0.05
"""How much further than its target the hand may have gone from its start (overshoot, contact pushes)."""
IMPEDANCE_BACKENDS = {"gpu": "physx_cuda", "batched-cpu": "physx_cpu"}


def impedance_cmd(out_json: Path, backend: str, num_envs: int) -> list[str]:
    """Step 5's command: ``backend`` ``gpu`` (the GPU check's 256 envs) or ``batched-cpu`` (the CPU test's 1 env)."""
    if backend not in IMPEDANCE_BACKENDS:
        raise ValueError(f"impedance_cmd backend {backend!r}; allowed: {', '.join(IMPEDANCE_BACKENDS)}")
    return [sys.executable, str(Path(__file__).resolve()), "impedance-step", "--backend", backend,
            "--num-envs", str(int(num_envs)), "--steps", str(IMPEDANCE_STEPS), "--json-out", str(out_json)]


def _measure_mode(backend: str, num_envs: int, steps: int, mode: str, sim_freq: Optional[int]) -> dict:
    """``steps`` control steps of seeded uniform random actions in one env of the peg task; timing and checks."""
    import gymnasium as gym
    import numpy as np
    import torch

    import fixture_bench  # noqa: F401  (registers the tasks)

    sim = IMPEDANCE_BACKENDS[backend]
    kw = dict(num_envs=num_envs, obs_mode="state", sim_backend=sim, render_backend="cpu" if sim == "physx_cpu" else "gpu",
              fixture="optimal")
    if mode != IK_MODE:
        kw.update(control_mode=mode, allow_unsupported_control_mode=True)
    if sim_freq is not None:
        kw["sim_config"] = dict(sim_freq=sim_freq)
    env = gym.make(IMPEDANCE_ENV_ID, **kw)
    u = env.unwrapped
    try:
        env.reset(seed=0)
        arm = u.agent.controller.controllers["arm"]
        impedance = mode != IK_MODE
        tcp = lambda: (arm.tcp_pose_at_base()[0] if impedance else u.agent.tcp.pose.p).float()  # noqa: E731
        p0 = tcp().clone()
        g = torch.Generator().manual_seed(0)
        acts = (2 * torch.rand(steps, num_envs, 3, generator=g) - 1).to(u.device)
        sync = torch.cuda.synchronize if u.device.type == "cuda" else (lambda: None)
        hand = target = speed = torch.zeros(num_envs, device=u.device)
        finite, seconds = True, 0.0
        for a in acts:
            sync()
            t = time.perf_counter()
            env.step(a)
            sync()
            seconds += time.perf_counter() - t
            qpos, qvel = u.agent.robot.get_qpos(), u.agent.robot.get_qvel()
            p = tcp()
            finite = finite and bool(torch.isfinite(qpos).all() and torch.isfinite(qvel).all() and torch.isfinite(p).all())
            hand = torch.maximum(hand, torch.linalg.norm(p - p0, dim=-1))
            speed = torch.maximum(speed, qvel[:, :7].abs().max(dim=-1).values)
            if impedance:
                target = torch.maximum(target, torch.linalg.norm(arm.target_pose_at_base[0] - p0, dim=-1))
        # the hand may not outrun its target (impedance); the IK mode's target is clamped to the task's workspace
        excess = (hand - target - IMPEDANCE_TRACK_MARGIN_M) if impedance else torch.full_like(hand, -1.0)
        return dict(mode=mode, sim_freq_hz=int(u.sim_freq), control_freq_hz=int(u.control_freq), num_envs=num_envs,
                    steps=steps, seconds=seconds, steps_per_s=steps / seconds, finite=finite,
                    max_hand_displacement_m=float(hand.max()), max_target_displacement_m=float(target.max()) if impedance else None,
                    max_excess_over_target_m=float(excess.max()) if impedance else None,
                    max_arm_joint_speed_rad_s=float(speed.max()),
                    control_mode_record=u.control_mode_record,
                    ok=finite and float(speed.max()) < IMPEDANCE_MAX_JOINT_SPEED and float(excess.max()) <= 0.0)
    finally:
        env.close()


def impedance_step(argv: list[str]) -> int:
    """Step 5 (``gpu_check.py impedance-step ...``): the IK mode at the task's rate and at the impedance's, then the
    impedance mode; writes ``--json-out`` (refusing an existing file) and returns 0 only if every check passed."""
    from fixture_bench.io import atomic_write_json

    ap = argparse.ArgumentParser(prog="gpu_check.py impedance-step", description=impedance_step.__doc__)
    ap.add_argument("--backend", required=True, choices=sorted(IMPEDANCE_BACKENDS))
    ap.add_argument("--num-envs", type=int, required=True)
    ap.add_argument("--steps", type=int, default=IMPEDANCE_STEPS)
    ap.add_argument("--json-out", type=Path, required=True)
    a = ap.parse_args(argv)
    if a.backend == "batched-cpu" and a.num_envs != 1:
        ap.error(f"--backend batched-cpu runs one physx_cpu env; got --num-envs {a.num_envs}")
    if a.num_envs < 1 or a.steps < 1:
        ap.error(f"--num-envs and --steps must be >= 1; got {a.num_envs} and {a.steps}")
    if a.json_out.exists():
        ap.error(f"--json-out {a.json_out} exists; refusing to overwrite it")
    # the impedance mode first: a step cut off at its time limit has still logged the part it exists for
    runs = []
    for mode, hz in ((IMPEDANCE_MODE, IMPEDANCE_SIM_FREQ_HZ), (IK_MODE, IMPEDANCE_SIM_FREQ_HZ), (IK_MODE, None)):
        runs.append(_measure_mode(a.backend, a.num_envs, a.steps, mode, hz))
        r = runs[-1]
        print(f"{r['mode']} at {r['sim_freq_hz']} Hz: {r['steps_per_s']:.1f} steps/s, finite {r['finite']}, hand "
              f"{r['max_hand_displacement_m']:.3f} m (target {r['max_target_displacement_m']}), joints "
              f"{r['max_arm_joint_speed_rad_s']:.2f} rad/s, ok {r['ok']}", flush=True)
    imp, ik_same, ik_task = runs
    result = dict(env_id=IMPEDANCE_ENV_ID, backend=a.backend, runs=runs,
                  ratio_vs_ik_at_task_rate=imp["steps_per_s"] / ik_task["steps_per_s"],
                  ratio_vs_ik_at_same_rate=imp["steps_per_s"] / ik_same["steps_per_s"],
                  ok=all(r["ok"] for r in runs))
    atomic_write_json(a.json_out, result)
    print(f"impedance / IK: {result['ratio_vs_ik_at_task_rate']:.3f} (IK at its task rate), "
          f"{result['ratio_vs_ik_at_same_rate']:.3f} (IK at {IMPEDANCE_SIM_FREQ_HZ} Hz); ok {result['ok']}")
    return 0 if result["ok"] else 1


def preflight(out: Path, physx_lib: str | None) -> dict:
    """What the GPU steps need; ``ok`` False with one sentence per missing piece."""
    info: dict = {"problems": []}
    smi = shutil.which("nvidia-smi")
    if smi:
        r = subprocess.run([smi, "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                           capture_output=True, text=True, timeout=60)
        info["nvidia_smi"] = r.stdout.strip() or r.stderr.strip()
    else:
        info["nvidia_smi"] = None
    import torch

    info["torch"] = torch.__version__
    info["torch_cuda"] = torch.version.cuda
    info["cuda_available"] = torch.cuda.is_available()
    if not info["cuda_available"]:
        info["problems"].append(f"torch {torch.__version__} sees no CUDA GPU (a CPU build of torch, or no driver): "
                                "install a CUDA build of torch==2.13.0 in this environment")
    import sapien.physx

    version = sapien.physx.version()
    target = Path.home() / ".sapien" / "physx" / version / "libPhysXGpu_64.so"
    info["physx_gpu_lib"] = str(target)
    if not target.exists() and physx_lib:
        src = Path(physx_lib)
        if not src.is_file():
            info["problems"].append(f"--physx-gpu-lib {src} is not a file")
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
            info["physx_gpu_lib_copied_from"] = str(src)
    if not target.exists():
        info["problems"].append(
            f"PhysX's GPU library is missing at {target} and SAPIEN would try to download it from GitHub: put it "
            "there or pass --physx-gpu-lib (from sapien-sim/physx-precompiled, release " + version + ")")
    r = subprocess.run([sys.executable, "-m", "fixture_bench.scene.vulkan_check"], cwd=ROOT, capture_output=True, text=True,
                       timeout=180)
    info["vulkan"] = (r.stdout + r.stderr).strip()
    if r.returncode != 0:
        info["problems"].append("no Vulkan device SAPIEN supports (the NVIDIA driver's Vulkan ICD is needed): "
                                + info["vulkan"].splitlines()[-1])
    info["ok"] = not info["problems"]
    (out / "preflight.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.environ.get("OUT"), help="output folder (default: $OUT)")
    ap.add_argument("--budget-s", type=float, default=540.0, help="time for everything, seconds (default 540)")
    ap.add_argument("--steps", type=int, default=200, help="control steps per bench measurement (default 200)")
    ap.add_argument("--repeats", type=int, default=2, help="bench repeats per variant and reset mode (default 2)")
    ap.add_argument("--physx-gpu-lib", default=os.environ.get("FIXTURE_BENCH_PHYSX_GPU_LIB"),
                    help="a copy of libPhysXGpu_64.so to install when SAPIEN's is missing")
    ap.add_argument("--tests-limit-s", type=float, default=150.0, help="time limit of the pytest step (default 150)")
    args = ap.parse_args()
    if not args.out:
        ap.error("give the output folder with --out DIR or the OUT environment variable")
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    left = lambda: args.budget_s - (time.time() - t_start)  # noqa: E731

    summary: dict = {"budget_s": args.budget_s, "steps": []}
    pre = preflight(out, args.physx_gpu_lib)
    summary["preflight"] = pre
    if not pre["ok"]:
        for p in pre["problems"]:
            print(f"[gpu_check] cannot run the GPU checks: {p}", file=sys.stderr)
        summary["ok"] = False
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return 2

    lb = out / "leaderboards"
    lb.mkdir(exist_ok=True)
    bench = [sys.executable, "-m", "fixture_bench.benchmarks.throughput", "--sim-backend", "physx_cuda", "--steps", str(args.steps),
             "--repeats", str(args.repeats), "--warmup-steps", "20", "--leaderboards-dir", str(lb)]
    # 1,024 envs, the tests, the learners, the impedance step (120 s at most), then 4,096 envs with what is left
    # (keeping 10 s for the summary); each earlier step leaves time for the later ones.
    summary["steps"].append(run_step("bench_1024", bench + ["--num-envs", "1024"], out, min(150.0, left() - 10)))
    test_file = ROOT / "tests" / "test_gpu.py"
    if test_file.exists():
        summary["steps"].append(run_step(
            "pytest_gpu",
            [sys.executable, "-m", "pytest", "-m", "gpu", str(test_file), "-q", "-rA", f"--junitxml={out / 'pytest_gpu.xml'}"],
            out, min(args.tests_limit_s, left() - 310)))
    else:
        summary["steps"].append(dict(name="pytest_gpu", rc=None, skipped=f"{test_file} does not exist"))
    for name, cmd in learner_cmds(out / "runs", "gpu", 256).items():
        step = run_step(f"learner_{name}", cmd, out, min(60.0, left() - 190))
        done = out / "runs" / name / "summary.json"
        step["run_summary"] = json.loads(done.read_text()) if done.exists() else None
        summary["steps"].append(step)
    imp_json = out / "impedance.json"
    step = run_step("impedance", impedance_cmd(imp_json, "gpu", 256), out, min(120.0, left() - 70))
    step["result"] = json.loads(imp_json.read_text()) if imp_json.exists() else None
    summary["steps"].append(step)
    summary["steps"].append(run_step("bench_4096", bench + ["--num-envs", "4096"], out, left() - 10))

    summary["results"] = sorted(str(p.relative_to(out)) for p in (lb / "results" / "throughput").glob("*.json"))
    summary["wall_s"] = time.time() - t_start
    summary["ok"] = all(s.get("rc") == 0 for s in summary["steps"])
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"[gpu_check] {'all steps passed' if summary['ok'] else 'some steps failed'} in {summary['wall_s']:.0f} s; "
          f"everything is under {out}", flush=True)
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    if sys.argv[1:2] == ["impedance-step"]:
        raise SystemExit(impedance_step(sys.argv[2:]))
    raise SystemExit(main())
