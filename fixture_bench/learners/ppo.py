"""Proximal Policy Optimization for continuous actions, CleanRL-style in one file, on any fixture-bench task.

    python -m fixture_bench.learners.ppo --fixture optimal --total-timesteps 40000
    python -m fixture_bench.learners.ppo --fixture optimal --resume

Or from Python: ``summary = train(PPOConfig(...))``.

Textbook PPO (Schulman et al. 2017): rollouts of ``num_steps`` per env, generalised advantage estimation
(:func:`gae`) that bootstraps through time limits but not through terminations, the clipped surrogate
objective, per-minibatch advantage normalisation, a state-independent Gaussian log-std. Every per-step
computation is batched over envs; the only Python loop over the rollout is GAE's backward recursion in time.

A checkpoint may fall inside a rollout: ``resume.pt`` then holds the partial rollout, and a resumed run marks
its last stored step as truncated (the episode in flight was cut by the kill; its stored next-state value
bootstraps it) and continues the rollout with fresh episodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import torch
import torch.nn as nn
import tyro

from fixture_bench.learners.nets import Encoder, Preprocess, mlp, obs_shapes
from fixture_bench.learners.runlog import RunConfig, crossed, env_reset_seed, set_rng_state, start_training
from fixture_bench.progress import progress
from fixture_bench.vector.vec_env import Obs


@dataclass
class PPOConfig(RunConfig):
    """PPO on a fixture-bench task (fields of the shared RunConfig first)."""

    exp_name: str = "ppo"
    """Experiment name, the second part of the run name."""
    num_steps: int = 256
    """Env steps per env in each rollout (a rollout holds num_steps x num_envs transitions)."""
    gamma: float = 0.99
    """Discount factor per control step."""
    gae_lambda: float = 0.95
    """GAE's lambda."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    update_epochs: int = 10
    """Passes over each rollout."""
    num_minibatches: int = 8
    """Minibatches per pass."""
    clip_coef: float = 0.2
    """Surrogate clipping range."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient norm clip."""
    init_log_std: float = -0.5
    """Initial log standard deviation of the Gaussian policy (action units)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and of the critic."""

    def check(self) -> None:
        super().check()
        for name in ("num_steps", "update_epochs", "num_minibatches"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not 0 < self.gamma < 1:
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma!r}")
        if not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        for name in ("learning_rate", "clip_coef", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be a non-empty tuple of widths >= 1, got {self.hidden!r}")


def _ortho(module: nn.Module, gain: float) -> nn.Module:
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight, gain)
            nn.init.zeros_(m.bias)
    return module


