"""The learners: numerics against hand-computed values, tiny real runs as subprocesses (files, resume after a kill),
the RGB variant, and checkpoints as policies."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from fixture_bench.cards import load_card
from fixture_bench.learners import load_policy
from fixture_bench.learners.ppo import PPOAgent, PPOConfig, Rollout, gae
from fixture_bench.learners.ppo import update as ppo_update
from fixture_bench.learners.runlog import Run
from fixture_bench.learners.sac import NStepWindow, ReplayBuffer, SACConfig, _make_agent, return_bounds, sac_target
from fixture_bench.learners.sac import train as sac_train
from fixture_bench.learners.sac import update as sac_update

pytestmark = pytest.mark.timeout(240)
ENV = "FixturePegInsertion-v2"


# --------------------------------------------------------------------------------------------- #
# Numerics
# --------------------------------------------------------------------------------------------- #
def test_gae_against_hand_computed_values():
    # one env, 4 steps: step 1 terminates, step 2 is truncated (time limit), step 3 runs on past the rollout
    g, lam = 0.9, 0.8
    r = torch.tensor([[1.0], [2.0], [0.5], [-1.0]])
    v = torch.tensor([[0.5], [1.0], [2.0], [0.3]])
    nv = torch.tensor([[1.0], [9.0], [4.0], [0.7]])  # V(s'_t): 9 at a termination (must be ignored), 4 at truncation
    term = torch.tensor([[False], [True], [False], [False]])
    trunc = torch.tensor([[False], [False], [True], [False]])
    adv, ret = gae(r, v, nv, term, trunc, g, lam)
    d3 = -1.0 + g * 0.7 - 0.3            # bootstraps past the rollout's end
    d2 = 0.5 + g * 4.0 - 2.0             # truncated: bootstraps from the final obs, recursion cut
    d1 = 2.0 + 0.0 - 1.0                 # terminated: no bootstrap
    d0 = 1.0 + g * 1.0 - 0.5
    a3, a2, a1 = d3, d2, d1
    a0 = d0 + g * lam * a1
    expected = torch.tensor([[a0], [a1], [a2], [a3]])
    assert torch.allclose(adv, expected, atol=1e-6), (adv, expected)
    assert torch.allclose(ret, expected + v, atol=1e-6)
    # batched over envs: a second, independent column gives the same as alone
    adv2, _ = gae(r.repeat(1, 2), v.repeat(1, 2), nv.repeat(1, 2), term.repeat(1, 2), trunc.repeat(1, 2), g, lam)
    assert torch.allclose(adv2[:, 1:], expected, atol=1e-6)


def test_sac_target_against_hand_computed_value():
    r = torch.tensor([1.0, -1.0, 5.0])
    term = torch.tensor([False, False, True])
    next_q = torch.tensor([[2.0, -3.0, 7.0], [1.5, -2.0, 8.0]])  # two critics
    logp = torch.tensor([-1.0, 0.5, 2.0])
    alpha, gamma = 0.2, 0.9
    # r + γ(1−d)(min Q' − α log π)
    expected = torch.tensor([1.0 + 0.9 * (1.5 + 0.2), -1.0 + 0.9 * (-3.0 - 0.1), 5.0])
    assert torch.allclose(sac_target(r, term, next_q, logp, alpha, gamma), expected)
    # clipped: min Q' into [-2, 1] before the entropy term
    clipped = torch.tensor([1.0 + 0.9 * (1.0 + 0.2), -1.0 + 0.9 * (-2.0 - 0.1), 5.0])
    assert torch.allclose(sac_target(r, term, next_q, logp, alpha, gamma, bounds=(-2.0, 1.0)), clipped)
    # an n-step transition bootstraps at its own discount gamma^k
    disc = torch.tensor([0.9, 0.729, 0.81])
    multi = torch.tensor([1.0 + 0.9 * (1.5 + 0.2), -1.0 + 0.729 * (-3.0 - 0.1), 5.0])
    assert torch.allclose(sac_target(r, term, next_q, logp, alpha, disc), multi)


def test_sac_update_matches_the_textbook_update_bit_for_bit():
    """The update's shortcuts change no number: the actor's loss through critics with detached weights (their
    weight gradients, computed and discarded before, are skipped) and the target critics' Polyak step as one foreach
    lerp. Both sides use the learner's fused Adam here; that fused Adam equals the textbook's to float rounding is
    tests/test_sac_speed.py's."""
    import torch.nn.functional as F

    cfg = SACConfig(batch_size=16)

    def textbook(agent, opts, batch):
        obs, actions, rewards, next_obs, terminated, _ = batch
        obs, next_obs = agent.pre(obs), agent.pre(next_obs)
        alpha = agent.log_alpha.exp().detach()
        with torch.no_grad():
            next_a, next_logp = agent.actor.sample(next_obs)
            target = sac_target(rewards, terminated, agent.critic_target(next_obs, next_a), next_logp, alpha, cfg.gamma,
                                (-5.0, 5.0))
        q = agent.critic(obs, actions)
        opts["critic"].zero_grad(set_to_none=True)
        F.mse_loss(q, target.expand_as(q), reduction="none").mean(1).sum().backward()
        opts["critic"].step()
        a, logp = agent.actor.sample(obs)
        opts["actor"].zero_grad(set_to_none=True)
        (alpha * logp - agent.critic(obs, a).min(dim=0).values).mean().backward()
        opts["actor"].step()
        opts["alpha"].zero_grad(set_to_none=True)
        (-(agent.log_alpha * (logp.detach() + agent.target_entropy)).mean()).backward()
        opts["alpha"].step()
        with torch.no_grad():
            for p, tp in zip(agent.critic.parameters(), agent.critic_target.parameters()):
                tp.lerp_(p, cfg.tau)

    states = []
    for step in (textbook, lambda agent, opts, batch: sac_update(agent, opts, batch, cfg, (-5.0, 5.0))):
        torch.manual_seed(0)
        agent, opts = _make_agent({"state": (7,)}, 3, cfg, -torch.ones(3), torch.ones(3), torch.device("cpu"))
        if step is textbook:
            opts = {k: torch.optim.Adam(o.param_groups[0]["params"], lr=o.param_groups[0]["lr"], fused=True)
                    for k, o in opts.items()}
        g = torch.Generator().manual_seed(1)
        for _ in range(5):
            batch = (torch.randn(16, 7, generator=g), 2 * torch.rand(16, 3, generator=g) - 1, -torch.rand(16, generator=g),
                     torch.randn(16, 7, generator=g), torch.rand(16, generator=g) < 0.2, torch.full((16,), cfg.gamma))
            step(agent, opts, batch)
        states.append(agent.state_dict())
    assert states[0].keys() == states[1].keys()
    for k in states[0]:
        assert torch.equal(states[0][k], states[1][k]), k


