"""Proximal Policy Optimization for continuous actions (lecture 04), in one file.

Read it next to ``notebooks/04_ppo_walker.ipynb``. Equation numbers are those of the
multi-agent lecture (#5), whose eqs. (22)–(40) state PPO for one agent:

* probability ratio         ``r_t(θ) = π_θ(a_t|s_t) / π_θold(a_t|s_t)``  (inside eqs. 25–27)
  the importance weight that turns the old policy's rollout into an estimate for π_θ
* surrogate                 ``L(θ) = E[r_t Â_t]``                                      eq. (26)
* clipped surrogate         ``L^CLIP = E[min(r_t Â_t, clip(r_t, 1−ε, 1+ε) Â_t)]``     eq. (27)
  (the lecture's clip function, eq. (28), maps x > 1+ε to 1−ε: a slip; it is 1+ε)
* value target              ``y_t = Â_t + V_old(s_t)``, the λ-return (lecture 02); it
  replaces eq. (33)'s one-step target ``r_t + γ V(s_{t+1})`` (the same at λ = 0)
* value loss                ``(V − y)²`` eq. (34), or clipped
                            ``max((V − y)², (V_old + clip(V − V_old, −ε, ε) − y)²)``   eq. (35)
* advantages                GAE(γ, λ) from :mod:`course_lib.algos.gae`                 eq. (40)

The loop, top to bottom: collect ``n_steps`` from ``n_envs`` environments with the current
policy; compute GAE (bootstrapping at time-limit truncations from the final observation);
then ``n_epochs`` passes of minibatch gradient steps on ``−L^CLIP + c_v L^V − c_e H``, plus
``c_b L^B`` where ``mean_bound_coef`` c_b > 0: a term of ours, not the lecture's, that pulls
policy means lying outside the action box [−1, 1] back in (:func:`mean_bound_penalty`).
Around it the usual engineering that makes PPO work on a walker: running observation
normalization, reward scaling by the running std of the discounted return, advantage
normalization per minibatch, gradient-norm clipping, a linearly annealed learning rate and
optionally an upper bound on log σ that falls linearly (``log_std_bounds``,
``log_std_max_final``), from the start or from ``log_std_decay_start`` on.

Speed: with rl-zoo's minibatches of 64, a rollout of 65,536 steps means 10,240 gradient steps
on tiny tensors, where launching operations costs more than the arithmetic. Shuffled data is
gathered once per epoch and sliced, the diagnostics come back in one ``tolist()``, and
:func:`clip_grad_norm` skips ``torch.nn.utils.clip_grad_norm_``'s bookkeeping; none of that
changes a bit of the result. For minibatches of at most :data:`COMPILE_MAX_BATCH`,
``PPOConfig(compile=None)`` (the default) also fuses the loss with ``torch.compile``
(:func:`compiled_minibatch_update`) where a C++ compiler is present, which changes the last
bits of floating point; ``compile=False`` keeps the eager update (``benchmarks/RESULTS.md``
has the speeds). The rollout samples actions with :meth:`ActorCritic.sample` and reuses
``V(s_{t+1})`` as the next step's ``V(s_t)``: the same numbers as before, fewer operations.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from course_lib.algos.gae import compute_gae_torch


@dataclass
class PPOConfig:
    """Hyperparameters; the defaults are rl-zoo's for BipedalWalker-v3."""

    env_id: str = "BipedalWalker-v3"
    n_envs: int = 32
    n_steps: int = 2048  # steps per environment per rollout
    total_steps: int = 5_000_000
    gamma: float = 0.999
    lam: float = 0.95
    n_epochs: int = 10
    batch_size: int = 64  # minibatch size
    lr: float = 3e-4
    anneal_lr: bool = False  # decay lr linearly to zero over lr_decay_steps (default: total_steps)
    lr_decay_steps: int | None = None
    clip: float = 0.18  # ε of eq. (27)
    clip_value: float | None = None  # ε of eq. (35); None: the plain squared error
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None  # stop an update's epochs early beyond this approx. KL
    norm_obs: bool = True
    norm_reward: bool = True
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0
    log_std_bounds: tuple[float, float] | None = None  # keep log σ in [lo, hi] (None: free)
    log_std_max_final: float | None = None  # hi falls linearly to this over lr_decay_steps
    log_std_decay_start: int = 0  # ... starting at this step (before it, hi holds)
    mean_bound_coef: float = 0.0  # c_b: penalty on a policy mean outside the action box [-1, 1]
    async_envs: bool = False  # step the environments in worker processes (both cores)
    rollout_workers: int | None = None  # k: k processes collect whole rollouts (ppo_workers.py)
    overlap_rollouts: bool = False  # the workers collect the next rollout during the update
    compile: bool | None = None  # torch.compile the minibatch loss; None: where it pays (see below)
    env_kwargs: dict = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self):
        for name in ("n_envs", "n_steps", "total_steps", "n_epochs", "batch_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"PPOConfig.{name} must be a positive integer, got {v!r}")
        if (self.n_envs * self.n_steps) % self.batch_size:
            raise ValueError(f"PPOConfig: n_envs * n_steps = {self.n_envs * self.n_steps} must be "
                             f"a multiple of batch_size = {self.batch_size}")
        for name in ("gamma", "lam"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"PPOConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.clip < 1.0:
            raise ValueError(f"PPOConfig.clip must be in (0, 1), got {self.clip}")
        k = self.rollout_workers
        if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer))
                              or not 1 <= k <= self.n_envs):
            raise ValueError(f"PPOConfig.rollout_workers must be None or an integer from 1 to "
                             f"n_envs = {self.n_envs}, got {k!r}")
        if not isinstance(self.overlap_rollouts, (bool, np.bool_)):
            raise ValueError(f"PPOConfig.overlap_rollouts must be True or False, "
                             f"got {self.overlap_rollouts!r}")
        if self.overlap_rollouts and k is None:
            raise ValueError("PPOConfig.overlap_rollouts needs rollout_workers (the processes that "
                             "collect the next rollout while the learner updates)")
        if k is not None and self.async_envs:
            raise ValueError("PPOConfig: rollout_workers and async_envs are two ways of using the "
                             "cores; choose one")
        s = self.log_std_decay_start
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 or (
                s >= (self.lr_decay_steps or self.total_steps)):
            raise ValueError(f"PPOConfig.log_std_decay_start must be an integer step from 0 to below the "
                             f"σ schedule's end (lr_decay_steps or total_steps), got {s!r}")
        if s and self.log_std_max_final is None:
            raise ValueError("PPOConfig.log_std_decay_start needs log_std_max_final (where σ's bound "
                             "falls to)")
        c = self.mean_bound_coef
        if isinstance(c, bool) or not isinstance(c, (int, float, np.floating)) or not 0.0 <= c < np.inf:
            raise ValueError(f"PPOConfig.mean_bound_coef must be a finite number >= 0, got {c!r}")
        self.hidden = tuple(self.hidden)