class PPOAgent(nn.Module):
    """A shared encoder (the identity for state observations, the CNN for RGB), an actor MLP for the Gaussian's
    mean and a critic MLP."""

    def __init__(self, shapes: dict, act_dim: int, cfg: PPOConfig, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        self.pre = Preprocess(shapes)
        self.encoder = Encoder(shapes)
        d = self.encoder.out_dim
        self.actor_mean = _ortho(mlp(d, cfg.hidden, act_dim, act=nn.Tanh), math.sqrt(2))
        nn.init.orthogonal_(self.actor_mean[-1].weight, 0.01)  # CleanRL: near-zero initial mean
        self.critic = _ortho(mlp(d, cfg.hidden, 1, act=nn.Tanh), math.sqrt(2))
        nn.init.orthogonal_(self.critic[-1].weight, 1.0)
        self.actor_logstd = nn.Parameter(torch.full((act_dim,), float(cfg.init_log_std)))
        self.register_buffer("low", low)
        self.register_buffer("high", high)

    def value(self, obs: Obs) -> torch.Tensor:
        return self.critic(self.encoder(obs)).squeeze(-1)

    def dist_and_value(self, obs: Obs):
        f = self.encoder(obs)
        mean = self.actor_mean(f)
        dist = torch.distributions.Normal(mean, self.actor_logstd.exp().expand_as(mean))
        return dist, self.critic(f).squeeze(-1)

    def deterministic(self, obs: Obs) -> torch.Tensor:
        return torch.clamp(self.actor_mean(self.encoder(obs)), self.low, self.high)


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor,
        truncated: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns, all ``(T, N)``. ``next_values[t]`` is V of the true next state of step t (the
    final observation where the episode ended). A termination cuts the bootstrap; a termination or truncation
    cuts the recursion, since step t+1 belongs to a new episode:

        delta_t = r_t + gamma (1 - terminated_t) V(s'_t) - V(s_t)
        A_t     = delta_t + gamma lam (1 - (terminated_t | truncated_t)) A_{t+1}
    """
    term = terminated.float()
    cont = 1.0 - (terminated | truncated).float()
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        delta = rewards[t] + gamma * (1.0 - term[t]) * next_values[t] - values[t]
        last = delta + gamma * lam * cont[t] * last
        adv[t] = last
    return adv, adv + values


class Rollout:
    """``(num_steps, num_envs, ...)`` tensors of one rollout, observations as the networks saw them (normalised)."""

    FIELDS = ("actions", "logprobs", "rewards", "terminated", "truncated", "values", "next_values")

    def __init__(self, T: int, n: int, shapes: dict, act_dim: int, device: torch.device):
        z = lambda *s, dt=torch.float32: torch.zeros(T, n, *s, dtype=dt, device=device)  # noqa: E731
        self.obs = {"state": z(*shapes["state"]), "rgb": z(*shapes["rgb"], dt=torch.uint8)} if "rgb" in shapes else z(*shapes["state"])
        self.actions, self.logprobs, self.rewards = z(act_dim), z(), z()
        self.terminated, self.truncated = z(dt=torch.bool), z(dt=torch.bool)
        self.values, self.next_values = z(), z()
        self.step = 0

    def put_obs(self, t: int, obs: Obs) -> None:
        if isinstance(self.obs, dict):
            for k in self.obs:
                self.obs[k][t] = obs[k]
        else:
            self.obs[t] = obs

    def obs_flat(self, k: int) -> Obs:
        """The first ``k`` steps' observations as one batch ``(k * n, ...)``."""
        f = lambda x: x[:k].reshape(-1, *x.shape[2:])  # noqa: E731
        return {key: f(v) for key, v in self.obs.items()} if isinstance(self.obs, dict) else f(self.obs)

    def state_dict(self) -> dict:
        k = self.step
        cut = lambda x: {a: b[:k].cpu() for a, b in x.items()} if isinstance(x, dict) else x[:k].cpu()  # noqa: E731
        return {"step": k, "obs": cut(self.obs), **{f: getattr(self, f)[:k].cpu() for f in self.FIELDS}}

    def load_state_dict(self, s: dict) -> None:
        k = s["step"]
        if isinstance(self.obs, dict):
            for key in self.obs:
                self.obs[key][:k] = s["obs"][key].to(self.obs[key].device)
        else:
            self.obs[:k] = s["obs"].to(self.obs.device)
        for f in self.FIELDS:
            getattr(self, f)[:k] = s[f].to(getattr(self, f).device)
        self.step = k
        if k > 0:
            self.truncated[k - 1] = True  # the episode in flight at the kill ends here for GAE


def update(agent: PPOAgent, opt: torch.optim.Optimizer, ro: Rollout, n_envs: int, cfg: PPOConfig) -> dict:
    """PPO epochs over the first ``ro.step`` steps of the rollout."""
    k = ro.step
    adv, ret = gae(ro.rewards[:k], ro.values[:k], ro.next_values[:k], ro.terminated[:k], ro.truncated[:k],
                   cfg.gamma, cfg.gae_lambda)
    b_obs = ro.obs_flat(k)
    b_act = ro.actions[:k].reshape(k * n_envs, -1)
    b_logp, b_adv, b_ret, b_val = (x.reshape(-1) for x in (ro.logprobs[:k], adv, ret, ro.values[:k]))
    B = k * n_envs
    mb = max(1, B // cfg.num_minibatches)
    take = lambda o, i: {a: v[i] for a, v in o.items()} if isinstance(o, dict) else o[i]  # noqa: E731
    clipfracs, approx_kl = [], torch.tensor(0.0)
    for _ in range(cfg.update_epochs):
        perm = torch.randperm(B, device=b_act.device)
        for start in range(0, B, mb):
            i = perm[start:start + mb]
            dist, v = agent.dist_and_value(take(b_obs, i))
            logp = dist.log_prob(b_act[i]).sum(-1)
            ratio = (logp - b_logp[i]).exp()
            with torch.no_grad():
                approx_kl = ((ratio - 1) - (logp - b_logp[i])).mean()
                clipfracs.append(((ratio - 1).abs() > cfg.clip_coef).float().mean())
            a = b_adv[i]
            a = (a - a.mean()) / (a.std(unbiased=False) + 1e-8)
            pg_loss = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
            v_loss = 0.5 * (v - b_ret[i]).pow(2).mean()
            entropy = dist.entropy().sum(-1).mean()
            loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            opt.step()
    var_y = b_ret.var()
    explained = float("nan") if var_y == 0 else float(1 - (b_ret - b_val).var() / var_y)
    pg_loss, v_loss, entropy = pg_loss.detach(), v_loss.detach(), entropy.detach()
    return {"pg_loss": float(pg_loss), "v_loss": float(v_loss), "entropy": float(entropy), "approx_kl": float(approx_kl),
            "clipfrac": float(torch.stack(clipfracs).mean()), "explained_variance": explained,
            "action_std": float(agent.actor_logstd.detach().exp().mean()), "value_mean": float(b_val.mean())}


def _make_agent(shapes, act_dim, cfg, low, high, device):
    agent = PPOAgent(shapes, act_dim, cfg, low.cpu(), high.cpu()).to(device)
    return agent, torch.optim.Adam(agent.parameters(), lr=cfg.learning_rate, eps=1e-5, foreach=True)  # see sac._make_agent


def train(cfg: PPOConfig, env_wrapper: Optional[Callable] = None) -> dict:
    """Train (or, with ``cfg.resume``, continue) one PPO run; returns its summary (also ``summary.json``).
    ``env_wrapper``: wraps each CPU env in its worker (``fixture_bench.vector.vec_env.make_vec_env``'s; the learned fixture
    placement). Not part of the config: its ``identity()`` is recorded in the run folder, and ``--resume`` must be
    given the same one."""
    run, envs, reset_seeds = start_training(cfg, "ppo", env_wrapper)
    if envs is None:
        return run.finished_summary
    device = cfg.torch_device
    try:
        n = envs.num_envs
        shapes = obs_shapes(envs.single_observation_space)
        act_dim = envs.single_action_space.shape[0]
        low, high = envs.action_low.to(device), envs.action_high.to(device)
        agent, opt = _make_agent(shapes, act_dim, cfg, low, high, device)
        ro = Rollout(cfg.num_steps, n, shapes, act_dim, device)
        global_step, updates = 0, 0
        if run.resume_state is not None:
            s = run.resume_state
            agent.load_state_dict(s["agent"])
            opt.load_state_dict(s["optimizer"])
            if "rollout" in s:  # a resume from a step_*.pt (resume.pt unreadable) starts a new rollout
                ro.load_state_dict(s["rollout"])
            global_step, updates = s["global_step"], s["updates"]
            set_rng_state(s["rng"])
        obs, _ = envs.reset(seed=env_reset_seed(cfg.seed, run.session))
        stats: dict = {}

        def agent_state() -> dict:
            return {"agent": agent.state_dict(), "optimizer": opt.state_dict(), "updates": updates, "shapes": shapes,
                    "act_dim": act_dim, "action_low": low.cpu(), "action_high": high.cpu()}

        def maybe_log_and_save(prev: int) -> None:
            final = global_step >= cfg.total_timesteps
            if crossed(prev, global_step, cfg.log_interval_steps) or final:
                run.log(global_step, {"updates": updates, **stats})
            if crossed(prev, global_step, cfg.checkpoint_interval_steps) or final:
                run.save_checkpoint(global_step, agent_state(), {"rollout": ro.state_dict()})

        bar = progress(cfg.total_timesteps, f"train ppo seed {cfg.seed}", "steps", initial=min(global_step, cfg.total_timesteps))
        while global_step < cfg.total_timesteps:
            while ro.step < cfg.num_steps and global_step < cfg.total_timesteps:
                agent.pre.update(obs)
                o = agent.pre(obs)
                with torch.no_grad():
                    dist, value = agent.dist_and_value(o)
                    action = dist.sample()
                    logp = dist.log_prob(action).sum(-1)
                # the env clamps to its bounds too; the unclamped sample is what the log-probability is of
                next_obs, reward, terminated, truncated, info = envs.step(torch.clamp(action, low, high))
                with torch.no_grad():
                    next_value = agent.value(agent.pre(info["final_obs"]))
                t = ro.step
                ro.put_obs(t, o)
                ro.actions[t], ro.logprobs[t], ro.rewards[t] = action, logp, reward
                ro.terminated[t], ro.truncated[t], ro.values[t], ro.next_values[t] = terminated, truncated, value, next_value
                ro.step += 1
                run.record_episodes(info)
                obs = next_obs
                prev, global_step = global_step, global_step + n
                bar.update(min(global_step, cfg.total_timesteps) - prev)
                if global_step < cfg.total_timesteps:  # the last checkpoint comes after the last update
                    maybe_log_and_save(prev)
            stats = update(agent, opt, ro, n, cfg)
            updates += 1
            ro.step = 0
            if global_step >= cfg.total_timesteps:
                maybe_log_and_save(global_step - n)  # the rollout is empty now
        bar.close()
        return run.finish(run.summary(global_step, updates=updates, training_reset_seeds=reset_seeds.as_dict()))
    finally:
        envs.close()
        run.close()


def policy_from_checkpoint(ckpt: dict, device: torch.device):
    """The deterministic policy (the Gaussian's mean, clamped to the bounds) of a PPO checkpoint."""
    cfg = PPOConfig(**{k: v for k, v in ckpt["config"].items() if k in PPOConfig.__dataclass_fields__ and k != "runs_dir"})
    agent, _ = _make_agent(ckpt["shapes"], ckpt["act_dim"], cfg, ckpt["action_low"], ckpt["action_high"], device)
    agent.load_state_dict(ckpt["agent"])
    agent.eval()

    @torch.no_grad()
    def policy(obs: Obs) -> torch.Tensor:
        obs = {k: v.to(device) for k, v in obs.items()} if isinstance(obs, dict) else obs.to(device)
        return agent.deterministic(agent.pre(obs))

    return policy


def main(cfg: PPOConfig) -> dict:
    return train(cfg)


if __name__ == "__main__":
    main(tyro.cli(PPOConfig))