@pytest.mark.parametrize("per_dim", [-1.0, -2.0, 0.5])
def test_sac_temperature_target_is_the_configured_entropy(per_dim):
    """target_entropy_per_dim x |A|; -|A| by default (Haarnoja et al.'s)."""
    agent, _ = _make_agent({"state": (7,)}, 3, SACConfig(target_entropy_per_dim=per_dim), -torch.ones(3), torch.ones(3),
                           torch.device("cpu"))
    assert agent.target_entropy == per_dim * 3
    assert SACConfig().target_entropy_per_dim == -1.0


def test_sac_update_moves_the_temperature_toward_the_target_entropy():
    """The real update lowers the temperature where the policy's entropy is above the target and raises it below:
    the same fresh policy (its entropy between -5 and 5 nats over 3 dimensions), a target of -15 and of +15 nats."""
    g = torch.Generator().manual_seed(1)
    batch = (torch.randn(16, 7, generator=g), 2 * torch.rand(16, 3, generator=g) - 1, -torch.rand(16, generator=g),
             torch.randn(16, 7, generator=g), torch.zeros(16, dtype=torch.bool), torch.full((16,), 0.8))
    for per_dim, direction in ((-5.0, -1), (5.0, 1)):
        cfg = SACConfig(target_entropy_per_dim=per_dim, batch_size=16)
        torch.manual_seed(0)
        agent, opts = _make_agent({"state": (7,)}, 3, cfg, -torch.ones(3), torch.ones(3), torch.device("cpu"))
        before = agent.log_alpha.item()
        out = sac_update(agent, opts, batch, cfg, (-5.0, 5.0))
        assert -5.0 < float(out["entropy"]) < 5.0
        assert (agent.log_alpha.item() - before) * direction > 0


