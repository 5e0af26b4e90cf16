"""The funnel evidence: does the fixture actually funnel the uncertainty?

Runs, over seeded episodes at the task's default noise, the scripted wall probe under no, suboptimal, optimal
and blocking fixture, and every no-fixture search we wrote (press-and-slide, wiggle, spiral, a plain descent
onto the estimate), plus the descent with the optimal wall (the wall must not obstruct it). Writes a result
file to ``leaderboards/results/funnel/`` and regenerates ``leaderboards/funnel.md`` (and, with ``--readme``,
the table in README.md between its ``funnel-table`` markers) from all result files.

    python -m fixture_bench.evidence                 # 40 seeds, ~4 min on 2 CPU cores
    python -m fixture_bench.evidence --seeds 20 --no-readme
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import gymnasium as gym
import tyro
from mani_skill.utils.registration import REGISTERED_ENVS

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench import leaderboard_io as lio
from fixture_bench.scripted import PEG_POLICIES, run_scripted_episodes

SCHEMA = "fixture_bench.funnel/1"
PROBE = "wall_probe"
SEARCHES = ("press_line", "press_line_jiggle", "press_wiggle", "press_spiral", "descend")
PROBE_MODES = ("none", "suboptimal", "optimal", "blocking")
README_BEGIN = "<!-- funnel-table -->"
README_END = "<!-- /funnel-table -->"
TARGETS = {"probe_optimal_min": 0.80, "probe_none_max": 0.15, "probe_blocking_max": 0.0, "best_search_none_max": 0.30,
           "probe_minus_best_search_min": 0.40}
"""The issue's targets for the peg task at its default noise."""


@dataclass
class EvidenceConfig:
    """Funnel evidence for FixturePegInsertion-v1 (the scripted probes exist for the peg task)."""

    env_id: str = "FixturePegInsertion-v1"
    """Registered task ID."""
    seeds: int = 40
    """Episodes per condition (seeds first_seed, first_seed + 1, ...)."""
    first_seed: int = 1000
    """First episode seed."""
    searches: tuple[str, ...] = SEARCHES
    """No-fixture searches to run beside the probe (names in ``fixture_bench.scripted.PEG_POLICIES``)."""
    results_dir: Path = lio.REPO_ROOT / "leaderboards" / "results" / "funnel"
    """Where result files go (one new file per run; none is ever replaced)."""
    leaderboard: Path = lio.REPO_ROOT / "leaderboards" / "funnel.md"
    """The generated table."""
    readme: bool = True
    """Also regenerate the table in README.md between its funnel-table markers."""
    render_only: bool = False
    """Run nothing: regenerate the table(s) from the existing result files."""
    env_kwargs_json: str = "{}"
    """Extra ``gym.make`` kwargs as JSON, e.g. '{"task_config": {"clearance_m": 0.0005}}' (a physics variant)."""


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate k/n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def physics_parameters(env) -> dict:
    """The parameters that decide whether the wall funnels (they go in the table)."""
    base = env.unwrapped
    c, u = base.cfg, base.uncertainty
    return {
        "radial_clearance_mm": c.clearance_m * 1000,
        "chamfer_mm": c.chamfer_m * 1000,
        "wall_height_mm": c.wall_height_m * 1000,
        "sigma_along_mm": u.sigma_along_m * 1000,
        "sigma_across_mm": u.sigma_across_m * 1000,
        "sigma_vertical_mm": u.sigma_vertical_m * 1000,
        "fingers_along_approach": c.fingers_along_approach,
        "gripper_stiffness": base.agent.gripper_stiffness,
        "ee_action_limit_mm": float(base.agent.controller.controllers["arm"].config.pos_upper) * 1000,
        "peg_friction": c.peg_friction,
        "top_friction": c.top_friction,
        "bore_friction": c.bore_friction,
        "sim_freq_hz": c.sim_freq,
        "control_freq_hz": c.control_freq,
        "solver_position_iterations": c.solver_position_iterations,
        # ManiSkill applies its own time limit, so gymnasium's spec holds None; its registry has the length
        "max_episode_steps": REGISTERED_ENVS[env.unwrapped.spec.id].max_episode_steps,
    }


