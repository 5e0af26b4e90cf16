"""A plain (non-editable) install works and writes only below the folder it runs from: the package installed with
``pip install --no-deps --target`` (its dependencies from this environment), then ``fixture-bench demo`` and
``fixture-bench evaluate --learner probe`` run from an empty folder; the task card comes from the installed package
data, and nothing lands in the checkout (``git status --ignored`` unchanged)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.timeout(900), pytest.mark.slow]


def _checkout_state() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--ignored", "--untracked-files=all"], cwd=REPO,
                          capture_output=True, text=True, check=True).stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    target = tmp_path_factory.mktemp("site")
    build = tmp_path_factory.mktemp("build")
    # a copy of what the build reads (the build's own folders, build/ and *.egg-info, must not land in the checkout);
    # git's files only, so caches and run folders stay behind
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--",
                            "pyproject.toml", "setup.py", "README.md", "fixture_bench", "tasks"], cwd=REPO,
                           capture_output=True, check=True).stdout.split(b"\0")
    for f in filter(None, files):
        src, dst = REPO / f.decode(), build / f.decode()
        if src.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(src.read_bytes())
    p = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                        "--quiet", "--target", str(target), str(build)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (target / "fixture_bench" / "task_cards" / "peg_insertion.toml").is_file()
    return target


def _run(installed: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(installed)}
    env.pop("FIXTURE_BENCH_HOME", None)
    return subprocess.run([sys.executable, "-c", "import sys; from fixture_bench.cli import main; sys.exit(main())", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_the_installed_package_is_the_one_imported(installed, tmp_path):
    p = _run(installed, tmp_path, "--version")
    assert p.returncode == 0, p.stderr
    env = {**os.environ, "PYTHONPATH": str(installed)}
    where = subprocess.run([sys.executable, "-c", "import fixture_bench; print(fixture_bench.__file__)"], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=120)
    assert Path(where.stdout.strip()).is_relative_to(installed), where.stdout + where.stderr


def test_demo_and_probe_evaluation_write_only_below_the_working_folder(installed, tmp_path):
    before = _checkout_state()
    work = tmp_path / "empty"
    work.mkdir()
    p = _run(installed, work, "demo", "--episodes", "2")
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    (demo,) = (work / "outputs" / "demo").iterdir()
    assert (demo / "results.json").is_file() and list(demo.glob("*.rrd"))
    p = _run(installed, work, "evaluate", "--learner", "probe", "--task", "peg_insertion", "--condition", "optimal",
             "--profile", "quick", "--eval-num-envs", "2")
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    row = work / "leaderboards" / "results" / "peg_insertion" / "probe__optimal__quick__seed0.json"
    obj = json.loads(row.read_text())
    assert obj["learner"] == "probe" and obj["final"]["episodes"] == 20
    assert Path(obj["provenance"]["card"]).is_relative_to(installed)  # the card shipped as package data
    assert sorted(q.name for q in work.iterdir()) == ["leaderboards", "outputs"]
    assert _checkout_state() == before
