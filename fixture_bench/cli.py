"""``fixture-bench``: one command in front of the package's entry points.

Each subcommand is a module of the package with a ``main``: either ``main()``, which parses ``sys.argv``
itself (tyro or argparse), or ``main(cfg)`` taking one dataclass config, which this parses with tyro. Either
way ``fixture-bench bench --help`` and ``python -m fixture_bench.benchmarks.throughput --help`` show the same options. The
module is imported only when its subcommand runs (the package's own import, which registers the tasks, loads
ManiSkill and torch for every subcommand: ~5 s).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
import typing

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("fixture_bench.benchmarks.demo", "run the scripted probe without, with a suboptimal and with an optimal fixture; record one episode"),
    "bench": ("fixture_bench.benchmarks.throughput", "control steps per second against ManiSkill's PegInsertionSide-v1"),
    "record": ("fixture_bench.harness.record", "record evaluation episodes (scripted or a checkpoint) to rerun recordings (.rrd) and mp4s"),
    "evidence": ("fixture_bench.benchmarks.funnel", "the funnel-effect evidence: fixture probe against the best no-fixture searches"),
    "robustness": ("fixture_bench.benchmarks.robustness", "random-action episodes across fixture modes: NaNs, escapes, errors, memory"),
    "cards": ("fixture_bench.cards", "list, show and check the task cards (tasks/*.toml)"),
    "train": ("fixture_bench.harness.train", "train SAC or PPO under a task card's protocol, then evaluate its checkpoints into a result file"),
    "evaluate": ("fixture_bench.harness.evaluate_cli", "evaluate a training run's checkpoints, the scripted probe, or an outside method's checkpoints (--policy) into a result file"),
    "leaderboard": ("fixture_bench.harness.leaderboard", "regenerate leaderboards/README.md, <task>.json and the figures from the result files"),
    "demos": ("fixture_bench.harness.demos", "the scripted probe's successful episodes as ManiSkill trajectories (.h5 + .json)"),
    "removal": ("fixture_bench.harness.removal", "the fixture-removal curriculum: continue a run trained with the optimal fixture while the fixture retreats"),
    "outer": ("fixture_bench.outer.driver", "the outer loop: fixture pose per context by Q-guided Smoothed Zooming, inner loop per round"),
    "baseline": ("fixture_bench.harness.baseline", "one fixture condition (none, suboptimal, optimal, learned) of a card: every learner and training seed, skipping results that exist"),
    "tables": ("fixture_bench.results.tables", "regenerate the throughput or robustness table from its result files"),
    "bandits": ("fixture_bench.benchmarks.bandit_regret", "the bandits' regret benchmark: Smoothed Zooming against the reference bandits"),
    "learned": ("fixture_bench.outer.placement", "the learned-fixture baseline: the probe, or SAC / PPO trained, with the fixture where a fitted Q_w + CEM places it, per episode"),
}
PROG = "fixture-bench"

TASK_SUBCOMMANDS = ("demo", "bench", "record", "evidence", "robustness", "train", "evaluate", "demos", "removal",
                    "outer", "learned", "baseline")
"""The subcommands whose ``--task`` takes a card name, a card path or an env ID."""


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = [f"usage: {PROG} {{{','.join(SUBCOMMANDS)}}} [ARGS...]", "",
             "Fixture-scaffolded robot skill learning on ManiSkill3 (Shao, Migimatsu, Bohg, ICRA 2020).", "",
             "subcommands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += ["", f"'{PROG} SUBCOMMAND --help' shows a subcommand's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    if args[0] == "--version":
        from importlib.metadata import version

        print(f"{PROG} {version('fixture-bench')}")
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"{PROG}: unknown subcommand {name!r}; allowed: {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    if name == "baseline":
        return _run(None, name, rest)
    module_name = SUBCOMMANDS[name][0]
    if importlib.util.find_spec(module_name) is None:
        print(f"{PROG} {name}: the module {module_name} is not part of this installation", file=sys.stderr)
        return 2
    module = importlib.import_module(module_name)
    from fixture_bench.vector.vec_env import freeze_imports_out_of_gc

    freeze_imports_out_of_gc()
    return _run(module, name, rest)


def _run(module, name: str, rest: list[str]) -> int:
    """:func:`_call_main`; Ctrl-C is one line and exit status 130, not a traceback (``train``'s own line also gives
    the ``--resume`` command)."""
    try:
        return _baseline(rest) if name == "baseline" else _call_main(module, name, rest)
    except KeyboardInterrupt:
        print(f"{PROG} {name}: interrupted", file=sys.stderr, flush=True)
        return 130


BASELINE_CONDITIONS = ("none", "suboptimal", "optimal", "learned")
"""The conditions ``fixture-bench baseline`` runs (``baselines/<condition>.py`` call it)."""


def _baseline(rest: list[str]) -> int:
    """``fixture-bench baseline CONDITION [OPTIONS]``: the card's fixed conditions through the harness; ``learned``
    (the fixture where a fitted Q_w + CEM places it) through the outer loop's placement."""
    prog = f"{PROG} baseline"
    if not rest or rest[0] in ("-h", "--help"):
        print(f"usage: {prog} {{{','.join(BASELINE_CONDITIONS)}}} [OPTIONS]\n\n'{prog} CONDITION --help' shows its options.")
        if not rest:
            return 2
        raise SystemExit(0)  # as argparse's and tyro's --help do
    condition, args = rest[0], rest[1:]
    if condition not in BASELINE_CONDITIONS:
        print(f"{prog}: unknown condition {condition!r}; allowed: {', '.join(BASELINE_CONDITIONS)}", file=sys.stderr)
        return 2
    import functools

    import tyro

    from fixture_bench.cards import renamed_task_flags
    from fixture_bench.harness.train import exit_status

    if condition == "learned":
        from fixture_bench.outer.placement import LearnedBaselineConfig as config_type, run_learned_baseline as run
    else:
        from fixture_bench.harness.baseline import BaselineConfig as config_type, run_baseline

        run = functools.partial(run_baseline, condition)
    prog = f"{prog} {condition}"
    return exit_status(prog, run, tyro.cli(config_type, args=renamed_task_flags(args, prog), prog=prog))