def run_conditions(cfg: EvidenceConfig) -> tuple[list[dict], dict]:
    for name in cfg.searches:
        if name not in PEG_POLICIES or name == PROBE:
            raise ValueError(f"unknown no-fixture search {name!r}; allowed: {', '.join(k for k in PEG_POLICIES if k != PROBE)}")
    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    try:
        extra = json.loads(cfg.env_kwargs_json)
    except json.JSONDecodeError as e:
        raise ValueError(f"env_kwargs_json is not JSON: {cfg.env_kwargs_json!r} ({e})") from e
    if not isinstance(extra, dict):
        raise ValueError(f"env_kwargs_json must be a JSON object, got {cfg.env_kwargs_json!r}")
    env = gym.make(cfg.env_id, fixture="optimal", obs_mode="state_dict", sim_backend="physx_cpu", render_backend="cpu", **extra)
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))
    plan = [(PROBE, m) for m in PROBE_MODES] + [(s, "none") for s in cfg.searches]
    if "descend" in cfg.searches:
        plan.append(("descend", "optimal"))
    rows = []
    for policy_name, mode in plan:
        policy = PEG_POLICIES[policy_name](num_envs=1)
        t0 = time.perf_counter()
        r = run_scripted_episodes(env, policy, seeds, fixture=mode)
        k = int(r["success_once"].sum())
        lo, hi = wilson_interval(k, len(seeds))
        rows.append({
            "policy": policy_name, "fixture": mode, "episodes": len(seeds), "successes": k,
            "success_rate": k / len(seeds), "ci95": [lo, hi],
            "success_at_end_rate": float(r["success_at_end"].mean()),
            "mean_steps_to_success": float(r["steps"][r["success_once"]].mean()) if k else None,
            "per_seed_success": r["success_once"].astype(int).tolist(),
            "wall_time_s": time.perf_counter() - t0,
        })
        print(f"  {policy_name:13s} fixture={mode:10s} {k:3d}/{len(seeds)} = {k / len(seeds):.2f}  "
              f"(95% CI {lo:.2f}-{hi:.2f}, {rows[-1]['wall_time_s']:.0f} s)", flush=True)
    params = physics_parameters(env)
    env.close()
    return rows, params


def summarize(rows: list[dict]) -> dict:
    rate = {(r["policy"], r["fixture"]): r["success_rate"] for r in rows}
    searches = {p: v for (p, f), v in rate.items() if f == "none" and p != PROBE}
    best = max(searches, key=searches.get) if searches else None
    s = {
        "probe_optimal": rate.get((PROBE, "optimal")),
        "probe_suboptimal": rate.get((PROBE, "suboptimal")),
        "probe_none": rate.get((PROBE, "none")),
        "probe_blocking": rate.get((PROBE, "blocking")),
        "best_search": best,
        "best_search_none": searches.get(best) if best else None,
    }
    s["probe_minus_best_search"] = (s["probe_optimal"] - s["best_search_none"]) if best else None
    checks = {
        "probe_optimal_min": s["probe_optimal"] >= TARGETS["probe_optimal_min"],
        "probe_none_max": s["probe_none"] <= TARGETS["probe_none_max"],
        "probe_blocking_max": s["probe_blocking"] <= TARGETS["probe_blocking_max"],
    }
    if best:
        checks["best_search_none_max"] = s["best_search_none"] <= TARGETS["best_search_none_max"]
        checks["probe_minus_best_search_min"] = s["probe_minus_best_search"] >= TARGETS["probe_minus_best_search_min"]
    s["targets"] = TARGETS
    s["meets_target"] = checks
    return s


def load_funnel_results(results_dir: Path) -> list[tuple[Path, dict]]:
    out = []
    for p in sorted(Path(results_dir).glob("*.json")):
        obj = json.loads(p.read_text())
        if obj.get("schema") != SCHEMA:
            raise ValueError(f"{p}: schema {obj.get('schema')!r}, expected {SCHEMA!r}")
        out.append((p, obj))
    return out


