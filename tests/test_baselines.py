"""The baselines as users run them (``baselines/*.py``), end to end on a tiny budget: each writes the result files
of its fixture condition, and a second sitting skips what exists instead of redoing or overwriting it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fixture_bench.results.store import validate_harness_result as validate_result

pytestmark = pytest.mark.timeout(400)
REPO = Path(__file__).resolve().parents[1]



def _baseline(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "baselines" / script), *args], capture_output=True, text=True,
                          timeout=360, cwd=REPO)


@pytest.mark.parametrize("condition, learners", [("none", ["probe"]), ("suboptimal", ["probe"]), ("optimal", ["probe", "sac"])],
                         ids=["none", "suboptimal", "optimal"])
def test_baseline_script_writes_its_condition_and_skips_it_the_second_time(condition, learners, tmp_path, tiny_peg_card):
    res, runs = tmp_path / "results", tmp_path / "runs"
    args = ["--task", str(tiny_peg_card), "--learners", *learners, "--profile", "tiny", "--eval-num-envs", "1",
            "--results-dir", str(res), "--runs-dir", str(runs), "--training-steps", "200",
            "--checkpoint-interval-steps", "100"]
    first = _baseline(f"{condition}.py", *args)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-3000:]
    want = {f"{learner}__{condition}__tiny__seed0.json" for learner in learners}
    assert {p.name for p in (res / "peg_insertion").iterdir()} == want
    for name in want:
        r = json.loads((res / "peg_insertion" / name).read_text())
        validate_result(r, name)
        assert r["condition"] == condition and r["profile"] == "tiny" and r["final"]["episodes"] == 2
    if "sac" in learners:
        r = json.loads((res / "peg_insertion" / f"sac__{condition}__tiny__seed0.json").read_text())
        assert [row["step"] for row in r["curve"]] == [100, 200] and r["env_steps"] == 200 and not r["finished"]
        assert sorted(r["cross_evaluation"]) == ["none", "suboptimal"]  # the optimal fixture's policies cross over
    before = {p.name: p.read_bytes() for p in (res / "peg_insertion").iterdir()}

    again = _baseline(f"{condition}.py", *args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("exists; skipped") == len(want)
    assert {p.name: p.read_bytes() for p in (res / "peg_insertion").iterdir()} == before


def test_learned_baseline_needs_a_qnet_and_writes_the_learned_condition(tmp_path, tiny_peg_card):
    from fixture_bench.outer.qnet import QNet
    from fixture_bench.vector.single_env import make_single_env

    env = make_single_env("FixturePegInsertion-v2", obs_mode="state", fixture="none", fixture_frame="table")
    space = env.unwrapped.fixture_spec.pose_space("table")
    env.close()
    qnet = QNet(np.asarray(space.low), np.asarray(space.high), seed=0).save(tmp_path / "qnet.pt")
    res = tmp_path / "results"
    common = ["--task", str(tiny_peg_card), "--learners", "probe", "--profile", "tiny", "--eval-num-envs", "1",
              "--results-dir", str(res), "--runs-dir", str(tmp_path / "runs")]
    missing = _baseline("learned.py", *common)
    assert missing.returncode != 0 and "--qnet" in missing.stderr
    done = _baseline("learned.py", *common, "--qnet", str(qnet))
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    r = json.loads((res / "peg_insertion" / "probe__learned__tiny__seed0.json").read_text())
    assert r["condition"] == "learned" and r["training"]["placement"]["qnet_sha256"]
    assert len(r["curve"][-1]["episode_final_placement_feasible"]) == 2
    dense = _baseline("learned.py", *common, "--qnet", str(qnet), "--reward-mode", "dense")
    assert dense.returncode != 0 and "sparse track" in dense.stderr