def test_sac_target_entropy_must_be_finite():
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="target_entropy_per_dim must be a finite number"):
            SACConfig(env_id="FixturePegInsertion-v2", target_entropy_per_dim=bad).check()


def test_return_bounds_of_the_sparse_reward():
    # the paper's sparse reward: -1 / 0 while running, +5 at the (terminal) success
    assert return_bounds((-1.0, 0.0), (5.0, 5.0), 0.99) == pytest.approx((-100.0, 5.0))
    assert return_bounds((-1.0, 0.0), None, 0.9) == pytest.approx((-10.0, 0.0))
    with pytest.raises(ValueError):
        return_bounds(None, None, 0.9)
    rb = ReplayBuffer(8, {"state": (2,)}, 1, torch.device("cpu"))
    rb.note_rewards(torch.tensor([-1.0, 0.0, 5.0]), torch.tensor([False, False, True]))
    assert rb.bounds(0.99) == pytest.approx((-100.0, 5.0))


def _window_steps(window):
    """Five steps of two envs through ``window``: env 0's episode terminates at step 1, env 1's is truncated at
    step 3. Observation ids 10 t + e, final observations 100 + 10 t + e, rewards t + 1 + 10 e."""
    out = []
    for t in range(5):
        e = torch.arange(2.0)
        emitted = window.push((10 * t + e)[:, None], torch.zeros(2, 1), t + 1 + 10 * e, (100 + 10 * t + e)[:, None],
                              torch.tensor([t == 1, False]), torch.tensor([False, t == 3]))
        out.append(emitted)
    return out


def _rows(emitted):
    obs, _, ret, next_obs, term, disc = emitted
    return sorted(zip(obs[:, 0].tolist(), ret.tolist(), next_obs[:, 0].tolist(), term.tolist(), disc.tolist()))


def test_nstep_window_against_hand_computed_returns():
    """n = 3, gamma = 0.5: (obs id, return, bootstrap obs id, terminated, discount) of what each step completes."""
    window = NStepWindow(3, 0.5)
    out = _window_steps(window)
    assert out[0] is None
    # env 0 terminates: both its pending steps, the older with 1 + 0.5 * 2
    assert _rows(out[1]) == [(0, 2.0, 110, True, 0.25), (10, 2.0, 110, True, 0.5)]
    # env 1's first step is 3 steps old: 11 + 0.5 * 12 + 0.25 * 13, bootstrapping at discount 0.5^3
    assert _rows(out[2]) == [(1, 20.25, 121, False, 0.125)]
    # env 1 truncated: its three pending steps, not terminal, from its final observation
    assert _rows(out[3]) == [(11, 12 + 6.5 + 3.5, 131, False, 0.125), (21, 13 + 7.0, 131, False, 0.25),
                             (31, 14.0, 131, False, 0.5)]
    # env 0's second episode: its first step is 3 steps old
    assert _rows(out[4]) == [(20, 3 + 2.0 + 1.25, 140, False, 0.125)]
    # cut: what is left, each from its env's newest observation, not terminal
    assert _rows(window.flush()) == [(30, 4 + 2.5, 140, False, 0.25), (40, 5.0, 140, False, 0.5), (41, 15.0, 141, False, 0.5)]
    assert window.flush() is None