def render_table(result: dict, source: Path) -> str:
    """The README/leaderboard table of one result: success rates and the parameters that make the difference."""
    rows = []
    for r in result["conditions"]:
        lo, hi = r["ci95"]
        rows.append([f"`{r['policy']}`", r["fixture"], f"{r['successes']}/{r['episodes']}", f"{r['success_rate']:.2f}",
                     f"{lo:.2f}–{hi:.2f}"])
    table = lio.markdown_table(["policy", "fixture", "successes", "rate", "95% CI"], rows)
    p = result["physics"]
    params = ", ".join(f"{k} = {v}" for k, v in p.items())
    s = result["summary"]
    met = ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in s["meets_target"].items())
    m = result["machine"]
    git = m.get("git") or {}
    return (
        f"{table}\n\n"
        f"Seeds {result['config']['first_seed']}–{result['config']['first_seed'] + result['config']['seeds'] - 1}, "
        f"{result['env_id']}, commit {git.get('commit', '?')[:10]}{' (dirty)' if git.get('dirty') else ''}, "
        f"{m.get('cpu_model')}, {result['wall_time_s']:.0f} s; file `{source.relative_to(lio.REPO_ROOT) if source.is_relative_to(lio.REPO_ROOT) else source}`.\n\n"
        f"Parameters: {params}.\n\n"
        f"Probe (optimal) − best no-fixture search (`{s['best_search']}`) = {s['probe_minus_best_search']:.2f}. "
        f"Targets met: {met}.\n"
    )


def regenerate(cfg: EvidenceConfig) -> str:
    results = load_funnel_results(cfg.results_dir)
    if not results:
        raise FileNotFoundError(f"no funnel results in {cfg.results_dir}; run python -m fixture_bench.evidence")
    path, latest = results[-1]
    body = render_table(latest, path)
    history = lio.markdown_table(
        ["result file", "commit", "probe optimal", "probe none", "best search (none)", "gap"],
        [[f"`{p.name}`", (o["machine"].get("git") or {}).get("commit", "?")[:10], f"{o['summary']['probe_optimal']:.2f}",
          f"{o['summary']['probe_none']:.2f}", f"{o['summary']['best_search']} {o['summary']['best_search_none']:.2f}",
          f"{o['summary']['probe_minus_best_search']:.2f}"] for p, o in results],
    )
    md = ("<!-- generated by `python -m fixture_bench.evidence` from leaderboards/results/funnel/*.json; do not edit -->\n"
          "# Funnel evidence: scripted probe vs the strongest no-fixture searches\n\n"
          f"## Latest run\n\n{body}\n## All runs\n\n{history}\n")
    # the markdown is a generated view of the result files: it is replaced; result files never are
    lio.atomic_write_text(cfg.leaderboard, md, overwrite=True)
    if cfg.readme:
        readme = lio.REPO_ROOT / "README.md"
        text = readme.read_text()
        if README_BEGIN not in text or README_END not in text:
            raise ValueError(f"README.md lacks the markers {README_BEGIN} ... {README_END}")
        head, rest = text.split(README_BEGIN, 1)
        _, tail = rest.split(README_END, 1)
        lio.atomic_write_text(readme, f"{head}{README_BEGIN}\n{body}{README_END}{tail}", overwrite=True)
    return md


def main(cfg: Optional[EvidenceConfig] = None) -> dict:
    cfg = cfg or tyro.cli(EvidenceConfig)
    if cfg.render_only:
        print(regenerate(cfg))
        return {}
    t0 = time.perf_counter()
    print(f"funnel evidence: {cfg.env_id}, {cfg.seeds} seeds from {cfg.first_seed}", flush=True)
    rows, params = run_conditions(cfg)
    machine = lio.describe_machine()
    result = {
        "schema": SCHEMA, "kind": "funnel", "env_id": cfg.env_id, "date_utc": lio.utc_timestamp(),
        "wall_time_s": time.perf_counter() - t0,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
        "command": "python -m fixture_bench.evidence" + ("" if cfg.seeds == 40 else f" --seeds {cfg.seeds}")
        + ("" if cfg.env_kwargs_json == "{}" else f" --env-kwargs-json '{cfg.env_kwargs_json}'"),
        "machine": machine, "physics": params, "conditions": rows, "summary": summarize(rows),
    }
    path = lio.write_result(cfg.results_dir, lio.host_kind(machine), result)
    regenerate(cfg)
    s = result["summary"]
    print(f"wrote {path}\nprobe optimal {s['probe_optimal']:.2f}, none {s['probe_none']:.2f}, blocking "
          f"{s['probe_blocking']:.2f}, suboptimal {s['probe_suboptimal']:.2f}; best no-fixture search "
          f"{s['best_search']} {s['best_search_none']:.2f}; gap {s['probe_minus_best_search']:.2f}")
    return result


if __name__ == "__main__":
    main()
