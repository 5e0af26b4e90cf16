"""The JSON record a study script writes with ``--json-out``: the command, the commit (taken when the study starts,
so later edits to the checkout do not change it), the date, the machine and the study's rows.

    from study_json import StudyRecord
    rec = StudyRecord.start("shallow_depth_sweep", sys.argv, path)   # before any simulation; refuses an existing path
    ...
    rec.write(rows)
"""

from __future__ import annotations

import datetime as _dt
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path

from fixture_bench.io import atomic_write_json
from fixture_bench.results.provenance import describe_machine


@dataclass
class StudyRecord:
    study: str
    command: str
    machine: dict
    date_utc: str
    path: Path
    t0: float = field(default_factory=time.monotonic)

    @classmethod
    def start(cls, study: str, argv: list[str], path: Path | str) -> "StudyRecord":
        path = Path(path)
        if path.exists():
            raise ValueError(f"--json-out {path} already exists; result files are never overwritten: pick a new name")
        # describe_machine includes the git state: read it now, when the code that runs is the code checked out.
        return cls(study=study, command="python " + " ".join(shlex.quote(a) for a in argv), machine=describe_machine(),
                   date_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), path=path)

    def write(self, rows: list[dict]) -> Path:
        if not rows:
            raise ValueError(f"study {self.study!r} has no rows to write to {self.path}")
        git = self.machine.get("git", {})
        return atomic_write_json(self.path, {
            "schema": "fixture_bench.study/1", "study": self.study, "command": self.command,
            "date_utc": self.date_utc, "wall_time_s": round(time.monotonic() - self.t0, 1),
            "commit": git.get("commit"), "dirty": git.get("dirty"), "machine": self.machine, "rows": rows,
        })