def test_nstep_window_of_one_step_passes_every_step_through():
    window = NStepWindow(1, 0.5)
    for t, emitted in enumerate(_window_steps(window)):
        assert _rows(emitted) == [(10 * t + e, t + 1 + 10 * e, 100 + 10 * t + e, t == 1 and e == 0, 0.5) for e in (0, 1)]
    assert window.flush() is None


def test_nstep_window_state_round_trip():
    """A window saved mid-run and loaded into a fresh one completes the same transitions."""
    a = NStepWindow(3, 0.5)
    _window_steps(a)
    b = NStepWindow(3, 0.5)
    b.load_state_dict(a.state_dict())
    assert _rows(b.flush()) == _rows(a.flush())
    with pytest.raises(ValueError, match="n=2"):
        NStepWindow(2, 0.5).load_state_dict(a.state_dict())


# --------------------------------------------------------------------------------------------- #
# Configs and run folders (no simulator)
# --------------------------------------------------------------------------------------------- #
def test_bad_config_and_run_folder_errors(tmp_path):
    with pytest.raises(ValueError, match="fixture='nowhere'"):
        Run.open(SACConfig(fixture="nowhere", runs_dir=tmp_path), "sac")
    with pytest.raises(ValueError, match="utd_ratio"):
        Run.open(SACConfig(utd_ratio=0.0, runs_dir=tmp_path), "sac")
    with pytest.raises(ValueError, match="env_kwargs must not hold 'fixture'"):
        Run.open(PPOConfig(env_kwargs={"fixture": "none"}, runs_dir=tmp_path), "ppo")
    run = Run.open(SACConfig(run_name="r1", runs_dir=tmp_path, gamma=0.99), "sac")
    run.close()
    with pytest.raises(ValueError, match="already exists"):
        Run.open(SACConfig(run_name="r1", runs_dir=tmp_path, gamma=0.99), "sac")
    with pytest.raises(ValueError, match="gamma: stored 0.99, given 0.9"):
        Run.open(SACConfig(run_name="r1", runs_dir=tmp_path, resume=True, gamma=0.9), "sac")
    with pytest.raises(ValueError, match="no unfinished run"):
        Run.open(SACConfig(seed=5, runs_dir=tmp_path, resume=True), "sac")
    # a run folder from before a field existed resumes at that field's default, and only there
    cfg_file = tmp_path / "r1" / "config.json"
    old = json.loads(cfg_file.read_text())
    del old["target_entropy_per_dim"], old["n_step"]
    cfg_file.write_text(json.dumps(old))
    Run.open(SACConfig(run_name="r1", runs_dir=tmp_path, resume=True, gamma=0.99), "sac").close()
    with pytest.raises(ValueError, match="n_step: stored 1, given 3"):
        Run.open(SACConfig(run_name="r1", runs_dir=tmp_path, resume=True, gamma=0.99, n_step=3), "sac")


# --------------------------------------------------------------------------------------------- #
# Real runs as subprocesses: files, and resume after a kill
# --------------------------------------------------------------------------------------------- #
ARGS = {
    # SAC on one env, PPO on two: both paths of the CPU vec helper; SAC with 3-step returns, whose window of pending
    # transitions must survive the kill
    "sac": ["--num-envs", "1", "--learning-starts", "100", "--batch-size", "64", "--total-timesteps", "600",
            "--n-step", "3"],
    "ppo": ["--num-envs", "2", "--num-steps", "50", "--num-minibatches", "2", "--update-epochs", "2",
            "--total-timesteps", "1000"],
}
TOTAL = {"sac": 600, "ppo": 1000}


def _cmd(algo: str, runs_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", f"fixture_bench.learners.{algo}", "--runs-dir", str(runs_dir), "--run-name", "t",
            "--checkpoint-interval-steps", "200", "--log-interval-steps", "100",
            "--fixture", "optimal", *ARGS[algo], *extra]


