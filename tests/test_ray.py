"""The Ray path against a real local cluster (one per module, bound to 127.0.0.1, shut down at the end): 4 outer
rounds through ``--ray-address`` give the same R^f as a local worker process for the same seeds, and
``baselines/reproduce.py --ray-address`` writes the same result files, with the same provenance, as its local
runs. Without the ``distributed`` extra the cluster tests skip, saying so; the bad inputs run regardless."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from fixture_bench.outer.driver import OuterConfig, read_rounds

pytestmark = pytest.mark.timeout(120)
PY = sys.executable
REPO = Path(__file__).resolve().parents[1]
NO_RAY = "Ray is not installed: pip install 'fixture-bench[distributed]' to run the Ray cluster tests"
TOKEN = secrets.token_hex(16)


def _env() -> dict:
    # the workers import this checkout's package, as the driver does; Ray's single-machine mode keeps every
    # address on 127.0.0.1 (on Linux it would swap 127.0.0.1 for the machine's outward address); the cluster and
    # its clients share this module's token, not the user's ~/.ray/auth_token
    return {**os.environ, "OMP_NUM_THREADS": "1", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN": TOKEN,
            "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_address():
    pytest.importorskip("ray", reason=NO_RAY)
    ray_cli = Path(PY).with_name("ray")
    # a short folder: Ray's socket paths must stay under the OS's 107-character limit
    tmp = tempfile.mkdtemp(prefix="fbray", dir="/tmp")
    address = f"127.0.0.1:{_free_port()}"
    # --block keeps the head in this one process: terminating it stops exactly this cluster (`ray stop` would stop
    # every Ray process of the machine); the workers inherit _env()
    head = subprocess.Popen([str(ray_cli), "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
                             "--port", address.split(":")[1], "--ray-client-server-port", str(_free_port()),
                             "--num-cpus", "2", "--include-dashboard", "false", "--temp-dir", tmp, "--disable-usage-stats"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        deadline = time.time() + 40
        while True:
            assert head.poll() is None, f"ray start --head ended: {head.stderr.read()[-2000:]}"
            assert time.time() < deadline, "the local Ray head did not open its port within 40 s"
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", int(address.split(":")[1]))) == 0:
                    break
            time.sleep(0.2)
        yield address
    finally:
        head.terminate()
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
        shutil.rmtree(tmp, ignore_errors=True)


def _outer(lb: Path, run_dir: Path, *extra: str) -> list[str]:
    return [PY, "-m", "fixture_bench.cli", "outer", "--task", "peg_insertion", "--inner", "probe", "--rounds", "4",
            "--episodes-per-round", "1", "--refit-every", "2", "--fit-epochs", "5", "--train-layout-count", "3",
            "--leaderboards-dir", str(lb), "--run-dir", str(run_dir), "--no-qmap", *extra]


def _both(cmds: dict[str, list[str]]) -> dict[str, subprocess.CompletedProcess]:
    """The local and the Ray run side by side (the machine's 2 cores: one each)."""
    procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=REPO)
             for k, c in cmds.items()}
    out = {}
    try:
        for k, p in procs.items():
            so, se = p.communicate(timeout=100)
            out[k] = subprocess.CompletedProcess(p.args, p.returncode, so, se)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for k, r in out.items():
        assert r.returncode == 0, f"{k}: {r.stdout[-1500:]}{r.stderr[-3000:]}"
    return out


def test_outer_rounds_on_ray_match_local_processes(ray_address, tmp_path):
    lb = tmp_path / "lb"
    lb.mkdir()
    # one round in flight each: asked and told in the same order (a spawned worker process, like a Ray worker)
    _both({"local": _outer(lb, lb / "local", "--workers", "1"), "ray": _outer(lb, lb / "ray", "--workers", "1",
                                                                              "--ray-address", ray_address)})
    local, on_ray = (sorted(read_rounds(lb / k / "rounds.jsonl"), key=lambda r: r["round"]) for k in ("local", "ray"))
    assert [r["round"] for r in on_ray] == [0, 1, 2, 3]
    for a, b in zip(local, on_ray):
        assert (a["layout_seed"], a["pose"], a["ran"]) == (b["layout_seed"], b["pose"], b["ran"]), a["round"]
        assert a["reward"] == b["reward"], f"round {a['round']}: R^f {a['reward']} locally, {b['reward']} on Ray"
    res = json.loads((lb / "ray" / "result.json").read_text())
    assert res["config"]["ray_address"] == ray_address and res["summary"]["rounds"] == 4



def _reproduce(card: Path, out: Path, *extra: str) -> list[str]:
    return [PY, str(REPO / "baselines" / "reproduce.py"), "--tasks", str(card), "--conditions", "optimal",
            "--learners", "probe", "--profile", "tiny", "--eval-num-envs", "1", "--results-dir", str(out / "results"),
            "--runs-dir", str(out / "runs"), "--leaderboards-dir", str(out / "lb"), "--accept-dirty", *extra]


def test_reproduce_on_ray_writes_the_local_result_files(ray_address, tmp_path, tiny_peg_card):
    card = tiny_peg_card
    for k in ("local", "ray"):
        (tmp_path / k / "lb").mkdir(parents=True)
    cmds = {"local": _reproduce(card, tmp_path / "local"),
            "ray": _reproduce(card, tmp_path / "ray", "--ray-address", ray_address)}
    _both(cmds)
    name = "probe__optimal__tiny__seed0.json"
    for k in ("local", "ray"):
        assert sorted(p.name for p in (tmp_path / k / "results" / "peg_insertion").iterdir()) == [name]
        assert (tmp_path / k / "lb" / "peg_insertion.json").is_file()
    local, on_ray = (json.loads((tmp_path / k / "results" / "peg_insertion" / name).read_text()) for k in ("local", "ray"))
    timeless = [[{k: v for k, v in row.items() if k != "wall_time_s"} for row in r["curve"]] for r in (local, on_ray)]
    assert timeless[1] == timeless[0] and on_ray["final"] == local["final"]
    assert on_ray["provenance"]["command"] == cmds["ray"][1:]  # the reproduce command, not Ray's worker script
    for key in ("commit", "dirty", "card_sha256", "packages", "hardware"):
        assert on_ray["provenance"][key] == local["provenance"][key], key


def _fake_no_ray(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))


@pytest.mark.parametrize("address, installed, message", [
    ("", True, "non-empty address"),
    ("   ", True, "non-empty address"),
    ("127.0.0.1:6379", False, r"needs the 'ray' package.*fixture-bench\[distributed\]"),
], ids=["empty", "blank", "ray-not-installed"])
def test_outer_ray_address_is_checked_before_any_work(address, installed, message, monkeypatch):
    if not installed:
        _fake_no_ray(monkeypatch)
    with pytest.raises(ValueError, match=message):
        OuterConfig(ray_address=address)


@pytest.mark.parametrize("args, message", [
    (["--ray-address", ""], "non-empty address"),
    (["--conditions", "sideways"], "sideways"),
    (["--tasks", "no_such_card"], "no_such_card"),
], ids=["empty-address", "unknown-condition", "unknown-card"])
def test_reproduce_bad_options_are_one_line_before_any_run(args, message, tmp_path):
    out = subprocess.run([PY, str(REPO / "baselines" / "reproduce.py"), "--results-dir", str(tmp_path / "r"),
                          "--runs-dir", str(tmp_path / "runs"), *args], capture_output=True, text=True, timeout=60,
                         env=_env(), cwd=REPO)
    assert out.returncode == 2, out.stderr[-2000:]
    assert message in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "runs").exists()