# ------------------------------------------------------------------------------------------
# Running statistics (observation normalization, reward scaling)
# ------------------------------------------------------------------------------------------


class RunningMeanStd:
    """Mean and variance of a stream of batches (parallel Welford / Chan et al.)."""

    def __init__(self, shape=()):
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        b_mean, b_var, b_n = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta, n = b_mean - self.mean, self.count + b_n
        self.mean = self.mean + delta * b_n / n
        self.var = (self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / n) / n
        self.count = n

    def state(self) -> dict:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count}

    @classmethod
    def from_state(cls, d: dict) -> RunningMeanStd:
        r = cls()
        r.mean, r.var, r.count = np.asarray(d["mean"]), np.asarray(d["var"]), float(d["count"])
        return r


class ObsNormalizer:
    """``(o − μ) / sqrt(σ² + 1e-8)``, clipped to ±10; statistics frozen when not training."""

    def __init__(self, shape, enabled: bool = True):
        self.rms, self.enabled = RunningMeanStd(shape), enabled

    def __call__(self, obs: np.ndarray, update: bool = False) -> np.ndarray:
        if not self.enabled:
            return np.asarray(obs, dtype=np.float32)
        if update:
            self.rms.update(obs)
        return np.clip((obs - self.rms.mean) / np.sqrt(self.rms.var + 1e-8), -10, 10).astype(np.float32)


# ------------------------------------------------------------------------------------------
# The agent: a Gaussian policy with state-independent log-std, and a value network
# ------------------------------------------------------------------------------------------


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, out_gain: float) -> nn.Sequential:
    layers, last = [], n_in
    for h in hidden:
        lin = nn.Linear(last, h)
        nn.init.orthogonal_(lin.weight, np.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.Tanh()]
        last = h
    out = nn.Linear(last, n_out)
    nn.init.orthogonal_(out.weight, out_gain)
    nn.init.zeros_(out.bias)
    return nn.Sequential(*layers, out)


_HALF_LOG_2PI = 0.5 * float(np.log(2 * np.pi))