@pytest.mark.timeout(480)  # the killed run, its resume and an uninterrupted run of the same seed
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_tiny_run_killed_then_resumed_completes(algo, tmp_path):
    run_dir = tmp_path / "t"
    proc = subprocess.Popen(_cmd(algo, tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)  # its own process group: the kill takes its env workers too
    try:
        deadline = time.time() + 120
        while not (run_dir / "resume.pt").exists():
            assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
            assert time.time() < deadline, "no checkpoint within 120 s"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    assert not (run_dir / "summary.json").exists(), "the run finished before the kill; the test needs a longer run"
    killed_at = torch.load(run_dir / "resume.pt", weights_only=True)["global_step"]
    assert 200 <= killed_at < TOTAL[algo]
    rows_before = [json.loads(ln) for ln in (run_dir / "log.jsonl").read_text().splitlines() if ln.strip()]

    # the killed run's folder moves to another runs folder (a user tidying up) and resumes there
    moved = tmp_path / "moved"
    moved.mkdir()
    run_dir = Path(shutil.move(str(run_dir), str(moved / "t")))
    out = subprocess.run(_cmd(algo, moved, "--resume"), capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "steps/s" in out.stdout and "success" in out.stdout  # the progress line

    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_steps"] == TOTAL[algo] and summary["finished"] and summary["sessions"] == 2
    rows = [json.loads(ln) for ln in (run_dir / "log.jsonl").read_text().splitlines()]
    steps = [r["step"] for r in rows]
    assert steps == sorted(set(steps)), f"log steps must increase without repeats: {steps}"
    assert steps[0] == 100 and steps[-1] == TOTAL[algo]
    assert {r["session"] for r in rows} == {0, 1}, "the log continues the killed session's rows"
    assert rows[:len([r for r in rows_before if r["step"] <= killed_at])] == [r for r in rows_before if r["step"] <= killed_at]
    for r in rows:
        assert r["steps_per_s"] > 0 and "success_rate" in r and "episodes" in r
    assert rows[-1]["episodes"] >= 2 and 0.0 <= rows[-1]["success_rate"] <= 1.0
    ckpts = sorted(p.name for p in (run_dir / "checkpoints").glob("step_*.pt"))
    expected = [f"step_{s:08d}.pt" for s in range(200, TOTAL[algo] + 1, 200)]
    assert ckpts == expected
    if algo == "sac":
        # every env step is in the replay buffer or still in the n-step window: the kill lost none, the resume
        # flushed the cut episode's pending steps into the buffer
        final = torch.load(run_dir / "resume.pt", weights_only=True)
        assert final["global_step"] == TOTAL[algo]
        assert final["replay_buffer"]["actions"].shape[0] + int(final["nstep_window"]["pending"].sum()) == TOTAL[algo]

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"))
    acc.Reload()
    sps = acc.Scalars("train/steps_per_s")
    assert sps[-1].step == TOTAL[algo] and all(e.value > 0 for e in sps)

    policy = load_policy(run_dir / "checkpoints" / expected[-1])
    obs = torch.randn(5, 42)
    a1, a2 = policy(obs), policy(obs)
    assert a1.shape == (5, 3) and torch.equal(a1, a2) and bool((a1.abs() <= 1).all())

    # An uninterrupted run of the same seed. Up to the checkpoint the resume started from it is the same run, bit for
    # bit (log rows, checkpoints); after it the resumed session resets its envs with its own seed and PhysX's contact
    # caches were not saved, so the README promises a run of the same shape that ends where uninterrupted runs do,
    # not the same numbers: the same logged steps and fields, checkpoints, env steps and updates.
    from fixture_bench.learners import load_checkpoint

    whole_runs = tmp_path / "whole"
    out = subprocess.run(_cmd(algo, whole_runs), capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    whole = whole_runs / "t"
    whole_rows = [json.loads(ln) for ln in (whole / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in whole_rows] == steps and {r["session"] for r in whole_rows} == {0}
    assert [sorted(r) for r in whole_rows] == [sorted(r) for r in rows]
    clock = ("wall_time_s", "steps_per_s")
    strip = lambda rs: [{k: v for k, v in r.items() if k not in clock} for r in rs]  # noqa: E731
    kept = len([r for r in rows if r["step"] <= killed_at])
    assert strip(rows[:kept]) == strip(whole_rows[:kept]), "the log up to the resumed checkpoint differs from the uninterrupted run's"
    opt = "optimizers" if algo == "sac" else "optimizer"
    for step in range(200, killed_at + 1, 200):
        name = f"step_{step:08d}.pt"
        a, b = load_checkpoint(run_dir / "checkpoints" / name), load_checkpoint(whole / "checkpoints" / name)
        _assert_same_tree(a["agent"], b["agent"], f"{name} agent")
        _assert_same_tree(a[opt], b[opt], f"{name} {opt}")
    assert sorted(p.name for p in (whole / "checkpoints").glob("step_*.pt")) == ckpts
    whole_summary = json.loads((whole / "summary.json").read_text())
    assert whole_summary["sessions"] == 1
    for k in ("env_steps", "finished", "updates"):
        assert summary[k] == whole_summary[k], k
    a, b = load_checkpoint(run_dir / "checkpoints" / expected[-1]), load_checkpoint(whole / "checkpoints" / expected[-1])
    assert (a["global_step"], a["updates"]) == (b["global_step"], b["updates"]) == (TOTAL[algo], whole_summary["updates"])
    assert {k: v.shape for k, v in a["agent"].items()} == {k: v.shape for k, v in b["agent"].items()}
    for r, w in zip(rows[kept:], whole_rows[kept:]):
        assert r["updates"] == w["updates"] and r["session"] == 1, (r, w)


def _assert_same_tree(a, b, path: str = "") -> None:
    """Nested dicts / lists of tensors and numbers, equal exactly (tensors bit for bit)."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_same_tree(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_tree(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), path
    else:
        assert a == b, path


@pytest.mark.parametrize("algo,obs_mode", [("sac", "state"), ("ppo", "state"), ("sac", "rgb")],
                         ids=["sac-state", "ppo-state", "sac-rgb"])
def test_the_batched_backend_trains_bit_for_bit_as_the_cpu_backend(algo, obs_mode, tmp_path):
    """The learner's loop on the GPU backend's code (``batched-cpu``: ManiSkillVectorEnv over one physx_cpu env, its
    tensors in and out, ManiSkill's autoreset) ends with the same weights, optimizer state and log as on the CPU
    backend, for state and for RGB observations (the CNN encoder): what a GPU run adds is physx_cuda's batching, not
    another learner."""
    from fixture_bench.learners.ppo import train as ppo_train

    rgb = obs_mode == "rgb"
    total, episode = (60, 20) if rgb else (200, 40)  # a camera capture costs ~25 ms here

    def run(backend: str) -> tuple[dict, list]:
        env_kwargs = {"max_episode_steps": episode}
        if rgb:
            env_kwargs["sensor_configs"] = {"width": 32, "height": 24}
        common = dict(backend=backend, num_envs=1, obs_mode=obs_mode, total_timesteps=total,
                      checkpoint_interval_steps=total, log_interval_steps=total // 2, runs_dir=tmp_path / backend,
                      run_name="t", env_kwargs=env_kwargs)
        if algo == "sac":
            summary = sac_train(SACConfig(learning_starts=total // 2, batch_size=8 if rgb else 32, **common))
        else:
            summary = ppo_train(PPOConfig(num_steps=50, num_minibatches=2, update_epochs=2, **common))
        assert summary["env_steps"] == total and summary["episodes"] >= 3  # autoresets happened
        ckpt = torch.load(tmp_path / backend / "t" / "checkpoints" / f"step_{total:08d}.pt", weights_only=True)
        rows = [json.loads(ln) for ln in (tmp_path / backend / "t" / "log.jsonl").read_text().splitlines()]
        return ckpt, rows

    (cpu, cpu_rows), (batched, batched_rows) = run("cpu"), run("batched-cpu")
    _assert_same_tree(cpu["agent"], batched["agent"], "agent")
    opt = "optimizers" if algo == "sac" else "optimizer"
    _assert_same_tree(cpu[opt], batched[opt], opt)
    assert cpu["updates"] == batched["updates"] > 0
    if rgb:
        assert any("encoder.cnn" in k for k in cpu["agent"]), "the RGB run must train the CNN encoder"
    drop = ("steps_per_s", "wall_time_s")  # the clock
    strip = lambda rows: [{k: v for k, v in r.items() if k not in drop} for r in rows]  # noqa: E731
    assert strip(cpu_rows) == strip(batched_rows)


def test_batched_cpu_backend_config_errors(tmp_path):
    with pytest.raises(ValueError, match=r"backend='batched-cpu' runs one physx_cpu env; num_envs=2"):
        Run.open(SACConfig(backend="batched-cpu", num_envs=2, runs_dir=tmp_path), "sac")
    with pytest.raises(ValueError, match=r"backend='batched-cpu' keeps observations on the CPU; device='cuda'"):
        Run.open(PPOConfig(backend="batched-cpu", device="cuda", runs_dir=tmp_path), "ppo")


# --------------------------------------------------------------------------------------------- #
# The RGB variant
# --------------------------------------------------------------------------------------------- #
RGB_SHAPES = {"state": (42,), "rgb": (24, 32, 3)}


def _rgb_obs(n):
    return {"rgb": torch.randint(0, 256, (n, 24, 32, 3), dtype=torch.uint8), "state": torch.randn(n, 42)}


def test_ppo_rgb_update_on_synthetic_rollout():
    cfg = PPOConfig(num_steps=8, num_minibatches=2, update_epochs=2, obs_mode="rgb")
    agent = PPOAgent(RGB_SHAPES, 3, cfg, -torch.ones(3), torch.ones(3))
    opt = torch.optim.Adam(agent.parameters(), lr=1e-3)
    ro = Rollout(8, 2, RGB_SHAPES, 3, torch.device("cpu"))
    for t in range(8):
        o = agent.pre(_rgb_obs(2))
        dist, v = agent.dist_and_value(o)
        a = dist.sample()
        ro.put_obs(t, o)
        ro.actions[t], ro.logprobs[t], ro.values[t] = a, dist.log_prob(a).sum(-1).detach(), v.detach()
        ro.rewards[t], ro.next_values[t] = torch.tensor([-1.0, 0.0]), v.detach()
    ro.step = 8
    before = [p.clone() for p in agent.encoder.parameters()]
    stats = ppo_update(agent, opt, ro, 2, cfg)
    assert all(map(lambda x: x == x, stats.values()))  # no NaN
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.encoder.parameters())), "the CNN must learn"


def test_sac_rgb_update_on_synthetic_batch():
    cfg = SACConfig(obs_mode="rgb", batch_size=8)
    agent, opts = _make_agent(RGB_SHAPES, 3, cfg, -torch.ones(3), torch.ones(3), torch.device("cpu"))
    rb = ReplayBuffer(32, RGB_SHAPES, 3, torch.device("cpu"))
    rb.add(_rgb_obs(16), torch.rand(16, 3) * 2 - 1, -torch.ones(16), _rgb_obs(16), torch.zeros(16, dtype=torch.bool), cfg.gamma)
    rb.note_rewards(-torch.ones(16), torch.zeros(16, dtype=torch.bool))
    before = [p.clone() for p in agent.critic.encoder.parameters()]
    stats = sac_update(agent, opts, rb.sample(8), cfg, rb.bounds(cfg.gamma))
    assert all(torch.isfinite(torch.as_tensor(v)) for v in stats.values())
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.critic.encoder.parameters()))


def test_sac_rgb_real_env_tiny_run(tmp_path):
    """One CPU env rendering a 32x24 camera: a few dozen steps and one update, then the checkpoint as a policy."""
    cfg = SACConfig(obs_mode="rgb", num_envs=1, total_timesteps=40, learning_starts=30, batch_size=8, utd_ratio=1.0,
                    checkpoint_interval_steps=40, log_interval_steps=20, runs_dir=tmp_path, run_name="rgb",
                    env_kwargs={"sensor_configs": {"width": 32, "height": 24}, "max_episode_steps": 20})
    summary = sac_train(cfg)
    assert summary["env_steps"] == 40 and summary["updates"] == 11 and summary["episodes"] == 2
    ckpt = torch.load(tmp_path / "rgb" / "checkpoints" / "step_00000040.pt", weights_only=True)
    assert ckpt["shapes"] == RGB_SHAPES
    policy = load_policy(tmp_path / "rgb" / "checkpoints" / "step_00000040.pt")
    a = policy(_rgb_obs(3))
    assert a.shape == (3, 3) and bool(torch.isfinite(a).all())


@pytest.mark.parametrize("algo", ["sac", "ppo"])
@pytest.mark.parametrize("ignore", [False, True], ids=["terminations", "ignore_terminations"])
def test_ignore_terminations_runs_each_episode_to_the_time_limit(algo, ignore, tmp_path):
    """With ``terminate_when_far`` the peg's start (further than 4 cm from the hole) ends an episode at its first
    step; with ``ignore_terminations`` (the dense track's training) every episode runs its 10 steps."""
    common = dict(num_envs=1, total_timesteps=30, checkpoint_interval_steps=30, log_interval_steps=30,
                  runs_dir=tmp_path, run_name="t", ignore_terminations=ignore,
                  env_kwargs={"terminate_when_far": True, "max_episode_steps": 10})
    if algo == "sac":
        from fixture_bench.learners.sac import train
        cfg = SACConfig(learning_starts=30, **common)
    else:
        from fixture_bench.learners.ppo import train
        cfg = PPOConfig(num_steps=10, num_minibatches=1, update_epochs=1, **common)
    summary = train(cfg)
    row = json.loads((tmp_path / "t" / "log.jsonl").read_text().splitlines()[-1])
    assert summary["episodes"] == (3 if ignore else 30)
    assert row["episode_length_mean"] == (10 if ignore else 1)


def test_the_dense_track_trains_with_terminations_ignored_and_the_sparse_track_does_not():
    from fixture_bench.harness.train import TrainConfig, learner_config

    peg = load_card("peg_insertion")
    for learner in ("sac", "ppo"):
        assert learner_config(TrainConfig(task="peg_insertion", learner=learner, reward_mode="dense"), peg).ignore_terminations
        assert not learner_config(TrainConfig(task="peg_insertion", learner=learner), peg).ignore_terminations
    with pytest.raises(ValueError, match=r"must not set \['ignore_terminations'\]"):
        learner_config(TrainConfig(task="peg_insertion", learner_args="--ignore-terminations"), peg)


def test_sac_update_cost_counts_each_cards_updates(capsys, load_script):
    from fixture_bench.cards import list_cards
    from fixture_bench.learners import card_settings

    mod = load_script("sac_update_cost")
    total_s = mod.main(mod.CostConfig(updates=2))
    rows = {line.split()[0]: line.split() for line in capsys.readouterr().out.splitlines()[1:-1]}
    assert set(rows) == {c.name for c in list_cards()}
    hours = 0.0
    for card in list_cards():
        cfg = SACConfig(**card_settings(card, "sac"))
        *_, ms, n_updates, runs, h = rows[card.name]
        assert float(n_updates) == (card.protocol.training_steps - cfg.learning_starts) * cfg.utd_ratio
        assert int(runs) == 3 * len(card.training_seeds) and float(ms) > 0
        hours += float(h)
    assert abs(total_s / 3600 - hours) < 0.01 * len(rows)
