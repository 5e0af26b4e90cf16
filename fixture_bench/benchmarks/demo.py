"""The demo: the funnel effect of a fixture, measured, in about a minute on a CPU.

It builds a task from its card (default ``peg_insertion``: FixturePegInsertion-v2), runs the card's scripted
probe (``wall_probe``: slide toward the noisy hole estimate just above the box top, stop when the peg stops
advancing, push down; see ``fixture_bench.scripted.PegWallProbe``) under the card's ``none``, ``suboptimal`` and ``optimal`` conditions over the first
``episodes`` evaluation seeds, and prints the three success rates with 95% Wilson intervals. Then it records
one optimal-fixture episode (the first seed that succeeded) to a rerun recording and an mp4, and writes the
numbers to ``results.json``, all in a fresh output folder (default ``outputs/demo/<local time>/``).

    fixture-bench demo
    fixture-bench demo --episodes 10 --no-record
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import gymnasium as gym
import numpy as np

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import REQUIRED_CONDITIONS, TaskCard, resolve_task
from fixture_bench.io import atomic_write_json, check_out_dir
from fixture_bench.io import outputs_dir as default_outputs_dir
from fixture_bench.harness.record import check_render_backend, make_scripted_policy, record_episode, rerun_command
from fixture_bench.harness.stats import wilson_interval
from fixture_bench.scripted import run_scripted_episodes


@dataclass(frozen=True)
class DemoConfig:
    """Run a task's scripted probe without, with a suboptimal and with an optimal fixture; record one episode."""

    task: str = "peg_insertion"
    """Task card: name, env ID or .toml path."""
    episodes: int = 40
    """Seeded episodes per condition: the first this-many of the card's evaluation seeds (about 0.5 s each on
    one CPU core for the peg task)."""
    out_dir: Optional[Path] = None
    """Output folder (must not exist yet); default: ``outputs/demo/<local time>/`` under the output root
    (``$FIXTURE_BENCH_HOME``, else the working directory)."""
    record: bool = True
    """Record one optimal-fixture episode to a rerun recording (.rrd) and an mp4 (about 15 s more)."""
    render_backend: str = "cpu"
    """SAPIEN render backend of every env: "cpu" (Mesa lavapipe, no GPU needed) or "gpu"."""


@dataclass(frozen=True)
class ConditionResult:
    """Success of the probe in one condition."""

    condition: str
    """The card's condition name."""
    kwargs: dict
    """Its gym.make kwargs."""
    seeds: list[int]
    """Reset seeds, one episode each."""
    successes: list[bool]
    """Whether each episode reached success."""
    steps: list[int]
    """Control steps to the first success (the episode length where none)."""
    seconds: float
    """Wall time of the condition's episodes."""

    @property
    def rate(self) -> float:
        return float(np.mean(self.successes))


def run_condition(card: TaskCard, condition: str, seeds: list[int], render_backend: str = "cpu") -> ConditionResult:
    """The card's scripted probe over ``seeds`` in ``condition`` (one state-only CPU env, no rendering)."""
    kwargs = card.condition_kwargs(condition)
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend=render_backend,
                   max_episode_steps=card.max_episode_steps, **kwargs)
    try:
        policy = make_scripted_policy(card.scripted_probe, num_envs=1)
        t0 = time.perf_counter()
        out = run_scripted_episodes(env, policy, seeds, max_steps=card.max_episode_steps)
        seconds = time.perf_counter() - t0
    finally:
        env.close()
    return ConditionResult(condition, card.condition_kwargs(condition), [int(s) for s in seeds],
                           [bool(s) for s in out["success_once"]], [int(s) for s in out["steps"]], seconds)


def format_table(results: list[ConditionResult]) -> str:
    """One row per condition: successes, rate, its 95% Wilson interval, mean steps of the successful episodes."""
    rows = [f"{'condition':<12} {'fixture':<11} {'success':>14}  {'95% interval':^16}  {'steps to success':>16}"]
    for r in results:
        k, n = sum(r.successes), len(r.successes)
        lo, hi = wilson_interval(k, n)
        won = [s for s, ok in zip(r.steps, r.successes) if ok]
        steps = f"{np.mean(won):.0f}" if won else "-"
        rows.append(f"{r.condition:<12} {str(r.kwargs.get('fixture')):<11} {k:>3}/{n:<3} {100 * r.rate:5.1f}%  "
                    f"[{100 * lo:5.1f}%, {100 * hi:5.1f}%]  {steps:>16}")
    return "\n".join(rows)


def _write_json_atomic(path: Path, data) -> None:
    atomic_write_json(path, data)  # never replaces an existing result file


