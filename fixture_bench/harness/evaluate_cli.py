"""``fixture-bench evaluate``: see ``fixture_bench.harness.train``."""

from __future__ import annotations

import tyro

from fixture_bench.harness.train import EvaluateConfig, evaluate_main, report_errors


def main(cfg: EvaluateConfig) -> dict | int:
    return report_errors("fixture-bench evaluate", evaluate_main, cfg)


if __name__ == "__main__":
    out = main(tyro.cli(EvaluateConfig))
    raise SystemExit(out if isinstance(out, int) else 0)
