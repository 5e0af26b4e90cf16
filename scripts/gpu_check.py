#!/usr/bin/env python
"""The GPU checks, as one script with one time budget (default 540 s, for an H100 machine):

  1. preflight: nvidia-smi, a CUDA build of torch, the PhysX GPU library SAPIEN loads, a Vulkan device;
  2. the GPU throughput bench at 1,024 envs (a different feasible fixture pose per env, against
     PegInsertionSide-v1 at the same count);
  3. ``pytest -m gpu tests/test_gpu.py``;
  4. a tiny SAC run and a tiny PPO run on the GPU backend (256 envs, 110 steps each: the learners' loop with its
     tensors left on the GPU, checkpoints and summary; ``tests/test_gpu_check.py`` runs the same commands on the
     ``batched-cpu`` backend);
  5. the GPU bench at 4,096 envs, with what is left of the budget.

Each step runs in its own process with its own time limit (a hung step cannot eat the next one's time, and a
bench that dies at 4,096 envs keeps the 1,024 result). Everything goes under the output folder: one log per
step, the bench result JSON (``leaderboards/results/throughput/*.json``, with its generated table), pytest's
junit XML, and ``summary.json``.

    python scripts/gpu_check.py --out "$OUT"          # or: OUT=/some/dir python scripts/gpu_check.py

Afterwards, to publish the figures: copy ``$OUT/leaderboards/results/throughput/*.json`` into the repository's
``leaderboards/results/throughput/`` and run ``python -m fixture_bench.leaderboard_io throughput``.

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
    r = subprocess.run([sys.executable, "-m", "fixture_bench.vulkan_check"], cwd=ROOT, capture_output=True, text=True,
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
    bench = [sys.executable, "-m", "fixture_bench.bench", "--sim-backend", "physx_cuda", "--steps", str(args.steps),
             "--repeats", str(args.repeats), "--warmup-steps", "20", "--leaderboards-dir", str(lb)]
    # 1,024 envs, then the tests, the learners, then 4,096 envs with what is left (keeping 10 s for the summary).
    summary["steps"].append(run_step("bench_1024", bench + ["--num-envs", "1024"], out, min(150.0, left() - 10)))
    test_file = ROOT / "tests" / "test_gpu.py"
    if test_file.exists():
        summary["steps"].append(run_step(
            "pytest_gpu",
            [sys.executable, "-m", "pytest", "-m", "gpu", str(test_file), "-q", "-rA", f"--junitxml={out / 'pytest_gpu.xml'}"],
            out, min(args.tests_limit_s, left() - 190)))
    else:
        summary["steps"].append(dict(name="pytest_gpu", rc=None, skipped=f"{test_file} does not exist"))
    for name, cmd in learner_cmds(out / "runs", "gpu", 256).items():
        step = run_step(f"learner_{name}", cmd, out, min(60.0, left() - 70))
        done = out / "runs" / name / "summary.json"
        step["run_summary"] = json.loads(done.read_text()) if done.exists() else None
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
    raise SystemExit(main())