class ActorCritic(nn.Module):
    """π_θ(a|s) = N(μ_θ(s), diag(exp(log σ))²) and V_φ(s), two separate networks."""

    def __init__(self, obs_dim: int, act_dim: int, hidden=(64, 64), log_std_init: float = 0.0,
                 log_std_bounds: tuple[float, float] | None = None):
        super().__init__()
        self.mu = mlp(obs_dim, hidden, act_dim, out_gain=0.01)
        self._log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))
        self.bounds = log_std_bounds
        self.v = mlp(obs_dim, hidden, 1, out_gain=1.0)

    @property
    def bounds(self) -> tuple[float, float] | None:
        """``(lo, hi)`` on log σ, or None. A σ schedule sets new ones every update."""
        return self._bounds

    @bounds.setter
    def bounds(self, value) -> None:
        # kept twice: as numbers, and as a tensor the clamp reads, updated in place, so that a
        # compiled loss (torch.compile) sees no new constant, and compiles once, when σ's bound
        # moves every update (as Python numbers they were part of its guards: one compilation
        # per update until dynamo gave up)
        self._bounds = None if value is None else tuple(value)
        if "_bounds_t" not in self._buffers:
            self.register_buffer("_bounds_t", None, persistent=False)
        t = None if value is None else torch.tensor(self._bounds, dtype=torch.float32)
        if t is None or self._buffers["_bounds_t"] is None:
            self._buffers["_bounds_t"] = t
        else:
            self._buffers["_bounds_t"].copy_(t)

    @property
    def log_std(self) -> torch.Tensor:
        """log σ, clamped to ``log_std_bounds`` if given (exploration neither dies nor explodes)."""
        if self._bounds_t is None:
            return self._log_std
        return self._log_std.clamp(self._bounds_t[0], self._bounds_t[1])

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.mu(obs), self.log_std.exp())

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None):
        """``(a, log π_θ(a|s))`` with ``a = μ_θ(s) + σ ξ``, ``ξ ~ N(0, I)`` drawn from ``generator``.

        The same numbers as sampling ``self.dist(obs)`` and taking its ``log_prob`` (the same
        operations in the same order), without building a distribution object every step.
        """
        mu, log_std = self.mu(obs), self.log_std
        std = log_std.exp()
        a = mu + std * torch.randn(mu.shape, generator=generator)
        log_prob = -((a - mu) ** 2) / (2 * std**2) - std.log() - _HALF_LOG_2PI
        return a, log_prob.sum(-1)

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """``log π_θ(a|s)``: the diagonal Gaussian density, summed over action dimensions.

        ``log N(a; μ, σ²) = −½ ((a − μ)/σ)² − log σ − ½ log 2π`` per dimension. (The same
        as ``self.dist(obs).log_prob(act).sum(-1)``, written out: it is also faster.)
        """
        return self.log_prob_of_mean(self.mu(obs), act)

    def log_prob_of_mean(self, mu: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """:meth:`log_prob` from the means ``μ_θ(s)`` already computed."""
        z = (act - mu) / self.log_std.exp()
        return (-0.5 * z**2 - self.log_std - _HALF_LOG_2PI).sum(-1)

    def entropy(self) -> torch.Tensor:
        """Entropy of the Gaussian, ``Σ (½ + ½ log 2π + log σ)``; state-independent here."""
        return (0.5 + _HALF_LOG_2PI + self.log_std).sum()

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.v(obs).squeeze(-1)


# ------------------------------------------------------------------------------------------
# The two losses (exercise 4 asks for these)
# ------------------------------------------------------------------------------------------


def clipped_surrogate_loss(log_prob: torch.Tensor, old_log_prob: torch.Tensor,
                           advantages: torch.Tensor, clip: float) -> torch.Tensor:
    """``−L^CLIP``, eq. (27), to be minimized: ``−mean(min(r Â, clip(r, 1−ε, 1+ε) Â))``."""
    ratio = torch.exp(log_prob - old_log_prob)  # r_t(θ), the importance weight of eqs. (25)–(26)
    unclipped = ratio * advantages
    clipped = torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * advantages  # eq. (28), corrected
    return -torch.min(unclipped, clipped).mean()


def clipped_value_loss(values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor,
                       clip: float | None) -> torch.Tensor:
    """Eq. (35): ``½ mean(max((V − y)², (V_old + clip(V − V_old, −ε, ε) − y)²))``.

    With ``clip=None`` the plain ``½ mean((V − y)²)`` of eq. (34).
    """
    loss = (values - returns) ** 2
    if clip is not None:
        v_clipped = old_values + torch.clamp(values - old_values, -clip, clip)
        loss = torch.max(loss, (v_clipped - returns) ** 2)
    return 0.5 * loss.mean()


def mean_bound_penalty(mu: torch.Tensor) -> torch.Tensor:
    """``L^B = mean_i Σ_j max(0, |μ_j(s_i)| − 1)²``: how far the policy's means lie outside [−1, 1].

    The environment clips actions to the box. Where a mean lies beyond it, nearly every sample
    around it is clipped to the same full torque, the advantages cannot tell those samples apart,
    and the surrogate has no gradient there to pull the mean back; the deterministic policy (the
    mean, clipped) then applies full torque. ``PPOConfig.mean_bound_coef`` weighs this term.
    """
    return torch.relu(mu.abs() - 1.0).pow(2).sum(-1).mean()


def ppo_loss(net: ActorCritic, obs, act, old_log_prob, advantages, returns, old_values, clip: float,
             clip_value: float | None, vf_coef: float, ent_coef: float,
             bound_coef: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The loss ``−L^CLIP + c_v L^V − c_e H`` of one minibatch (eqs. 27, 35 and the entropy bonus),
    with the minibatch's advantages normalized to mean 0 and std 1.

    ``bound_coef`` c_b > 0 adds ``c_b L^B``, :func:`mean_bound_penalty`: it pulls means that
    lie outside the action box back to where the advantages can move them.

    Returns ``(loss, diagnostics)``, the diagnostics a tensor in the order of :data:`DIAGNOSTICS`.
    """
    mu = net.mu(obs)
    log_prob = net.log_prob_of_mean(mu, act)
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)  # advantage normalization
    policy_loss = clipped_surrogate_loss(log_prob, old_log_prob, adv, clip)
    value_loss = clipped_value_loss(net.value(obs), old_values, returns, clip_value)
    entropy = net.entropy()
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
    if bound_coef:
        loss = loss + bound_coef * mean_bound_penalty(mu)
    with torch.no_grad():
        log_ratio = log_prob - old_log_prob
        ratio = log_ratio.exp()
        approx_kl = ((ratio - 1) - log_ratio).mean()  # a low-variance KL estimate
        clip_fraction = ((ratio - 1).abs() > clip).float().mean()
        diagnostics = torch.stack([policy_loss, value_loss, entropy, approx_kl, clip_fraction])
    return loss, diagnostics


DIAGNOSTICS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


def ppo_minibatch_update(net: ActorCritic, optimizer: torch.optim.Optimizer, obs, act, old_log_prob,
                         advantages, returns, old_values, clip: float, clip_value: float | None,
                         vf_coef: float, ent_coef: float, max_grad_norm: float,
                         bound_coef: float = 0.0) -> dict:
    """One gradient step of PPO on a minibatch; returns its diagnostics as floats.

    Minimizes :func:`ppo_loss` with the gradient's norm clipped to ``max_grad_norm``.
    """
    loss, diagnostics = ppo_loss(net, obs, act, old_log_prob, advantages, returns, old_values, clip,
                                 clip_value, vf_coef, ent_coef, bound_coef)
    return _gradient_step(net, optimizer, loss, diagnostics, max_grad_norm)


def _gradient_step(net, optimizer, loss, diagnostics, max_grad_norm: float) -> dict:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    clip_grad_norm(list(net.parameters()), max_grad_norm)
    optimizer.step()
    return dict(zip(DIAGNOSTICS, diagnostics.tolist()))


def clip_grad_norm(params: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scale the gradients so that their joint L2 norm is at most ``max_norm``; returns the norm.

    The same operations as ``torch.nn.utils.clip_grad_norm_`` (bit for bit), without its
    per-call bookkeeping, which costs more than the arithmetic on networks this small.
    """
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.tensor(0.0)
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, (max_norm / (total + 1e-6)).clamp(max=1.0))
    return total


def compiled_minibatch_update(fallback: bool = False) -> Callable:
    """:func:`ppo_minibatch_update` with :func:`ppo_loss` compiled by ``torch.compile``.

    The same maths, fused into a few kernels: the small networks' update is dominated by the
    overhead of launching many tiny operations, which fusion removes. The first call compiles
    (some seconds); the results differ from the eager ones only in the last bits of floating point.
    With ``fallback=True`` a compilation that fails says so and the update runs eagerly instead.
    """
    loss_fn = torch.compile(ppo_loss, dynamic=False)
    state = {"first": True}

    def update(net, optimizer, obs, act, old_log_prob, advantages, returns, old_values, clip,
               clip_value, vf_coef, ent_coef, max_grad_norm, bound_coef=0.0):
        nonlocal loss_fn
        args = (net, obs, act, old_log_prob, advantages, returns, old_values, clip, clip_value,
                vf_coef, ent_coef, bound_coef)
        if state["first"]:
            state["first"] = False
            try:
                loss, diagnostics = loss_fn(*args)
            except Exception as exc:  # noqa: BLE001 - any compiler failure: run eagerly
                if not fallback:
                    raise
                print(f"PPO: torch.compile failed ({type(exc).__name__}: {str(exc).splitlines()[0][:120]}); "
                      "the minibatch update runs eagerly instead (same maths, slower)")
                loss_fn = ppo_loss
                loss, diagnostics = loss_fn(*args)
        else:
            loss, diagnostics = loss_fn(*args)
        return _gradient_step(net, optimizer, loss, diagnostics, max_grad_norm)

    return update


#: ``PPOConfig(compile=None)`` compiles the update for minibatches up to this size: measured on
#: the walker's 64 x 64 networks (benchmarks/RESULTS.md), fusion makes a minibatch of 64 about
#: 1.6x faster, while from 512 on the arithmetic dominates and compiling gains nothing.
COMPILE_MAX_BATCH = 256


def cxx_compiler() -> str | None:
    """The C++ compiler ``torch.compile`` needs on CPU (``$CXX``, else c++, g++, clang++), or None."""
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def choose_update(config: PPOConfig) -> Callable:
    """The minibatch update ``train`` uses: compiled or eager, as ``config.compile`` says.

    ``compile=None`` (the default) compiles where it pays, minibatches of at most
    :data:`COMPILE_MAX_BATCH`, if a C++ compiler is present, and otherwise says that it runs
    eagerly. ``compile=True`` without a compiler is an error; ``False`` is always eager.
    """
    wanted = config.batch_size <= COMPILE_MAX_BATCH if config.compile is None else config.compile
    if not wanted:
        return ppo_minibatch_update
    if cxx_compiler() is None:
        if config.compile:
            raise RuntimeError("PPOConfig(compile=True) needs a C++ compiler for torch.compile on CPU "
                               "(none found: set CXX or install g++), or use compile=False")
        print("PPO: no C++ compiler found, so the minibatch update runs eagerly (same maths, slower "
              "on small minibatches); install g++ to compile it")
        return ppo_minibatch_update
    return compiled_minibatch_update(fallback=config.compile is None)


# ------------------------------------------------------------------------------------------
# Environments
# ------------------------------------------------------------------------------------------


def make_env(env_id: str, env_kwargs: dict | None = None) -> gym.Env:
    """``gym.make(env_id)``; a dict observation (a goal-conditioned task) is flattened."""
    env = gym.make(env_id, **(env_kwargs or {}))
    if isinstance(env.observation_space, gym.spaces.Dict):
        env = gym.wrappers.FlattenObservation(env)
    return env


def make_vec_env(env_id: str, n_envs: int, seed: int, async_envs: bool = False,
                 env_kwargs: dict | None = None):
    """A gymnasium vector env that resets finished sub-envs in the same step.

    The observation of a finished episode is then in ``info["final_obs"]``: we need it to
    bootstrap the value at a time-limit truncation.
    """
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    if async_envs:  # the sub-envs stepped in worker processes (both cores); same results
        from course_lib.envs.vector import ParallelVectorEnv

        env = ParallelVectorEnv(env_id, n_envs, env_kwargs=env_kwargs)
    else:
        env = SyncVectorEnv([lambda: make_env(env_id, env_kwargs) for _ in range(n_envs)],
                            autoreset_mode=AutoresetMode.SAME_STEP)
    env.action_space.seed(seed)
    return env


# ------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------


@dataclass
class PPOAgent:
    """What training produces: the networks and the observation statistics."""

    net: ActorCritic
    obs_norm: ObsNormalizer
    config: PPOConfig
    action_low: np.ndarray
    action_high: np.ndarray

    def act(self, obs: np.ndarray, deterministic: bool = True,
            generator: torch.Generator | None = None) -> np.ndarray:
        """Actions for a batch (or one) of raw observations, clipped to the action space."""
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        x = torch.as_tensor(self.obs_norm(np.atleast_2d(obs)))
        with torch.no_grad():
            d = self.net.dist(x)
            a = d.mean if deterministic else d.mean + d.stddev * torch.randn(
                d.mean.shape, generator=generator)
        a = np.clip(a.numpy(), self.action_low, self.action_high)
        return a[0] if single else a

    def save(self, path: str | Path) -> None:
        torch.save({"config": asdict(self.config), "state_dict": self.net.state_dict(),
                    "obs_rms": self.obs_norm.rms.state(), "norm_obs": self.obs_norm.enabled,
                    "log_std_bounds_now": None if self.net.bounds is None else list(self.net.bounds),
                    "action_low": self.action_low.tolist(),
                    "action_high": self.action_high.tolist()}, path)

    @classmethod
    def load(cls, path: str | Path) -> PPOAgent:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        c = dict(ck["config"])
        c["hidden"] = tuple(c["hidden"])
        if c.get("log_std_bounds") is not None:
            c["log_std_bounds"] = tuple(c["log_std_bounds"])
        cfg = PPOConfig(**c)
        low, high = np.asarray(ck["action_low"]), np.asarray(ck["action_high"])
        obs_dim = len(ck["obs_rms"]["mean"])
        net = ActorCritic(obs_dim, len(low), cfg.hidden, cfg.log_std_init, cfg.log_std_bounds)
        net.load_state_dict({("_log_std" if k == "log_std" else k): v  # older checkpoints
                             for k, v in ck["state_dict"].items()})
        if ck.get("log_std_bounds_now") is not None:  # where a σ schedule had brought them
            net.bounds = tuple(ck["log_std_bounds_now"])
        norm = ObsNormalizer(obs_dim, ck["norm_obs"])
        norm.rms = RunningMeanStd.from_state(ck["obs_rms"])
        return cls(net, norm, cfg, low, high)


def train(config: PPOConfig, progress: bool = True,
          callback: Callable[[dict, PPOAgent], None] | None = None,
          update_fn: Callable | None = None, init: PPOAgent | None = None) -> tuple[PPOAgent, dict]:
    """Train PPO; returns ``(agent, history)``.

    ``history`` has one entry per update (lists): ``steps``, ``episode_return`` (mean
    undiscounted return of the episodes finished during the rollout, NaN if none),
    ``episode_length``, ``episodes``, ``approx_kl``, ``clip_fraction``,
    ``explained_variance``, ``entropy``, ``policy_loss``, ``value_loss``, ``fps``, ``lr``,
    ``seconds`` (wall time so far); and ``all_returns``, the return of every finished
    episode in order. ``callback(history, agent)`` is called after every update (e.g. to
    evaluate or to draw a live curve). ``update_fn`` replaces :func:`ppo_minibatch_update`
    (same signature; exercise 4-3). ``init`` continues from a trained agent (its networks
    and observation statistics). Deterministic per seed on CPU.
    """
    update_fn = update_fn or choose_update(config)
    cfg = config
    torch.manual_seed(cfg.seed)
    rng = torch.Generator().manual_seed(cfg.seed)
    workers = None
    if cfg.rollout_workers:  # whole rollouts collected by worker processes (ppo_workers.py)
        from course_lib.algos.ppo_workers import RolloutWorkers

        probe = make_env(cfg.env_id, cfg.env_kwargs)
        obs_dim, act_space = probe.observation_space.shape[0], probe.action_space
        probe.close()
        env = None
    else:
        env = make_vec_env(cfg.env_id, cfg.n_envs, cfg.seed, cfg.async_envs, cfg.env_kwargs)
        obs_dim = env.single_observation_space.shape[0]
        act_space = env.single_action_space
    act_dim = act_space.shape[0]
    bound_kw = {}
    if cfg.mean_bound_coef:
        if not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
            raise ValueError(f"PPOConfig.mean_bound_coef penalizes means outside [-1, 1], but {cfg.env_id}'s "
                             f"actions are in [{act_space.low}, {act_space.high}]")
        bound_kw = {"bound_coef": float(cfg.mean_bound_coef)}
    net = ActorCritic(obs_dim, act_dim, cfg.hidden, cfg.log_std_init, cfg.log_std_bounds)
    if init is not None:  # continue from a trained agent: its weights and observation statistics
        net.load_state_dict(init.net.state_dict())
        if init.obs_norm.enabled != cfg.norm_obs:
            raise ValueError("init agent and config disagree on observation normalization")
    try:  # the fused CPU/GPU kernel is a quarter faster on these small networks
        optim = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - older torch
        optim = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    obs_norm = ObsNormalizer(obs_dim, cfg.norm_obs)
    if init is not None:
        obs_norm.rms = RunningMeanStd.from_state(init.obs_norm.rms.state())
    ret_rms, running_ret = RunningMeanStd(), np.zeros(cfg.n_envs)
    agent = PPOAgent(net, obs_norm, cfg, act_space.low.astype(np.float64),
                     act_space.high.astype(np.float64))

    N, T = cfg.n_envs, cfg.n_steps
    buf_obs = torch.zeros((T, N, obs_dim))
    buf_act = torch.zeros((T, N, act_dim))
    buf_logp, buf_rew, buf_val, buf_next_val = (torch.zeros((T, N)) for _ in range(4))
    buf_term, buf_trunc = torch.zeros((T, N), dtype=torch.bool), torch.zeros((T, N), dtype=torch.bool)

    if cfg.rollout_workers:
        workers = RolloutWorkers(cfg.env_id, N, int(cfg.rollout_workers), cfg.seed, cfg.hidden,
                                 cfg.env_kwargs)
        raw_obs = workers.initial_obs
    else:
        raw_obs, _ = env.reset(seed=[cfg.seed + i for i in range(N)])
    obs = obs_norm(raw_obs, update=True)
    ep_ret, ep_len = np.zeros(N), np.zeros(N, dtype=int)
    n_updates = cfg.total_steps // (N * T)
    if n_updates < 1:
        raise ValueError(f"total_steps={cfg.total_steps} is less than one rollout "
                         f"(n_envs * n_steps = {N * T})")
    keys = ("steps", "episode_return", "episode_length", "episodes", "approx_kl", "clip_fraction",
            "explained_variance", "entropy", "policy_loss", "value_loss", "fps", "lr", "seconds",
            "all_returns")
    history: dict[str, list] = {k: [] for k in keys}
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_updates * N * T, desc=f"PPO {cfg.env_id}", unit="step", unit_scale=True)
    steps = 0
    horizon = cfg.lr_decay_steps or n_updates * N * T  # of the lr annealing and the σ schedule
    lo, hi = cfg.log_std_bounds or (-np.inf, cfg.log_std_init)
    try:
        for update in range(n_updates):
            t0 = time.perf_counter()
            lr = cfg.lr * max(0.0, 1.0 - update * N * T / horizon) if cfg.anneal_lr else cfg.lr
            for g in optim.param_groups:
                g["lr"] = lr
            if cfg.log_std_max_final is not None:  # the upper bound on log σ: a linear schedule
                start = cfg.log_std_decay_start
                frac = min(1.0, max(0.0, update * N * T - start) / max(1, horizon - start))
                net.bounds = (lo, hi + (cfg.log_std_max_final - hi) * frac)
            finished = []
            # ---- 1. collect a rollout with the current policy --------------------------------
            if workers is not None:
                finished += _collect_in_workers(workers, net, obs_norm, ret_rms, running_ret, update, cfg,
                                                buf_obs, buf_act, buf_logp, buf_rew, buf_val, buf_next_val,
                                                buf_term, buf_trunc, last=update + 1 == n_updates)
            else:
                x = torch.as_tensor(obs)
                with torch.no_grad():
                    v = net.value(x)
                for t in range(T):
                    with torch.no_grad():
                        a, buf_logp[t] = net.sample(x, rng)
                    buf_obs[t], buf_act[t], buf_val[t] = x, a, v
                    raw_obs, r, term, trunc, info = env.step(np.clip(a.numpy(), act_space.low,
                                                                     act_space.high))
                    ep_ret += r
                    ep_len += 1
                    done = term | trunc
                    if cfg.norm_reward:  # scale rewards by the std of the running discounted return
                        running_ret = running_ret * cfg.gamma + r
                        ret_rms.update(running_ret)
                        running_ret[done] = 0.0
                        r = r / np.sqrt(ret_rms.var + 1e-8)
                    obs = obs_norm(raw_obs, update=True)
                    x = torch.as_tensor(obs)
                    with torch.no_grad():
                        v = net.value(x)  # V(s_{t+1}), also the next step's V(s_t)
                    buf_next_val[t] = v
                    # at an episode end the vector env already reset, so V(s_{t+1}) is that of the
                    # finished episode's final observation (needed to bootstrap at a truncation)
                    if done.any():
                        boot_obs = obs.copy()
                        idx = np.flatnonzero(done)
                        boot_obs[idx] = obs_norm(np.stack(info["final_obs"][idx]))
                        with torch.no_grad():
                            buf_next_val[t] = net.value(torch.as_tensor(boot_obs))
                        finished += list(zip(ep_ret[idx], ep_len[idx]))
                        ep_ret[idx], ep_len[idx] = 0.0, 0
                    buf_rew[t] = torch.as_tensor(r, dtype=torch.float32)
                    buf_term[t], buf_trunc[t] = torch.as_tensor(term), torch.as_tensor(trunc)
            steps += N * T
            # ---- 2. advantages and value targets: GAE (lecture 02) -----------------------------
            adv, ret = compute_gae_torch(buf_rew, buf_val, buf_next_val, buf_term, buf_trunc,
                                         cfg.gamma, cfg.lam)
            # ---- 3. minibatch epochs on the clipped objective ------------------------------------
            b_obs, b_act = buf_obs.reshape(N * T, obs_dim), buf_act.reshape(N * T, act_dim)
            b_logp, b_adv = buf_logp.reshape(-1), adv.reshape(-1)
            b_ret, b_val = ret.reshape(-1), buf_val.reshape(-1)
            kls, clipfracs, pls, vls, ents = [], [], [], [], []
            for _epoch in range(cfg.n_epochs):
                perm = torch.randperm(N * T, generator=rng)  # shuffle once, then take consecutive slices
                e_obs, e_act, e_logp, e_adv, e_ret, e_val = (x[perm] for x in (b_obs, b_act, b_logp, b_adv,
                                                                               b_ret, b_val))
                for start in range(0, N * T, cfg.batch_size):
                    mb = slice(start, start + cfg.batch_size)
                    stats = update_fn(net, optim, e_obs[mb], e_act[mb], e_logp[mb], e_adv[mb],
                                      e_ret[mb], e_val[mb], cfg.clip, cfg.clip_value,
                                      cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm,
                                      **bound_kw)
                    for lst, key in ((kls, "approx_kl"), (clipfracs, "clip_fraction"),
                                     (pls, "policy_loss"), (vls, "value_loss"), (ents, "entropy")):
                        lst.append(float((stats or {}).get(key, float("nan"))))
                if cfg.target_kl is not None and np.mean(kls[-(N * T // cfg.batch_size):]) > cfg.target_kl:
                    break
            # ---- 4. diagnostics --------------------------------------------------------------------
            var_y = b_ret.var().item()
            ev = float("nan") if var_y == 0 else 1.0 - (b_ret - b_val).var().item() / var_y
            fin = np.array(finished) if finished else np.zeros((0, 2))
            for k, v in (("steps", steps),
                         ("episode_return", float(fin[:, 0].mean()) if len(fin) else float("nan")),
                         ("episode_length", float(fin[:, 1].mean()) if len(fin) else float("nan")),
                         ("episodes", len(fin)), ("approx_kl", float(np.mean(kls))),
                         ("clip_fraction", float(np.mean(clipfracs))), ("explained_variance", ev),
                         ("entropy", float(np.mean(ents))), ("policy_loss", float(np.mean(pls))),
                         ("value_loss", float(np.mean(vls))),
                         ("fps", N * T / (time.perf_counter() - t0)), ("lr", lr),
                         ("seconds", time.perf_counter() - t_start)):
                history[k].append(v)
            history["all_returns"].extend(float(x) for x in fin[:, 0])
            if bar is not None:
                bar.update(N * T)
                bar.set_postfix(ret=f"{history['episode_return'][-1]:.1f}", fps=f"{history['fps'][-1]:.0f}")
            if callback is not None:
                callback(history, agent)
    finally:
        if bar is not None:
            bar.close()
        if workers is not None:
            workers.close()
        else:
            env.close()
    return agent, history


def _collect_in_workers(workers, net, obs_norm, ret_rms, running_ret, update, cfg, buf_obs, buf_act,
                        buf_logp, buf_rew, buf_val, buf_next_val, buf_term, buf_trunc, last: bool) -> list:
    """Step 1 with ``rollout_workers``: the workers collect the rollout (ppo_workers.py); here the
    observation statistics and the reward scaling then take the rollout's steps in order, as the
    in-process loop does step by step. Fills the buffers; returns the finished episodes.

    With ``overlap_rollouts`` the rollout of this update was started during the previous one,
    and before returning this starts the next (unless ``last``): the workers collect it with the
    weights as they are now, before this update's epochs, while the learner runs them. The data
    of update k then come from the policy of update k - 1, one update of lag; the ratio of
    eq. (26) is taken against the log-probabilities the workers recorded, so the clipped
    objective stays an objective about the policy that collected the data."""
    def stats_now():
        return (obs_norm.rms.mean.copy(), obs_norm.rms.var.copy()) if obs_norm.enabled else None

    if not (cfg.overlap_rollouts and workers.pending):
        workers.start(net, stats_now(), cfg.n_steps, update)
    data, finished = workers.finish()
    rew = data["rew"]
    for t in range(cfg.n_steps):
        if obs_norm.enabled:
            obs_norm.rms.update(data["raw_next_obs"][t])
        if cfg.norm_reward:
            running_ret *= cfg.gamma
            running_ret += rew[t]
            ret_rms.update(running_ret)
            running_ret[data["term"][t] | data["trunc"][t]] = 0.0
            rew[t] = rew[t] / np.sqrt(ret_rms.var + 1e-8)
    for buf, key in ((buf_obs, "obs"), (buf_act, "act"), (buf_logp, "log_prob"), (buf_val, "val"),
                     (buf_next_val, "next_val"), (buf_rew, "rew"), (buf_term, "term"),
                     (buf_trunc, "trunc")):
        buf.copy_(torch.as_tensor(data[key]))
    if cfg.overlap_rollouts and not last:
        workers.start(net, stats_now(), cfg.n_steps, update + 1)
    return [(ret, length) for _t, _env, ret, length in finished]


# ------------------------------------------------------------------------------------------
# Evaluation
# ------------------------------------------------------------------------------------------


def evaluate(agent: PPOAgent, episodes: int = 10, seed: int = 10_000, n_envs: int = 10,
             env_id: str | None = None, deterministic: bool = True) -> np.ndarray:
    """Undiscounted returns of ``episodes`` episodes, the ``i``-th reset with ``seed + i``.

    Runs ``n_envs`` episodes side by side. The actions always come from a batch of exactly
    ``n_envs`` rows (padded when fewer episodes are left), because a matrix product of another
    shape may round differently in the last bit, and a walker amplifies that into another
    walk. So a deterministic episode's return depends only on its start:
    ``evaluate(agent, 1, seed=s + i)[0] == evaluate(agent, k, seed=s)[i]``, bit for bit.
    """
    env_id = env_id or agent.config.env_id
    returns = []
    gen = torch.Generator().manual_seed(seed)
    for first in range(0, episodes, n_envs):
        k = min(n_envs, episodes - first)
        envs = [make_env(env_id, agent.config.env_kwargs) for _ in range(k)]
        obs = np.stack([e.reset(seed=seed + first + i)[0] for i, e in enumerate(envs)])
        batch = np.zeros((n_envs, *obs.shape[1:]))
        total, alive = np.zeros(k), np.ones(k, dtype=bool)
        while alive.any():
            batch[:k] = obs
            acts = agent.act(batch, deterministic=deterministic, generator=gen)[:k]
            for i in np.flatnonzero(alive):
                o, r, term, trunc, _ = envs[i].step(acts[i])
                obs[i] = o
                total[i] += r
                alive[i] = not (term or trunc)
        for e in envs:
            e.close()
        returns.extend(total)
    return np.array(returns)


def save_history(history: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(history))