def _call_main(module, name: str, rest: list[str]) -> int:
    """Call ``module.main``: either ``main()`` parsing ``sys.argv`` itself, or ``main(cfg)`` taking one
    dataclass config, which is parsed here with tyro (the ``python -m`` block of such a module does the same)."""
    main_fn = getattr(module, "main", None)
    if main_fn is None:
        raise RuntimeError(f"{module.__name__} has no main() for '{PROG} {name}'")
    prog = f"{PROG} {name}"
    if name in TASK_SUBCOMMANDS:
        from fixture_bench.cards import renamed_task_flags

        rest = renamed_task_flags(rest, prog)
    required = [p for p in inspect.signature(main_fn).parameters.values()
                if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if len(required) == 1:
        import tyro

        config_type = typing.get_type_hints(main_fn).get(required[0].name)
        if config_type is None:
            raise RuntimeError(f"{module.__name__}.main({required[0].name}) has no config type annotation for tyro")
        try:
            code = main_fn(tyro.cli(config_type, args=rest, prog=prog))
        except (ValueError, FileExistsError) as e:
            # a bad input (or an existing result file) is one line naming it, not a traceback
            print(f"{prog}: {e}", file=sys.stderr)
            return 2
    elif not required:
        saved = sys.argv
        sys.argv = [prog, *rest]
        try:
            code = main_fn()
        except (ValueError, FileExistsError) as e:
            # a config rejected while main() parses it (its __post_init__) is one line too
            print(f"{prog}: {e}", file=sys.stderr)
            return 2
        finally:
            sys.argv = saved
    else:
        raise RuntimeError(f"{module.__name__}.main takes {len(required)} arguments; '{PROG} {name}' supports none or one config")
    # A main() that returns its results (a dict) has succeeded; one that returns an int gives the exit status.
    return code if isinstance(code, int) and not isinstance(code, bool) else 0

if __name__ == "__main__":
    raise SystemExit(main())
