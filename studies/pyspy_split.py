"""Where a SAC training run's time goes, from a py-spy raw profile: the share of samples under each source line of
``train()`` and of ``update()`` in ``fixture_bench/learners/sac.py`` (inclusive: a line's share counts everything it
calls), each with its source text at the commit the profile ran.

    py-spy record -r 50 -f raw -o /tmp/prof.txt -- python -m fixture_bench.cli train --task peg_insertion \\
        --learner sac --condition optimal --seed 0 --training-steps 4000 --no-evaluate --runs-dir /tmp/runs
    python studies/pyspy_split.py /tmp/prof.txt --commit 5ed3ca9 --json-out leaderboards/experiments/<name>.json
"""

from __future__ import annotations

import collections
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import tyro

REPO = Path(__file__).resolve().parents[1]


@dataclass
class SplitConfig:
    profile: tyro.conf.Positional[Path]
    """py-spy's ``-f raw`` output (collapsed stacks, one ``frame;frame;... count`` a line)."""
    commit: str = "HEAD"
    """The commit whose sac.py the profiled run ran (for the lines' source text)."""
    json_out: Optional[Path] = None
    """Write the split as a study record (never overwrites)."""
    min_percent: float = 0.3
    """Lines under this share are summed into one ``other`` row per function."""


def split(lines: list[str], min_percent: float) -> tuple[int, dict[str, dict[int, int]]]:
    """Total samples and, for ``train`` and ``update`` of sac.py, samples per line of the outermost such frame."""
    total, per = 0, {"train": collections.Counter(), "update": collections.Counter()}
    for line in lines:
        if not line.strip():
            continue
        stack, n = line.rstrip().rsplit(" ", 1)
        total += int(n)
        for fn in per:
            for frame in stack.split(";"):
                if frame.startswith(f"{fn} (") and "learners/sac.py:" in frame:
                    per[fn][int(frame.rsplit(":", 1)[1].rstrip(")"))] += int(n)
                    break
    return total, per


def main(cfg: SplitConfig) -> list[dict]:
    rec = None
    if cfg.json_out is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from study_json import StudyRecord

        rec = StudyRecord.start("pyspy_split", sys.argv, cfg.json_out)
    if not cfg.profile.is_file():
        raise ValueError(f"profile={str(cfg.profile)!r} is not a file (py-spy record -f raw output)")
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{cfg.commit}:fixture_bench/learners/sac.py"], check=True,
                         capture_output=True, text=True).stdout.splitlines()
    total, per = split(cfg.profile.read_text().splitlines(), cfg.min_percent)
    if total == 0:
        raise ValueError(f"{cfg.profile} holds no samples")
    rows = []
    for fn, counts in per.items():
        other = 0
        for ln in sorted(counts):
            pct = 100 * counts[ln] / total
            if pct < cfg.min_percent:
                other += counts[ln]
                continue
            rows.append({"function": fn, "line": ln, "source": src[ln - 1].strip(), "percent": round(pct, 2),
                         "profiled_commit": cfg.commit})
        rows.append({"function": fn, "line": None, "source": f"other lines (each < {cfg.min_percent}%)",
                     "percent": round(100 * other / total, 2)})
        rows.append({"function": fn, "line": None, "source": "whole function",
                     "percent": round(100 * sum(counts.values()) / total, 2)})
    print(f"{total} samples")
    for r in rows:
        print(f"{r['percent']:6.2f}%  {r['function']:<7} {str(r['line'] or ''):>4}  {r['source'][:90]}")
    if rec is not None:
        for r in rows:
            r["samples_total"] = total
        print(f"wrote {rec.write(rows)}")
    return rows


if __name__ == "__main__":
    main(tyro.cli(SplitConfig))
