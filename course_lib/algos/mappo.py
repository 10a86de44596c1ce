"""Multi-agent PPO (MAPPO) with parameter sharing, lecture 05 (lecture #5, eqs. 22–36).

Read it next to ``notebooks/05_marl_position_control.ipynb``. MAPPO is PPO (lecture 04)
run by every agent at once; the pieces that are the same are imported from
:mod:`course_lib.algos.ppo` (the Gaussian policy, the two clipped losses, the running
normalization) and :mod:`course_lib.algos.gae` (GAE), so this file holds only what is
multi-agent. The lecture's symbols:

* advantage                ``A(s_i, a_i) = Q(s_i, a_i) − V(s_i)``                     eq. (22)
* objective                ``J(θ) = Σ_i E[A(s_i, a_i)]`` with **one** θ for all agents   eq. (23)
* ratio                    ``r_i(θ) = π_θ(a_i|s_i) / π_θold(a_i|s_i)``                eq. (26)
* clipped surrogate        ``L^CLIP(θ) = Σ_i E[min(r_i A_i, clip(r_i, 1−ε, 1+ε) A_i)]``  eq. (27)
  (eq. (28) of the lecture maps x > 1+ε to 1−ε: a slip; clip gives 1+ε there —
  ``ppo.clipped_surrogate_loss`` uses ``torch.clamp``, which is the correct clip)
* value target             ``y_i = r_i + γ V(s_i')``, here the λ-return ``Â_i + V_old(s_i)``  eq. (33)
* clipped value loss       ``Σ_i E[max((V − y_i)², (clip(V, V_old − ε, V_old + ε) − y_i)²)]``  eq. (35)
* advantages               GAE(γ, λ) per agent, eq. (40), from :mod:`course_lib.algos.gae`
* updates                  gradient ascent on L^CLIP (eq. 29), descent on L^CLIP(φ) (eq. 36)

**Parameter sharing** (the lecture's MAPPO): one actor π_θ and one critic V_φ serve all N
agents. Every agent's experience is a sample for the same θ, so a rollout of ``T`` steps
from ``E`` environments gives ``T·E·N`` samples for one network. Sharing needs a way for
the network to tell the agents apart when they have different goals; as in the MAPPO
paper (Yu et al., 2022) we append a one-hot agent index to the inputs (``agent_id=True``).
``share_parameters=False`` gives every agent its own θ_i and φ_i (the comparison of §7.6 of
the lecture notebook), with the same losses.

**Critic input.** ``centralized_critic=False`` is eqs. (30)–(36) as written: the critic of
agent i sees what the agent sees, V(s_i). ``centralized_critic=True`` is CTDE: the critic
sees the global state s = env.state() (all agents' positions) during training,
V(s) — the actor still sees only s_i, so execution stays decentralized
(:meth:`MAPPOAgent.act` needs no state).

Sums over agents (eqs. 23, 27, 35) are written here as means over all samples
``(t, env, agent)``: the same gradient direction, divided by N (Adam does not care).

The loop, top to bottom (:func:`train`): collect ``n_steps`` joint steps from ``n_envs``
copies of the batched environment with the current policy; GAE per agent on arrays of
shape ``(T, n_envs, n_agents)`` (bootstrapping from ``V(s_{t+1})`` at the time limit);
``n_epochs`` passes of minibatch steps on ``−L^CLIP + c_v L^V − c_e H``.

The batched environment (:class:`course_lib.envs.position_control.BatchedPositionControl`)
steps many copies as one numpy array; :func:`train` needs from it::

    env.n_envs, env.n_agents, env.act_dim
    env.reset(seed) -> obs                         obs: (n_envs, n_agents, obs_dim)
    env.state() -> s                               s:   (n_envs, state_dim)   (global state)
    env.step(actions) -> obs, rewards, terminated, truncated, info
        actions (n_envs, n_agents, act_dim) in [-1, 1]; rewards (n_envs, n_agents);
        terminated, truncated (n_envs,) booleans, all copies ending together; at an
        episode end the copies reset themselves: ``obs`` is the next episode's first
        observation, info["final_obs"], info["final_state"] the last ones, and
        info["success"], info["collision"] ((n_envs,) arrays) the finished episodes'.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from course_lib.algos.gae import compute_gae_torch
from course_lib.algos.ppo import (
    ActorCritic,
    ObsNormalizer,
    RunningMeanStd,
    clipped_surrogate_loss,
    clipped_value_loss,
    mlp,
)


@dataclass
class MAPPOConfig:
    """Hyperparameters; the defaults train the lecture's Code 3 task (see the notebook)."""

    n_envs: int = 16                  # environment copies stepped as one batch
    n_steps: int = 50                 # joint steps per copy per rollout (T): one episode
    total_steps: int = 100_000        # joint environment steps (each moves all agents once)
    gamma: float = 0.95               # discount γ, eq. (1)
    lam: float = 0.95                 # GAE's λ, eq. (40)
    n_epochs: int = 10                # passes over each rollout
    n_minibatches: int = 2            # minibatches per pass (over (t, env); all agents together)
    lr: float = 1e-3                  # Adam step size α = β of eqs. (29), (36)
    clip: float = 0.2                 # ε of eqs. (27)–(28)
    clip_value: float | None = 0.2    # ε of eq. (35); None: the plain squared error, eq. (34)
    ent_coef: float = 0.0             # c_e: weight of the entropy bonus H[π_θ]
    vf_coef: float = 0.5              # c_v: weight of the value loss
    max_grad_norm: float = 0.5        # clip the gradient's global norm
    share_parameters: bool = True     # one θ, φ for all agents (True) or θ_i, φ_i per agent
    centralized_critic: bool = False  # V(s) on the global state (CTDE) instead of V(s_i)
    agent_id: bool = True             # append a one-hot agent index to shared networks' inputs
    norm_obs: bool = True             # running normalization of observations / states
    norm_reward: bool = True          # scale rewards by the running std of the return
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = -0.5        # initial log σ of the Gaussian policy
    env_kwargs: dict = field(default_factory=dict)  # passed to the batched environment
    eval_every: int = 0               # evaluate the deterministic policy every this many updates (0: never)
    eval_episodes: int = 100          # episodes per evaluation (fixed seeds, see evaluate())
    torch_threads: int = 1            # small MLPs run fastest (and reproducibly) on one thread

    def __post_init__(self):
        for name in ("n_envs", "n_steps", "total_steps", "n_epochs", "n_minibatches", "torch_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"MAPPOConfig.{name} must be a positive integer, got {v!r}")
        for name in ("eval_every", "eval_episodes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"MAPPOConfig.{name} must be a non-negative integer, got {v!r}")
        if self.n_envs * self.n_steps < self.n_minibatches:
            raise ValueError(f"MAPPOConfig: n_minibatches={self.n_minibatches} is more than the "
                             f"{self.n_envs * self.n_steps} samples of a rollout")
        for name in ("gamma", "lam"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MAPPOConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.clip < 1.0:
            raise ValueError(f"MAPPOConfig.clip must be in (0, 1), got {self.clip}")
        if self.clip_value is not None and not self.clip_value > 0:
            raise ValueError(f"MAPPOConfig.clip_value must be positive or None, got {self.clip_value}")
        self.hidden = tuple(self.hidden)
        self.env_kwargs = dict(self.env_kwargs)


# ------------------------------------------------------------------------------------------
# The networks
# ------------------------------------------------------------------------------------------


class GaussianPolicy(ActorCritic):
    """π_θ(a|s_i) = N(μ_θ(s_i), diag σ²): lecture 04's Gaussian policy, without its critic.

    ``dist``, ``log_prob`` and ``entropy`` are :class:`course_lib.algos.ppo.ActorCritic`'s.
    The critic lives apart here because in MAPPO it may see more than the actor (CTDE).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden=(64, 64), log_std_init: float = 0.0):
        super().__init__(obs_dim, act_dim, hidden, log_std_init)
        del self.v


class MAPPONetworks(nn.Module):
    """The actor(s) π and critic(s) V of N agents.

    ``share_parameters=True``: ``actors`` and ``critics`` each hold ONE network, used for
    every agent (θ and φ of eqs. 23–36). ``False``: one per agent (θ_i, φ_i).
    Inputs: actor ``s_i`` (plus one-hot i when shared and ``agent_id``); critic ``s_i``
    (per-agent, eq. 30) or the global state ``s`` (centralized), plus one-hot i likewise.
    """

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, act_dim: int,
                 hidden=(64, 64), log_std_init: float = 0.0, share_parameters: bool = True,
                 centralized_critic: bool = False, agent_id: bool = True):
        super().__init__()
        self.n_agents, self.share = n_agents, share_parameters
        self.centralized = centralized_critic
        self.use_id = agent_id and share_parameters and n_agents > 1
        extra = n_agents if self.use_id else 0
        n_nets = 1 if share_parameters else n_agents
        critic_in = (state_dim if centralized_critic else obs_dim) + extra
        self.actors = nn.ModuleList(GaussianPolicy(obs_dim + extra, act_dim, hidden, log_std_init)
                                    for _ in range(n_nets))
        self.critics = nn.ModuleList(mlp(critic_in, hidden, 1, out_gain=1.0) for _ in range(n_nets))

    def _with_id(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (..., N, d) -> (..., N, d + N) with the one-hot agent index appended."""
        if not self.use_id:
            return x
        eye = torch.eye(self.n_agents, dtype=x.dtype).expand(*x.shape[:-1], self.n_agents)
        return torch.cat([x, eye], dim=-1)

    def _per_agent(self, nets: nn.ModuleList, x: torch.Tensor, fn) -> torch.Tensor:
        """Apply ``fn(net, x_i)`` for each agent: one batched call when shared, else N calls."""
        if self.share:
            return fn(nets[0], x)
        return torch.stack([fn(nets[i], x[..., i, :]) for i in range(self.n_agents)], dim=-2)

    def dist_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std of π(·|s_i) for obs (..., N, obs_dim): two (..., N, act_dim) tensors."""
        x = self._with_id(obs)
        mu = self._per_agent(self.actors, x, lambda net, xi: net.mu(xi))
        if self.share:
            std = self.actors[0].log_std.exp().expand_as(mu)
        else:
            std = torch.stack([a.log_std.exp() for a in self.actors]).expand_as(mu)
        return mu, std

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``log π(a_i|s_i)`` for every agent: (..., N), using ActorCritic.log_prob."""
        x = self._with_id(obs)
        if self.share:
            return self.actors[0].log_prob(x, act)
        return torch.stack([self.actors[i].log_prob(x[..., i, :], act[..., i, :])
                            for i in range(self.n_agents)], dim=-1)

    def entropy(self) -> torch.Tensor:
        """Mean entropy over agents of the (state-independent) Gaussian."""
        return torch.stack([a.entropy() for a in self.actors]).mean()

    def value(self, obs: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """V for every agent, (..., N): V(s_i) from obs, or V(s) from the global state."""
        if self.centralized:
            if state is None:
                raise ValueError("a centralized critic needs the global state")
            x = state.unsqueeze(-2).expand(*state.shape[:-1], self.n_agents, state.shape[-1])
        else:
            x = obs
        x = self._with_id(x)
        return self._per_agent(self.critics, x, lambda net, xi: net(xi)).squeeze(-1)


# ------------------------------------------------------------------------------------------
# One minibatch step: PPO's two losses, summed over agents
# ------------------------------------------------------------------------------------------


def mappo_minibatch_update(nets: MAPPONetworks, optimizer: torch.optim.Optimizer, obs, state, act,
                           old_log_prob, advantages, returns, old_values, clip: float,
                           clip_value: float | None, vf_coef: float, ent_coef: float,
                           max_grad_norm: float) -> dict:
    """One gradient step on ``−L^CLIP(θ) + c_v L^CLIP(φ) − c_e H`` (eqs. 27, 35, 29, 36).

    Every tensor has a leading minibatch axis and an agent axis: obs (B, N, obs_dim),
    state (B, state_dim) or None, act (B, N, act_dim), the rest (B, N). The losses are
    lecture 04's, applied to all B·N agent-samples at once (flattened), so the shared θ
    receives the gradient of every agent's term. Advantages are normalized over the
    minibatch (all agents together).
    """
    log_prob = nets.log_prob(obs, act)
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    policy_loss = clipped_surrogate_loss(log_prob.reshape(-1), old_log_prob.reshape(-1),
                                         adv.reshape(-1), clip)                       # eq. (27)
    values = nets.value(obs, state)
    value_loss = clipped_value_loss(values.reshape(-1), old_values.reshape(-1),
                                    returns.reshape(-1), clip_value)                   # eq. (35)
    entropy = nets.entropy()
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(nets.parameters(), max_grad_norm)
    optimizer.step()                                                               # eqs. (29), (36)
    with torch.no_grad():
        log_ratio = log_prob - old_log_prob
        ratio = log_ratio.exp()
        return {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(),
                "entropy": entropy.item(), "approx_kl": ((ratio - 1) - log_ratio).mean().item(),
                "clip_fraction": ((ratio - 1).abs() > clip).float().mean().item()}


def agent_gae(rewards, values, next_values, terminated, truncated, gamma: float, lam: float):
    """GAE (eq. 40) of every agent: ``(advantages, returns)``, each ``(T, n_envs, n_agents)``.

    ``rewards``, ``values``, ``next_values`` are ``(T, n_envs, n_agents)``: agent i's own
    ``r_i``, ``V(s_i)`` (or ``V(s)`` for agent i) and ``V(s_i')``. ``terminated`` and
    ``truncated`` are ``(T, n_envs)``: the episode ends for all agents of a copy at once.
    Each agent gets its own recursion ``Â_i(t) = δ_i(t) + γλ(1 − done_t) Â_i(t+1)`` with
    ``δ_i(t) = r_i(t) + γ V(s_i') − V(s_i)`` (eq. 38): ``compute_gae_torch`` of lecture 02
    treats the trailing agent axis like more environments.
    """
    n_agents = rewards.shape[-1]
    term = torch.as_tensor(terminated)[..., None].expand(*terminated.shape, n_agents)
    trunc = torch.as_tensor(truncated)[..., None].expand(*truncated.shape, n_agents)
    return compute_gae_torch(rewards, values, next_values, term, trunc, gamma, lam)


# ------------------------------------------------------------------------------------------
# The trained agent
# ------------------------------------------------------------------------------------------


@dataclass
class MAPPOAgent:
    """Networks plus the observation/state statistics they were trained with."""

    nets: MAPPONetworks
    obs_norm: ObsNormalizer
    state_norm: ObsNormalizer
    config: MAPPOConfig
    action_low: np.ndarray
    action_high: np.ndarray
    obs_dim: int
    state_dim: int

    def act(self, obs, deterministic: bool = True, generator: torch.Generator | None = None):
        """Actions of all agents from their own observations (decentralized execution).

        ``obs``: an array (n_agents, obs_dim) or (n_envs, n_agents, obs_dim), or a
        PettingZoo dict ``{agent_name: obs}`` in the env's agent order (as the env returns
        it; the order gives the agent index); then a dict of actions comes back, same keys.
        Deterministic: the mean μ_θ(s_i); else a sample. Actions are clipped to the
        action bounds.
        """
        names = None
        if isinstance(obs, dict):
            names = list(obs)
            obs = np.stack([np.asarray(obs[k]) for k in names])
        obs = np.asarray(obs, dtype=np.float64)
        n = self.nets.n_agents
        if obs.ndim not in (2, 3) or obs.shape[-2:] != (n, self.obs_dim):
            raise ValueError(f"MAPPOAgent.act: obs must have shape ({n}, {self.obs_dim}) or "
                             f"(n_envs, {n}, {self.obs_dim}), got {obs.shape}")
        single = obs.ndim == 2
        x = obs[None] if single else obs
        z = torch.as_tensor(self.obs_norm(x.reshape(-1, self.obs_dim)).reshape(x.shape))
        with torch.no_grad(), _torch_threads(self.config.torch_threads):
            mu, std = self.nets.dist_params(z)
            a = mu if deterministic else mu + std * torch.randn(mu.shape, generator=generator)
        a = np.clip(a.numpy().astype(np.float64), self.action_low, self.action_high)
        a = a[0] if single else a
        if names is not None:
            return {k: a[i].astype(np.float32) for i, k in enumerate(names)}
        return a

    def save(self, path: str | Path) -> None:
        torch.save({"config": asdict(self.config), "state_dict": self.nets.state_dict(),
                    "obs_rms": self.obs_norm.rms.state(), "state_rms": self.state_norm.rms.state(),
                    "action_low": self.action_low.tolist(), "action_high": self.action_high.tolist(),
                    "n_agents": self.nets.n_agents, "obs_dim": self.obs_dim,
                    "state_dim": self.state_dim}, path)

    @classmethod
    def load(cls, path: str | Path) -> MAPPOAgent:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        c = dict(ck["config"])
        c["hidden"] = tuple(c["hidden"])
        cfg = MAPPOConfig(**c)
        low, high = np.asarray(ck["action_low"]), np.asarray(ck["action_high"])
        nets = _build_networks(cfg, ck["n_agents"], ck["obs_dim"], ck["state_dim"], len(low))
        nets.load_state_dict(ck["state_dict"])
        obs_norm = ObsNormalizer(ck["obs_dim"], cfg.norm_obs)
        obs_norm.rms = RunningMeanStd.from_state(ck["obs_rms"])
        state_norm = ObsNormalizer(ck["state_dim"], cfg.norm_obs)
        state_norm.rms = RunningMeanStd.from_state(ck["state_rms"])
        return cls(nets, obs_norm, state_norm, cfg, low, high, ck["obs_dim"], ck["state_dim"])


def _build_networks(cfg: MAPPOConfig, n_agents: int, obs_dim: int, state_dim: int,
                    act_dim: int) -> MAPPONetworks:
    return MAPPONetworks(n_agents, obs_dim, state_dim, act_dim, cfg.hidden, cfg.log_std_init,
                         cfg.share_parameters, cfg.centralized_critic, cfg.agent_id)


# ------------------------------------------------------------------------------------------
# Environment
# ------------------------------------------------------------------------------------------


def make_env(config: MAPPOConfig, n_envs: int | None = None):
    """The batched position-control environment of lecture 05 with ``config.env_kwargs``."""
    from course_lib.envs.position_control import BatchedPositionControl

    return BatchedPositionControl(n_envs or config.n_envs, **config.env_kwargs)


# ------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------


HISTORY_KEYS = ("steps", "seconds", "episodes", "episode_return", "success_rate", "collision_rate",
                "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
                "explained_variance")
EVAL_KEYS = ("eval_steps", "eval_seconds", "eval_success_rate", "eval_collision_rate", "eval_return")


def train(config: MAPPOConfig | None = None, seed: int = 0, env=None, progress: bool = True,
          callback: Callable[[dict, MAPPOAgent], None] | None = None) -> tuple[MAPPOAgent, dict]:
    """Train MAPPO; returns ``(agent, history)``.

    Args:
        config: hyperparameters (default :class:`MAPPOConfig`).
        seed: seeds torch, the sampling and the environment; same seed, same result on CPU.
        env: a batched environment with the interface of the module docstring (default:
            :func:`make_env` with ``config.env_kwargs``); its ``n_envs`` is used.
        progress: show a tqdm bar.
        callback: ``callback(history, agent)`` after every update.

    ``history`` has one entry per update (lists of floats): ``steps`` (joint env steps so
    far), ``seconds`` (wall time so far), ``episodes`` (finished in this rollout),
    ``episode_return`` (mean over those episodes and agents of an agent's undiscounted
    return, unscaled), ``success_rate``, ``collision_rate`` (from the env's episode
    metrics of the stochastic policy; NaN if no episode ended), ``policy_loss``,
    ``value_loss``, ``entropy``, ``approx_kl``, ``clip_fraction``, ``explained_variance``.
    With ``config.eval_every > 0`` also, before the first update and after every
    ``eval_every`` updates, :func:`evaluate` of the deterministic policy: ``eval_steps``,
    ``eval_seconds``, ``eval_success_rate``, ``eval_collision_rate``, ``eval_return``.
    ``seconds`` and ``eval_seconds`` are training wall time: the evaluations' own time is
    left out.
    """
    cfg = config or MAPPOConfig()
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"train: seed must be a non-negative integer, got {seed!r}")
    with _torch_threads(cfg.torch_threads):
        return _train(cfg, int(seed), env, progress, callback)


@contextmanager
def _torch_threads(n: int):
    """Run a block with ``n`` torch threads, restoring the previous number afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _train(cfg: MAPPOConfig, seed: int, env, progress: bool, callback) -> tuple[MAPPOAgent, dict]:
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    env = env if env is not None else make_env(cfg)
    E, N, T = env.n_envs, env.n_agents, cfg.n_steps
    raw_obs = np.asarray(env.reset(seed=seed), dtype=np.float64)
    raw_state = np.asarray(env.state(), dtype=np.float64)
    obs_dim, state_dim = raw_obs.shape[-1], raw_state.shape[-1]
    act_dim = env.act_dim
    low, high = -np.ones(act_dim), np.ones(act_dim)  # a_i = u_i in [-1, 1]² (eq. 20)

    nets = _build_networks(cfg, N, obs_dim, state_dim, act_dim)
    optim = torch.optim.Adam(nets.parameters(), lr=cfg.lr, eps=1e-5)
    obs_norm, state_norm = ObsNormalizer(obs_dim, cfg.norm_obs), ObsNormalizer(state_dim, cfg.norm_obs)
    ret_rms, running_ret = RunningMeanStd(), np.zeros((E, N))
    agent = MAPPOAgent(nets, obs_norm, state_norm, cfg, low, high, obs_dim, state_dim)

    def normalize(o, s, update):
        z = obs_norm(o.reshape(-1, obs_dim), update=update).reshape(o.shape)  # all agents pooled
        return torch.as_tensor(z), torch.as_tensor(state_norm(s, update=update))

    # rollout buffers, time first: (T, E, N, ...) for agents' data, (T, E, ...) for the state
    b_obs = torch.zeros((T, E, N, obs_dim))
    b_state = torch.zeros((T, E, state_dim))
    b_act = torch.zeros((T, E, N, act_dim))
    b_logp, b_rew, b_val, b_next_val = (torch.zeros((T, E, N)) for _ in range(4))
    b_term, b_trunc = torch.zeros((T, E), dtype=torch.bool), torch.zeros((T, E), dtype=torch.bool)

    n_updates = cfg.total_steps // (E * T)
    if n_updates < 1:
        raise ValueError(f"train: total_steps={cfg.total_steps} is less than one rollout "
                         f"(n_envs * n_steps = {E * T})")
    history: dict[str, list] = {k: [] for k in HISTORY_KEYS + (EVAL_KEYS if cfg.eval_every else ())}
    eval_time = 0.0

    def maybe_evaluate(update: int) -> None:
        nonlocal eval_time
        if not cfg.eval_every or update % cfg.eval_every:
            return
        t0 = time.perf_counter()
        ev = evaluate(agent, cfg.eval_episodes)
        for k, v in (("eval_steps", steps), ("eval_seconds", t0 - t_start - eval_time),
                     ("eval_success_rate", ev["success_rate"]),
                     ("eval_collision_rate", ev["collision_rate"]), ("eval_return", ev["mean_return"])):
            history[k].append(v)
        eval_time += time.perf_counter() - t0

    bar = None
    if progress:
        from tqdm.auto import tqdm

        label = "shared" if cfg.share_parameters else "separate"
        bar = tqdm(total=n_updates * E * T, desc=f"MAPPO ({label})", unit="step", unit_scale=True)
    obs, state = normalize(raw_obs, raw_state, update=True)
    ep_ret = np.zeros((E, N))
    steps, t_start = 0, time.perf_counter()
    maybe_evaluate(0)
    for update in range(n_updates):
        fin_ret, fin_succ, fin_coll = [], [], []
        # ---- 1. rollout: every agent acts with the (shared) policy on its own s_i ------------
        for t in range(T):
            with torch.no_grad():
                mu, std = nets.dist_params(obs)
                a = mu + std * torch.randn(mu.shape, generator=gen)
                b_logp[t] = nets.log_prob(obs, a)
                b_val[t] = nets.value(obs, state)
            b_obs[t], b_state[t], b_act[t] = obs, state, a
            raw_obs, r, term, trunc, info = env.step(np.clip(a.numpy(), low, high))
            raw_obs = np.asarray(raw_obs, dtype=np.float64)
            r = np.asarray(r, dtype=np.float64)
            term, trunc = np.asarray(term, dtype=bool), np.asarray(trunc, dtype=bool)
            ep_ret += r
            done = term | trunc
            if cfg.norm_reward:  # scale rewards by the running std of the discounted return
                running_ret = running_ret * cfg.gamma + r
                ret_rms.update(running_ret.reshape(-1))
                running_ret[done] = 0.0
                r = r / np.sqrt(ret_rms.var + 1e-8)
            next_obs, next_state = normalize(raw_obs, np.asarray(env.state(), dtype=np.float64),
                                             update=True)
            # V(s_{t+1}) of the state this step reached: the bootstrap value at the time limit
            # (eq. 33; GAE ignores it at a termination). At an episode end the env has already
            # reset, so s_{t+1} is the finished episode's last observation, in the info.
            boot_obs, boot_state = next_obs, next_state
            if done.any():
                if not done.all():
                    raise RuntimeError("MAPPO's rollout needs the batched env's copies to end their "
                                       "episodes together (fixed-length episodes)")
                boot_obs, boot_state = normalize(np.asarray(info["final_obs"], dtype=np.float64),
                                                 np.asarray(info["final_state"], dtype=np.float64),
                                                 update=False)
                fin_ret += list(ep_ret.mean(axis=1))
                fin_succ += list(np.asarray(info["success"], dtype=float))
                fin_coll += list(np.asarray(info["collision"], dtype=float))
                ep_ret[:] = 0.0
            with torch.no_grad():
                b_next_val[t] = nets.value(boot_obs, boot_state)
            b_rew[t] = torch.as_tensor(r, dtype=torch.float32)
            b_term[t], b_trunc[t] = torch.as_tensor(term), torch.as_tensor(trunc)
            obs, state = next_obs, next_state
        steps += E * T
        # ---- 2. GAE for every agent: (T, E, N) arrays, time first (eq. 40) --------------------
        adv, ret = agent_gae(b_rew, b_val, b_next_val, b_term, b_trunc, cfg.gamma, cfg.lam)
        # ---- 3. minibatch epochs; a sample is one (t, env) with all its agents ----------------
        f_obs, f_state, f_act = (x.reshape(T * E, *x.shape[2:]) for x in (b_obs, b_state, b_act))
        f_logp, f_adv, f_ret, f_val = (x.reshape(T * E, N) for x in (b_logp, adv, ret, b_val))
        stats: dict[str, list] = {}
        batch = (T * E) // cfg.n_minibatches
        for _epoch in range(cfg.n_epochs):
            perm = torch.randperm(T * E, generator=gen)
            for k in range(cfg.n_minibatches):
                mb = perm[k * batch:(k + 1) * batch]
                s = mappo_minibatch_update(nets, optim, f_obs[mb], f_state[mb], f_act[mb], f_logp[mb],
                                           f_adv[mb], f_ret[mb], f_val[mb], cfg.clip, cfg.clip_value,
                                           cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm)
                for key, v in s.items():
                    stats.setdefault(key, []).append(v)
        # ---- 4. diagnostics --------------------------------------------------------------------
        var_y = f_ret.var().item()
        ev = float("nan") if var_y == 0 else 1.0 - (f_ret - f_val).var().item() / var_y
        nan = float("nan")
        row = {"steps": steps, "seconds": time.perf_counter() - t_start - eval_time,
               "episodes": len(fin_ret),
               "episode_return": float(np.mean(fin_ret)) if fin_ret else nan,
               "success_rate": float(np.mean(fin_succ)) if fin_succ else nan,
               "collision_rate": float(np.mean(fin_coll)) if fin_coll else nan,
               "explained_variance": ev, **{k: float(np.mean(v)) for k, v in stats.items()}}
        for k in HISTORY_KEYS:
            history[k].append(row[k])
        if bar is not None:
            bar.update(E * T)
            bar.set_postfix(ret=f"{row['episode_return']:.1f}", succ=f"{row['success_rate']:.2f}")
        maybe_evaluate(update + 1)
        if callback is not None:
            callback(history, agent)
    if bar is not None:
        bar.close()
    return agent, history


# ------------------------------------------------------------------------------------------
# Evaluation
# ------------------------------------------------------------------------------------------


def evaluate(agent: MAPPOAgent, episodes: int = 100, seed: int = 10_000, env=None,
             deterministic: bool = True) -> dict:
    """Success rate, collision rate and mean return over ``episodes`` episodes.

    Runs the episodes side by side in one batched env (``make_env(agent.config,
    episodes)`` reset with ``seed``, unless ``env`` is given: then ``env.n_envs`` episodes
    at a time until there are enough). Returns ``{"success_rate", "collision_rate",
    "mean_return", "episodes"}``; an agent's return averaged over agents and episodes.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"evaluate: episodes must be a positive integer, got {episodes!r}")
    env = env if env is not None else make_env(agent.config, n_envs=episodes)
    with _torch_threads(agent.config.torch_threads):
        return _evaluate(agent, env, episodes, seed, deterministic)


def _evaluate(agent: MAPPOAgent, env, episodes: int, seed: int, deterministic: bool) -> dict:
    gen = torch.Generator().manual_seed(seed)
    succ, coll, rets = [], [], []
    obs = env.reset(seed=seed)
    total = np.zeros((env.n_envs, env.n_agents))
    while len(succ) < episodes:
        obs, r, term, trunc, info = env.step(agent.act(obs, deterministic, gen))
        total += r
        if np.all(np.asarray(term) | np.asarray(trunc)):  # the env resets itself
            succ += list(np.asarray(info["success"], dtype=float))
            coll += list(np.asarray(info["collision"], dtype=float))
            rets += list(total.mean(axis=1))
            total[:] = 0.0
    return {"success_rate": float(np.mean(succ[:episodes])),
            "collision_rate": float(np.mean(coll[:episodes])),
            "mean_return": float(np.mean(rets[:episodes])), "episodes": episodes}
