#!/usr/bin/env python
"""The GPU checks, as one script with one time budget (default 480 s, for an H100 machine):

  1. preflight: nvidia-smi, a CUDA build of torch, the PhysX GPU library SAPIEN loads, a Vulkan device;
  2. the GPU throughput bench at 1,024 envs (a different feasible fixture pose per env, against
     PegInsertionSide-v1 at the same count);
  3. ``pytest -m gpu tests/test_gpu.py``;
  4. the GPU bench at 4,096 envs, with what is left of the budget.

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
    ap.add_argument("--budget-s", type=float, default=480.0, help="time for everything, seconds (default 480)")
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
    # 1,024 envs, then the tests, then 4,096 envs with what is left (keeping 10 s to write the summary).
    summary["steps"].append(run_step("bench_1024", bench + ["--num-envs", "1024"], out, min(150.0, left() - 10)))
    test_file = ROOT / "tests" / "test_gpu.py"
    if test_file.exists():
        summary["steps"].append(run_step(
            "pytest_gpu",
            [sys.executable, "-m", "pytest", "-m", "gpu", str(test_file), "-q", "-rA", f"--junitxml={out / 'pytest_gpu.xml'}"],
            out, min(args.tests_limit_s, left() - 130)))
    else:
        summary["steps"].append(dict(name="pytest_gpu", rc=None, skipped=f"{test_file} does not exist"))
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