def run_demo(cfg: DemoConfig) -> dict:
    """Run the demo and print as it goes; returns what it wrote to ``results.json``."""
    t_start = time.perf_counter()
    if isinstance(cfg.episodes, bool) or not isinstance(cfg.episodes, int) or cfg.episodes <= 0:
        raise ValueError(f"episodes must be a positive integer, got {cfg.episodes!r}")
    card = resolve_task(cfg.task)
    if cfg.episodes > len(card.evaluation_seeds):
        raise ValueError(f"episodes={cfg.episodes} exceeds the {len(card.evaluation_seeds)} evaluation seeds of card {card.name!r}")
    seeds = list(card.evaluation_seeds[: cfg.episodes])
    out_dir = cfg.out_dir or default_outputs_dir() / "demo" / time.strftime("%Y%m%d-%H%M%S")
    if out_dir.exists():
        raise FileExistsError(f"output folder {out_dir} exists; choose a new one (--out-dir) so nothing is overwritten")
    check_out_dir(out_dir)  # before the episodes: a folder that cannot be made would lose their results
    check_render_backend(cfg.render_backend)

    print(f"fixture-bench demo: {card.env_id}, scripted probe {card.scripted_probe!r}, {len(seeds)} seeded episodes "
          f"per condition (seeds {seeds[0]}..{seeds[-1]}, {card.max_episode_steps} control steps at most)", flush=True)
    results = []
    for cond in REQUIRED_CONDITIONS:
        r = run_condition(card, cond, seeds, cfg.render_backend)
        print(f"  {cond:<11} {sum(r.successes):>3}/{len(seeds)} successes  ({r.seconds:.1f} s, "
              f"{r.seconds / len(seeds):.2f} s per episode)", flush=True)
        results.append(r)
    print()
    print(format_table(results))
    print()

    out_dir.mkdir(parents=True)
    summary = {
        "env_id": card.env_id,
        "card": card.source,
        "scripted_probe": card.scripted_probe,
        "max_episode_steps": card.max_episode_steps,
        "conditions": {r.condition: {"kwargs": r.kwargs, "success_rate": r.rate,
                                     "successes": int(sum(r.successes)), "episodes": len(r.seeds),
                                     "wilson_95": list(wilson_interval(int(sum(r.successes)), len(r.seeds))),
                                     "seeds": r.seeds, "success": r.successes, "steps": r.steps,
                                     "seconds": r.seconds} for r in results},
    }
    if cfg.record:
        opt = results[REQUIRED_CONDITIONS.index("optimal")]
        won = [s for s, ok in zip(opt.seeds, opt.successes) if ok]
        seed = won[0] if won else opt.seeds[0]
        why = "the first optimal-fixture seed that succeeded" if won else "no optimal-fixture episode succeeded: a failure"
        print(f"Recording one optimal-fixture episode: seed {seed} ({why}) ...", flush=True)
        kwargs = card.condition_kwargs("optimal")
        fixture = kwargs.pop("fixture")
        t0 = time.perf_counter()
        paths = record_episode(card.env_id, card.scripted_probe, fixture, seed, out_dir, env_kwargs=kwargs,
                               max_steps=card.max_episode_steps, render_backend=cfg.render_backend)
        expected = bool(won)
        agree = "as in the evaluation" if paths.success_once == expected else "UNLIKE the evaluation run of the same seed"
        print(f"  {'success' if paths.success_once else 'no success'} within {paths.steps} steps ({agree}; "
              f"{time.perf_counter() - t0:.1f} s)")
        summary["recording"] = {"seed": seed, "rrd": str(paths.rrd), "mp4": str(paths.mp4), "steps": paths.steps,
                                "success_once": paths.success_once, "success_at_end": paths.success_at_end}
    summary["seconds_total"] = time.perf_counter() - t_start
    results_path = out_dir / "results.json"
    _write_json_atomic(results_path, summary)

    print()
    print(f"Wrote to {out_dir}/:")
    print("  results.json: the table above, with each episode's seed and outcome")
    if cfg.record:
        print(f"  {paths.rrd.name}: rerun recording (the scene's meshes and poses, camera image, peg tip, hole")
        print("    estimate, true hole, field, task metrics, contact forces, joints, action, reward and success on a 'step' timeline)")
        print(f"  {paths.mp4.name}: video of the same episode (512x512, {paths.steps + 1} frames)")
        print()
        rerun = rerun_command()
        print(f"Open the recording:  {rerun} {paths.rrd}")
        print(f"  (the viewer needs a display; without one: {rerun} --web-viewer {paths.rrd}")
        print("   and open the address it prints in a browser)")
    print(f"Done in {summary['seconds_total']:.0f} s.")
    return summary


def main(argv: list[str] | None = None) -> int:
    import tyro

    from fixture_bench.harness.train import exit_status

    from fixture_bench.cards import renamed_task_flags

    prog = Path(sys.argv[0]).name
    cfg = tyro.cli(DemoConfig, args=renamed_task_flags(sys.argv[1:] if argv is None else argv, prog), prog=prog)
    return exit_status("fixture-bench demo", run_demo, cfg)


if __name__ == "__main__":
    raise SystemExit(main())
