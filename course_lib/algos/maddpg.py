"""Multi-Agent DDPG (MADDPG) and independent DDPG, lecture 05 (eqs. 4–18).

Every agent ``i`` has its own deterministic actor ``μ_θi(s_i)`` that sees only
its own observation (decentralized execution) and its own critic. With
``centralized=True`` (MADDPG, centralized training) the critic is
``Q_i(s, a_1, ..., a_N)`` on the joint state ``s = [s_1, ..., s_N]`` (eq. 4:
the concatenated observations of all agents) and the joint action; with
``centralized=False`` (independent DDPG, the decentralized baseline the lecture
contrasts with) it is ``Q_i(s_i, a_i)``: each agent learns as if alone.

The update, for a mini-batch ``B`` of joint transitions ``(s, a, s', r)`` drawn
from the replay buffer ``D`` (eq. 16):

* critic target, eq. (12): ``y_i = r_i + γ (1 - terminated) Q'_i(s', μ'_1(s'_1), ..., μ'_N(s'_N))``
  with the target networks (:func:`critic_targets`);
* critic loss, eqs. (13)/(18): ``L(φ_i) = 1/|B| Σ (y_i - Q_i(s, a))²``, one Adam step (eq. 14);
* actor, eqs. (6)/(17): ascend ``1/|B| Σ ∇_θi μ_θi(s_i) ∇_ai Q_i(s, a)|_{a_i = μ_θi(s_i)}``,
  i.e. minimise ``-Q_i(s, a_1, .., μ_θi(s_i), .., a_N)`` with the *other* agents'
  actions taken from the buffer (:func:`actor_losses`), one Adam step (eq. 7);
* soft target updates, eqs. (8) and (15): ``θ'_i ← τ θ_i + (1 - τ) θ'_i``
  (:func:`course_lib.algos.ddpg.soft_update`, reused from lecture 03).

``shared_actor=True`` gives all agents *one* actor ``μ_θ`` (parameter sharing, the usual
choice for a swarm of identical robots, e.g. lecture 06's pursuers): execution stays
decentralized (agent ``i`` still acts on its own ``s_i`` alone), and the actor's gradient is
the sum of every agent's eq. (17) gradient, so each agent's experience trains the one
policy. ``shared_critic=True`` does the same for the critics: one ``Q_φ`` computes every
``Q_i``, fed ``[s_i, s_-i, a_i, a_-i]`` (agent ``i`` first, :func:`critic_inputs`) so that it
knows whose value it is; for identical agents that is exact (swapping two agents swaps their
``Q_i``), and every agent's transition trains the one critic.

The N actors (and the N critics) are stored as *one* stack of N independent
MLPs (:class:`AgentMLPs`, weights of shape ``(N, in, out)``, evaluated with one
batched matrix product): mathematically the same as N separate networks with N
separate Adam optimizers, but one call instead of N. ``benchmarks/marl.py``
compares it with a plain per-agent loop.

## API (stable)

    from course_lib.algos.maddpg import MADDPGConfig, train, evaluate, MADDPG
    agents, history = train(env, MADDPGConfig(total_steps=30_000), seed=0, progress=False)
    agents.act(obs, explore=False)     # obs: dict agent -> s_i (returns a dict) or an
                                       # array (..., n_agents, obs_dim) (returns (..., n_agents, act_dim))
    evaluate(agents, env, episodes=100, seed=10_000)  # -> dict of rates and per-episode arrays
    agents.save(path); MADDPG.load(path)

``env`` may be

* a PettingZoo ``ParallelEnv`` (one copy, stepped in a loop), or a
  zero-argument callable returning one (``config.n_envs`` copies are made and
  stepped together, :class:`ParallelEnvBatch`); every agent needs ``Box``
  observation spaces of the same shape and ``Box`` action spaces of the same
  shape (actions are produced in ``[-1, 1]^k`` and rescaled to the box's
  bounds); the set of agents is fixed and all agents end an episode at the
  same step (termination or truncation);
* a batched env with the API of
  :class:`course_lib.envs.position_control.BatchedPositionControl` (attributes
  ``n_envs, n_agents, obs_dim, act_dim``; ``reset(seed) -> (n_envs, N, obs_dim)``;
  ``step(actions) -> obs, rewards (n_envs, N), terminated (n_envs,), truncated (n_envs,), infos``
  with auto-reset and ``infos["final_obs"]``). This is the fast path.

``history`` (a dict of numpy arrays, one entry per finished training episode,
in the order they finished): ``episode``, ``env_steps`` (transitions collected
so far, summed over the parallel copies), ``time`` (training wall seconds so
far), ``return`` (episode return averaged over the agents), ``agent_returns``
(``(episodes, N)``), ``critic_loss``/``actor_loss`` (mean of the updates since
the previous episode ended, NaN before learning starts), and every numeric
metric the env reports in its final ``infos`` (e.g. ``success``,
``collision``, ``min_distance`` for position control; for a ParallelEnv the
mean over agents of each numeric scalar in ``infos[agent]``), under its own
name (prefixed ``info_`` if it clashes with one of the names above; NaN for
episodes that did not report it). :func:`evaluate` returns the same per-episode
arrays plus ``mean_return``, ``success_rate``, ``collision_rate`` and
``mean_<metric>`` for the other metrics.

Same seed, same result on CPU (``config.torch_threads`` = 1).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from course_lib.algos.ddpg import _adam, soft_update
from course_lib.algos.replay import ReplayBuffer


@dataclass(frozen=True)
class MADDPGConfig:
    """Hyperparameters of :func:`train`, with their defaults (tuned on 2-agent position control)."""

    total_steps: int = 40_000       # environment transitions to collect (summed over copies)
    n_envs: int = 8                 # copies made when ``env`` is a callable (a batched env brings its own)
    centralized: bool = True        # True: MADDPG's Q_i(s, a_1..a_N); False: independent DDPG's Q_i(s_i, a_i)
    shared_actor: bool = False      # True: one actor μ_θ for all agents (a homogeneous swarm)
    shared_critic: bool = False     # True: one critic Q_φ for all agents, fed agent i's view first
    gamma: float = 0.95             # discount γ, eq. (12)
    tau: float = 0.01               # soft-update rate τ, eqs. (8) and (15)
    batch_size: int = 256           # |B| of eqs. (17)–(18)
    buffer_size: int = 100_000      # capacity of the replay buffer D, eq. (16)
    actor_lr: float = 1e-3          # α of eq. (7) (Adam)
    critic_lr: float = 1e-3         # β of eq. (14) (Adam)
    hidden: tuple[int, ...] = (64, 64)
    action_noise: float = 0.2       # σ of the Gaussian exploration noise added to μ_θi(s_i)
    noise_final: float = 0.05       # σ decays linearly to this value over the training ...
    noise_steps: int | None = None  # ... i.e. over this many transitions (None: total_steps), then stays
    learning_starts: int = 2_000    # uniformly random actions and no updates before this many transitions
    action_reg: float = 1e-3        # weight of the actor's pre-tanh L2 penalty (see actor_losses)
    updates_per_step: int = 1       # gradient steps (of every agent) per step of all copies
    torch_threads: int = 1          # small MLPs are fastest (and reproducible) on one thread

    def __post_init__(self):
        for name in ("total_steps", "n_envs", "batch_size", "buffer_size", "updates_per_step",
                     "torch_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"MADDPGConfig.{name} must be a positive integer, got {v!r}")
        if self.noise_steps is not None and (isinstance(self.noise_steps, bool) or not isinstance(
                self.noise_steps, (int, np.integer)) or self.noise_steps < 1):
            raise ValueError("MADDPGConfig.noise_steps must be a positive integer or None, "
                             f"got {self.noise_steps!r}")
        if isinstance(self.learning_starts, bool) or not isinstance(self.learning_starts, (int, np.integer)) \
                or self.learning_starts < 0:
            raise ValueError("MADDPGConfig.learning_starts must be an integer >= 0, "
                             f"got {self.learning_starts!r}")
        for name in ("centralized", "shared_actor", "shared_critic"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"MADDPGConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"MADDPGConfig.gamma must lie in [0, 1), got {self.gamma!r}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"MADDPGConfig.tau must lie in (0, 1], got {self.tau!r}")
        for name in ("actor_lr", "critic_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MADDPGConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("action_noise", "noise_final", "action_reg"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"MADDPGConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1
                                  for h in self.hidden):
            raise ValueError(f"MADDPGConfig.hidden must be a tuple of layer widths, got {self.hidden!r}")


# -- networks ----------------------------------------------------------------------------------


class AgentMLPs(nn.Module):
    """N independent MLPs (ReLU hidden layers) evaluated at once: input ``(N, B, in)`` -> ``(N, B, out)``.

    Layer ``l`` of agent ``i`` computes ``x W[l][i] + b[l][i]``; the weights are
    initialised per agent like ``torch.nn.Linear`` (uniform in ``±1/√in``).
    ``shared=True`` keeps *one* MLP and applies it to every agent's input (parameter
    sharing: ``W[l]`` has shape ``(1, in, out)``).
    """

    def __init__(self, n_agents: int, sizes: list[int], out_act: Callable | None = None,
                 shared: bool = False):
        super().__init__()
        self.n_agents, self.sizes, self.out_act, self.shared = n_agents, list(sizes), out_act, shared
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        n_nets = 1 if shared else n_agents
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(torch.empty(n_nets, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n_nets, 1, fan_out).uniform_(-bound, bound)))

    def pre_activation(self, x: torch.Tensor) -> torch.Tensor:
        """The output before ``out_act``."""
        shape = x.shape
        if self.shared:  # all agents' inputs through the one network: (N, B, in) -> (1, N·B, in)
            x = x.reshape(1, -1, shape[-1])
        last = len(self.weights) - 1
        for layer, (W, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, W)
            if layer < last:
                x = torch.relu(x)
        return x.reshape(*shape[:-1], x.shape[-1]) if self.shared else x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pre_activation(x)
        return self.out_act(x) if self.out_act is not None else x


# -- the pieces of the update (eqs. 12, 13, 17, 18) ----------------------------------------------


def critic_inputs(s: torch.Tensor, a: torch.Tensor, centralized: bool,
                  own_first: bool = False) -> torch.Tensor:
    """What critic ``i`` sees, stacked over ``i``: ``(N, B, ·)``.

    ``s``: observations ``(B, N, obs_dim)``; ``a``: actions ``(B, N, act_dim)``, or
    ``(N, B, N, act_dim)`` when every critic ``i`` gets its own joint action
    (the actor update, where slot ``i`` holds ``μ_θi(s_i)``).
    Centralized: ``[s_1, ..., s_N, a_1, ..., a_N]`` for every ``i``; decentralized: ``[s_i, a_i]``.
    ``own_first`` (for a critic shared by all agents) puts agent ``i`` first and the others
    after it in their usual order: ``[s_i, s_-i, a_i, a_-i]``, so that one network can tell
    whose value it is computing.
    """
    B, N = s.shape[:2]
    if a.dim() == 3:
        a = a.unsqueeze(0).expand(N, *a.shape)
    if not centralized:
        own = torch.arange(N)
        return torch.cat([s.transpose(0, 1), a[own, :, own]], dim=-1)
    if not own_first:
        joint_s = s.reshape(1, B, -1).expand(N, B, -1)
        return torch.cat([joint_s, a.reshape(N, B, -1)], dim=-1)
    order = own_first_order(N)                                           # row i: i, then the others
    s_i = s[:, order].transpose(0, 1)                                    # (N, B, N, obs_dim)
    a_i = torch.stack([a[i][:, order[i]] for i in range(N)])             # (N, B, N, act_dim)
    return torch.cat([s_i.reshape(N, B, -1), a_i.reshape(N, B, -1)], dim=-1)


def own_first_order(n_agents: int) -> torch.Tensor:
    """``(N, N)`` agent indices: row ``i`` is ``[i, 0, .., i-1, i+1, .., N-1]``."""
    return torch.tensor([[i, *(j for j in range(n_agents) if j != i)] for i in range(n_agents)])


def critic_targets(batch: dict[str, torch.Tensor], actors_targ: nn.Module, critics_targ: nn.Module,
                   gamma: float, centralized: bool, own_first: bool = False) -> torch.Tensor:
    """Eq. (12): ``y_i = r_i + γ (1 - terminated) Q'_i(s', μ'_1(s'_1), ..., μ'_N(s'_N))``, ``(N, B)``.

    No gradient flows through ``y``. ``terminated`` zeroes the bootstrap only
    at a real end of the task, not at a time-limit truncation.
    """
    with torch.no_grad():
        s_next = batch["next_obs"]                                        # (B, N, obs_dim)
        a_next = actors_targ(s_next.transpose(0, 1)).transpose(0, 1)      # a'_j = μ'_j(s'_j)
        q_next = critics_targ(critic_inputs(s_next, a_next, centralized, own_first)).squeeze(-1)
        r = batch["reward"].T                                             # (N, B)
        return r + gamma * (1.0 - batch["terminated"])[None] * q_next


def critic_loss(critics: nn.Module, batch: dict[str, torch.Tensor], y: torch.Tensor,
                centralized: bool, own_first: bool = False) -> torch.Tensor:
    """Eqs. (13)/(18), summed over agents: ``Σ_i 1/|B| Σ_B (y_i - Q_i(s, a))²``.

    Separate critics share no parameters, so the sum's gradient for ``φ_i`` is the
    gradient of agent ``i``'s own loss; a shared critic gets the sum of all of them.
    """
    q = critics(critic_inputs(batch["obs"], batch["action"], centralized, own_first)).squeeze(-1)
    return ((y - q) ** 2).mean(dim=1).sum()


def actor_losses(actors: nn.Module, critics: nn.Module, batch: dict[str, torch.Tensor],
                 centralized: bool, action_reg: float = 0.0, own_first: bool = False) -> torch.Tensor:
    """Eq. (17) as a loss, summed over agents: ``-Σ_i 1/|B| Σ_B Q_i(s, a_1, .., μ_θi(s_i), .., a_N)``.

    For critic ``i`` the joint action is the buffer's, except slot ``i``, which is
    agent ``i``'s current policy; its gradient w.r.t. ``θ_i`` is the chain rule
    of eq. (6), ``∇_θi μ_θi(s_i) ∇_ai Q_i(s, a)``. Only the actors' optimizer steps on it.
    ``action_reg`` adds ``action_reg · mean(pre²)`` on the actor's pre-tanh output
    (as in the MADDPG authors' code): it keeps ``tanh`` out of saturation, where
    the policy gradient vanishes and an agent would get stuck pushing into a wall.
    """
    s, a = batch["obs"], batch["action"]
    N = s.shape[1]
    pre = actors.pre_activation(s.transpose(0, 1))                        # (N, B, act_dim)
    mu = torch.tanh(pre)
    own = torch.eye(N, dtype=torch.bool)[:, None, :, None]                # slot i of critic i
    joint = torch.where(own, mu.transpose(0, 1).unsqueeze(0), a.unsqueeze(0))  # (N, B, N, act)
    q = critics(critic_inputs(s, joint, centralized, own_first)).squeeze(-1)
    return -q.mean(dim=1).sum() + action_reg * (pre ** 2).mean(dim=(1, 2)).sum()


# -- the agents --------------------------------------------------------------------------------


class MADDPG:
    """N actors, N critics, their target networks and optimizers.

    ``centralized`` (from the config) chooses MADDPG's ``Q_i(s, a)`` or
    independent DDPG's ``Q_i(s_i, a_i)``. ``agents`` names the agent axis.
    """

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, config: MADDPGConfig = MADDPGConfig(),
                 agents: list[str] | None = None):
        self.n_agents, self.obs_dim, self.act_dim, self.config = n_agents, obs_dim, act_dim, config
        self.agents = list(agents) if agents is not None else [f"agent_{i}" for i in range(n_agents)]
        if len(self.agents) != n_agents:
            raise ValueError(f"{len(self.agents)} agent names for n_agents={n_agents}")
        q_in = n_agents * (obs_dim + act_dim) if config.centralized else obs_dim + act_dim
        h = list(config.hidden)
        shared = config.shared_actor
        self.actors = AgentMLPs(n_agents, [obs_dim, *h, act_dim], out_act=torch.tanh, shared=shared)
        self.critics = AgentMLPs(n_agents, [q_in, *h, 1], shared=config.shared_critic)
        self.actors_targ = AgentMLPs(n_agents, [obs_dim, *h, act_dim], out_act=torch.tanh, shared=shared)
        self.critics_targ = AgentMLPs(n_agents, [q_in, *h, 1], shared=config.shared_critic)
        self.actors_targ.load_state_dict(self.actors.state_dict())        # θ' = θ, φ' = φ at the start
        self.critics_targ.load_state_dict(self.critics.state_dict())
        self.actors_targ.requires_grad_(False)
        self.critics_targ.requires_grad_(False)
        self.actor_opt = _adam(self.actors.parameters(), config.actor_lr)
        self.critic_opt = _adam(self.critics.parameters(), config.critic_lr)

    def act(self, obs, explore: bool = False, noise: float | None = None,
            rng: np.random.Generator | None = None):
        """Decentralized execution: ``a_i = μ_θi(s_i)`` for every agent (plus noise if ``explore``).

        ``obs`` is a dict agent -> ``s_i`` (returns a dict agent -> action) or an
        array ``(n_agents, obs_dim)`` / ``(n_envs, n_agents, obs_dim)`` (returns
        actions of the same leading shape). ``explore`` adds Gaussian noise of
        std ``noise`` (default ``config.action_noise``) drawn from ``rng``; actions
        stay in ``[-1, 1]``.
        """
        as_dict = isinstance(obs, dict)
        if as_dict:
            missing = [a for a in self.agents if a not in obs]
            if missing:
                raise KeyError(f"act: observations missing for {missing}")
            x = np.stack([np.asarray(obs[a], dtype=np.float32) for a in self.agents])
        else:
            x = np.asarray(obs, dtype=np.float32)
        if x.shape[-2:] != (self.n_agents, self.obs_dim) or x.ndim not in (2, 3):
            raise ValueError(f"act: observations must have shape (n_agents, obs_dim) = "
                             f"({self.n_agents}, {self.obs_dim}) or (n_envs, {self.n_agents}, "
                             f"{self.obs_dim}), got {x.shape}")
        batched = x.reshape(-1, self.n_agents, self.obs_dim)
        with torch.no_grad():
            a = self.actors(torch.as_tensor(batched).transpose(0, 1)).transpose(0, 1).numpy()
        if explore:
            sigma = self.config.action_noise if noise is None else noise
            if rng is None:
                raise ValueError("act(explore=True) needs an rng (numpy Generator)")
            a = np.clip(a + sigma * rng.standard_normal(a.shape), -1.0, 1.0)
        a = a.reshape(*x.shape[:-1], self.act_dim).astype(np.float32)
        return {name: a[i] for i, name in enumerate(self.agents)} if as_dict else a

    def update(self, batch: dict[str, np.ndarray]) -> tuple[float, float]:
        """One mini-batch update of every agent: critics (eqs. 12–14), actors (7, 17), targets (8, 15)."""
        c = self.config
        t = {k: torch.as_tensor(v) for k, v in batch.items()}
        own = c.shared_critic                                          # agent i's view first
        y = critic_targets(t, self.actors_targ, self.critics_targ, c.gamma, c.centralized, own)
        loss_q = critic_loss(self.critics, t, y, c.centralized, own)
        self.critic_opt.zero_grad()
        loss_q.backward()
        self.critic_opt.step()
        loss_mu = actor_losses(self.actors, self.critics, t, c.centralized, c.action_reg, own)
        self.actor_opt.zero_grad()
        loss_mu.backward()
        self.actor_opt.step()
        soft_update(self.critics_targ, self.critics, c.tau)             # eq. (15)
        soft_update(self.actors_targ, self.actors, c.tau)               # eq. (8)
        return loss_q.item() / self.n_agents, loss_mu.item() / self.n_agents

    # -- checkpoints ---------------------------------------------------------------------
    def save(self, path) -> None:
        """Save networks, targets, optimizers and the configuration to ``path`` (torch format)."""
        cfg = asdict(self.config)
        cfg["hidden"] = list(cfg["hidden"])
        torch.save({"n_agents": self.n_agents, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                    "agents": self.agents, "config": cfg,
                    "actors": self.actors.state_dict(), "critics": self.critics.state_dict(),
                    "actors_targ": self.actors_targ.state_dict(),
                    "critics_targ": self.critics_targ.state_dict(),
                    "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict()},
                   path)

    @classmethod
    def load(cls, path) -> MADDPG:
        """Load a checkpoint written by :meth:`save`."""
        state = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(state, dict) or "actors" not in state or "config" not in state:
            raise ValueError(f"{path} is not a MADDPG checkpoint written by MADDPG.save")
        cfg = dict(state["config"])
        cfg["hidden"] = tuple(cfg["hidden"])
        agent = cls(state["n_agents"], state["obs_dim"], state["act_dim"], MADDPGConfig(**cfg),
                    state["agents"])
        for name in ("actors", "critics", "actors_targ", "critics_targ", "actor_opt", "critic_opt"):
            getattr(agent, name).load_state_dict(state[name])
        return agent


# -- environments: the batched API, and an adapter for PettingZoo Parallel envs ---------------------


class ParallelEnvBatch:
    """Step a list of PettingZoo ``ParallelEnv`` copies as one batched env (the batched API above).

    Checks that all agents have ``Box`` spaces of equal shapes; rescales actions
    from ``[-1, 1]`` to each action box; auto-resets a copy when all its agents
    are done and reports that episode's ``final_obs`` and the numeric scalars of
    its final ``infos`` (averaged over agents) as arrays ``(n_envs,)``.
    """

    def __init__(self, envs: list):
        from gymnasium import spaces

        if not envs:
            raise ValueError("ParallelEnvBatch needs at least one env")
        self.envs = list(envs)
        self.n_envs = len(self.envs)
        e = self.envs[0]
        if not hasattr(e, "possible_agents") or not hasattr(e, "step"):
            raise TypeError(f"expected a PettingZoo ParallelEnv, got {type(e).__name__}")
        self.agents = list(e.possible_agents)
        self.n_agents = len(self.agents)
        obs_spaces = [e.observation_space(a) for a in self.agents]
        act_spaces = [e.action_space(a) for a in self.agents]
        for a, so, sa in zip(self.agents, obs_spaces, act_spaces):
            if not isinstance(so, spaces.Box) or not isinstance(sa, spaces.Box):
                raise TypeError(f"MADDPG needs Box observation and action spaces; {a} has "
                                f"{type(so).__name__} / {type(sa).__name__}")
            if len(so.shape) != 1 or len(sa.shape) != 1:
                raise ValueError(f"MADDPG needs flat (1-D) spaces; {a} has shapes {so.shape} / {sa.shape}")
        if len({s.shape for s in obs_spaces}) > 1 or len({s.shape for s in act_spaces}) > 1:
            raise ValueError("MADDPG here needs the same observation shape and the same action shape "
                             f"for all agents, got {[s.shape for s in obs_spaces]} / "
                             f"{[s.shape for s in act_spaces]}")
        self.obs_dim, self.act_dim = obs_spaces[0].shape[0], act_spaces[0].shape[0]
        self._low = np.stack([s.low for s in act_spaces]).astype(np.float64)
        self._high = np.stack([s.high for s in act_spaces]).astype(np.float64)
        if not (np.all(np.isfinite(self._low)) and np.all(np.isfinite(self._high))):
            raise ValueError("MADDPG needs bounded action boxes (finite low and high)")
        self._unit_box = bool(np.all(self._low == -1.0) and np.all(self._high == 1.0))
        self._last = None

    def _stack(self, d: dict) -> np.ndarray:
        return np.stack([np.asarray(d[a], dtype=np.float32) for a in self.agents])

    def reset(self, seed: int | None = None) -> np.ndarray:
        obs = [env.reset(seed=None if seed is None else seed + k)[0] for k, env in enumerate(self.envs)]
        self._last = np.stack([self._stack(o) for o in obs])
        return self._last.copy()

    def step(self, actions):
        u = np.asarray(actions, dtype=np.float64)
        if u.shape != (self.n_envs, self.n_agents, self.act_dim):
            raise ValueError(f"actions must have shape (n_envs, n_agents, act_dim) = "
                             f"({self.n_envs}, {self.n_agents}, {self.act_dim}), got {u.shape}")
        u = np.clip(u, -1.0, 1.0)
        if not self._unit_box:                                  # rescale [-1, 1] to [low, high]
            u = self._low + (u + 1.0) / 2.0 * (self._high - self._low)
        obs = np.zeros((self.n_envs, self.n_agents, self.obs_dim), dtype=np.float32)
        final = np.zeros_like(obs)
        rew = np.zeros((self.n_envs, self.n_agents), dtype=np.float32)
        term = np.zeros(self.n_envs, dtype=bool)
        trunc = np.zeros(self.n_envs, dtype=bool)
        metrics: dict[str, np.ndarray] = {}
        for k, env in enumerate(self.envs):
            o, r, te, tr, info = env.step({a: u[k, i] for i, a in enumerate(self.agents)})
            done = [bool(te.get(a, False) or tr.get(a, False)) for a in self.agents]
            if any(done) and not all(done):
                raise RuntimeError("MADDPG here needs all agents to end an episode at the same step; "
                                   f"only {[a for a, d in zip(self.agents, done) if d]} ended")
            rew[k] = [float(r.get(a, 0.0)) for a in self.agents]
            final[k] = self._stack(o) if all(a in o for a in self.agents) else self._last[k]
            obs[k] = final[k]
            if all(done):
                term[k] = any(bool(te.get(a, False)) for a in self.agents)
                trunc[k] = not term[k]
                for key, val in _numeric_means(info, self.agents).items():
                    metrics.setdefault(key, np.full(self.n_envs, np.nan))[k] = val
                obs[k] = self._stack(env.reset()[0])
        self._last = obs.copy()
        return obs, rew, term, trunc, {**metrics, "final_obs": final}

    def close(self):
        for env in self.envs:
            env.close()


def _numeric_means(info: dict, agents: list[str]) -> dict[str, float]:
    """Mean over agents of every numeric scalar in ``info[agent]`` (bools count as 0/1)."""
    values: dict[str, list[float]] = {}
    for a in agents:
        for key, val in (info.get(a) or {}).items():
            if isinstance(val, (bool, int, float, np.bool_, np.integer, np.floating)) or \
                    (isinstance(val, np.ndarray) and val.ndim == 0):
                values.setdefault(key, []).append(float(val))
    return {k: float(np.mean(v)) for k, v in values.items()}


def as_batched(env, n_envs: int = 1):
    """The batched view of ``env``: a batched env as is, a ParallelEnv as one copy, a callable
    as ``n_envs`` copies."""
    if hasattr(env, "n_envs") and hasattr(env, "n_agents"):
        return env
    if callable(env) and not hasattr(env, "possible_agents"):
        return ParallelEnvBatch([env() for _ in range(n_envs)])
    return ParallelEnvBatch([env])


def _episode_metrics(infos: dict, n_envs: int) -> dict[str, np.ndarray]:
    """The per-copy numeric arrays ``(n_envs,)`` of a batched env's infos (not final_obs etc.)."""
    out = {}
    for key, val in infos.items():
        arr = np.asarray(val)
        if arr.shape == (n_envs,) and (arr.dtype.kind in "biuf"):
            out[key] = arr.astype(float)
    return out


# -- training and evaluation -------------------------------------------------------------------

_RESERVED = ("episode", "env_steps", "time", "return", "agent_returns", "critic_loss", "actor_loss")


def train(env, config: MADDPGConfig = MADDPGConfig(), seed: int = 0, progress: bool = False,
          desc: str = "MADDPG", callback: Callable[[dict], None] | None = None,
          augment: Callable[[dict, np.random.Generator], dict] | None = None):
    """Train MADDPG (``config.centralized=True``) or independent DDPG; returns ``(agents, history)``.

    ``env``: a batched env, a PettingZoo ParallelEnv, or a callable making one
    (see the module docstring). ``seed`` seeds the networks, the exploration,
    the replay sampling and the env (copy ``k`` gets ``seed + k``).
    ``progress`` shows a tqdm bar; ``callback(history_so_far)`` is called after
    every finished batch of episodes (e.g. a live plot). See the module
    docstring for ``history``. ``augment(batch, rng)``, if given, maps every sampled
    mini-batch to an equally valid one before the update (e.g. a symmetry of the task
    applied to each transition: :func:`course_lib.envs.pursuit_evasion.symmetry_augment`).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not isinstance(config, MADDPGConfig):
        raise TypeError(f"config must be a MADDPGConfig, got {type(config).__name__}")
    c = config
    benv = as_batched(env, c.n_envs)
    n_envs, N, obs_dim, act_dim = benv.n_envs, benv.n_agents, benv.obs_dim, benv.act_dim
    old_threads = torch.get_num_threads()
    torch.set_num_threads(c.torch_threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    agents = MADDPG(N, obs_dim, act_dim, c, getattr(benv, "agents", None))
    buffer = ReplayBuffer(c.buffer_size, {"obs": (N, obs_dim), "action": (N, act_dim), "reward": (N,),
                                          "next_obs": (N, obs_dim), "terminated": ()})
    H: dict[str, list] = {k: [] for k in _RESERVED}
    ep_ret = np.zeros((n_envs, N))
    losses: list[tuple[float, float]] = []
    bar = _progress(c.total_steps, desc) if progress else None
    t0 = time.perf_counter()
    try:
        obs = benv.reset(seed=seed)
        steps = 0
        while steps < c.total_steps:
            if steps < c.learning_starts:                                   # warm-up: random actions
                a = rng.uniform(-1.0, 1.0, (n_envs, N, act_dim)).astype(np.float32)
            else:                                                           # μ_θi(s_i) + noise
                a = agents.act(obs, explore=True, noise=exploration_sigma(c, steps), rng=rng)
            next_obs, r, term, trunc, infos = benv.step(a)
            done = np.asarray(term) | np.asarray(trunc)
            real_next = np.where(done[:, None, None], infos["final_obs"], next_obs) if done.any() \
                else next_obs
            buffer.add_batch(obs=obs, action=a, reward=r, next_obs=real_next,     # eq. (16)
                             terminated=np.asarray(term, dtype=np.float32))
            steps += n_envs
            ep_ret += r
            if steps >= c.learning_starts:
                for _ in range(c.updates_per_step):
                    batch = buffer.sample(c.batch_size, rng)
                    losses.append(agents.update(batch if augment is None else augment(batch, rng)))
            if done.any():
                metrics = _episode_metrics(infos, n_envs)
                loss = np.mean(losses, axis=0) if losses else (np.nan, np.nan)
                elapsed = time.perf_counter() - t0
                for k in np.flatnonzero(done):
                    H["episode"].append(len(H["episode"]))
                    H["env_steps"].append(steps)
                    H["time"].append(elapsed)
                    H["return"].append(ep_ret[k].mean())
                    H["agent_returns"].append(ep_ret[k].copy())
                    H["critic_loss"].append(loss[0])
                    H["actor_loss"].append(loss[1])
                    for key, val in metrics.items():
                        name = f"info_{key}" if key in _RESERVED else key
                        H.setdefault(name, [np.nan] * (len(H["episode"]) - 1)).append(val[k])
                    for col in H.values():            # a metric this episode did not report
                        if len(col) < len(H["episode"]):
                            col.append(np.nan)
                    ep_ret[k] = 0.0
                losses = []
                if bar is not None and "success" in metrics:
                    bar.set_postfix(success=f"{np.mean(H['success'][-50:]):.2f}")
                if callback is not None:
                    callback(H)
            obs = next_obs
            if bar is not None:
                bar.update(n_envs)
    finally:
        if bar is not None:
            bar.close()
        torch.set_num_threads(old_threads)
    history = {k: np.asarray(v, dtype=float) for k, v in H.items()}
    if not len(history["agent_returns"]):
        history["agent_returns"] = np.zeros((0, N))
    return agents, history


def exploration_sigma(config: MADDPGConfig, steps: int) -> float:
    """σ of the exploration noise after ``steps`` transitions: linear from ``action_noise`` to
    ``noise_final`` over ``noise_steps`` transitions (``total_steps`` if None), constant after."""
    frac = min(1.0, steps / (config.noise_steps or config.total_steps))
    return config.action_noise + frac * (config.noise_final - config.action_noise)


def evaluate(agents: MADDPG, env, episodes: int = 100, seed: int = 10_000) -> dict:
    """Run ``episodes`` deterministic episodes (``explore=False``); episode ``j`` uses seed ``seed + j``.

    ``env`` as for :func:`train` (a callable is called once). Returns
    ``return`` (per-episode mean over agents), the per-episode arrays of every
    numeric metric in the final infos (e.g. ``success``, ``collision``), and
    ``<metric>_rate``/``mean_return``: their means.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    benv = as_batched(env, 1)
    n_envs = benv.n_envs
    out: dict[str, list] = {"return": []}
    j = 0
    while j < episodes:
        obs = benv.reset(seed=seed + j)                     # copy k plays episode j + k
        finished = np.zeros(n_envs, dtype=bool)
        ret = np.zeros(n_envs)
        rows: dict[int, dict] = {}
        while not finished.all():
            obs, r, term, trunc, infos = benv.step(agents.act(obs))
            ret += np.where(finished, 0.0, np.asarray(r).mean(axis=1))
            done = (np.asarray(term) | np.asarray(trunc)) & ~finished
            if done.any():
                metrics = _episode_metrics(infos, n_envs)
                for k in np.flatnonzero(done):
                    rows[k] = {"return": ret[k], **{m: v[k] for m, v in metrics.items()}}
                finished |= done
        for k in range(min(n_envs, episodes - j)):
            for key, val in rows[k].items():
                out.setdefault(key, []).append(val)
        j += n_envs
    res = {k: np.asarray(v, dtype=float) for k, v in out.items()}
    summary = {"mean_return": float(res["return"].mean())}
    for k, v in res.items():
        if k != "return":
            summary[f"{k}_rate" if k in ("success", "collision") else f"mean_{k}"] = float(v.mean())
    return {**summary, **res}


def _progress(total: int, desc: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", mininterval=0.5)
