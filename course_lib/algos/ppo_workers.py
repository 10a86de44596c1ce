"""PPO rollouts collected inside worker processes, each with its own copy of the policy.

``PPOConfig(rollout_workers=k)``: the environments are split into ``k`` groups; each worker
process steps its group *and* computes its actions, values and log-probabilities itself, for a
whole rollout, then sends it back in one message. The learner (the main process) sends the
weights once per rollout and does the update. Compared with stepping the environments in
workers while the main process computes every step's actions (``async_envs=True``), the
inference runs on all cores at once and the two pipe messages per step disappear.

What is the same as :func:`course_lib.algos.ppo.train`'s in-process rollout: the
environments and their seeds, the reward scaling and the observation statistics: the learner
updates them after the rollout, taking in its steps in the order the in-process loop takes
them in step by step. What differs, and why the results
are not bit for bit those of the in-process loop: during a rollout the workers normalize
observations with the statistics *at the start* of the rollout (they cannot see the other
workers' observations), and each worker draws its exploration noise from its own generator,
seeded by ``(seed, update, worker)``. The results depend on ``k``, never on the machine's
number of cores. The workers are started the platform's default way (``fork`` on Linux, as
torch's own ``DataLoader`` workers are, so a script needs no ``if __name__ == "__main__"``
guard there); each sets torch to one thread.

``PPOConfig(overlap_rollouts=True)`` keeps both cores busy during the update too: as soon as a
rollout is in, the learner starts the next one (:meth:`RolloutWorkers.start`) with the weights
it has *before* its epochs on the rollout just in, and takes it (:meth:`RolloutWorkers.finish`)
at the next update. Update k then learns from data that the policy of update k - 1 collected:
one update of policy lag. PPO's ratio (eq. (26)) divides by the log-probabilities the workers
recorded, those of the policy that acted, so the clipped objective still bounds how far the new
policy moves from the one that collected the data; it starts an update away from 1, not at 1.
The results depend on the lag, never on which process happens to finish first.
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

from course_lib.envs.vector import WorkerPool

#: What a worker sends back per rollout, each of shape (T, n, ...) for its n environments.
FIELDS = ("obs", "raw_next_obs", "act", "log_prob", "val", "next_val", "rew", "term", "trunc")


def _normalize(obs: np.ndarray, stats: tuple | None) -> np.ndarray:
    """:class:`~course_lib.algos.ppo.ObsNormalizer`'s formula, with the statistics given."""
    if stats is None:
        return np.asarray(obs, dtype=np.float32)
    mean, var = stats
    return np.clip((obs - mean) / np.sqrt(var + 1e-8), -10, 10).astype(np.float32)


def _worker(conn, env_id: str, env_kwargs: dict, first: int, n: int, hidden: tuple,
            reset_seeds: list) -> None:
    import torch
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from course_lib.algos.ppo import ActorCritic, make_env

    torch.set_num_threads(1)
    env = SyncVectorEnv([lambda: make_env(env_id, env_kwargs) for _ in range(n)],
                        autoreset_mode=AutoresetMode.SAME_STEP)
    low, high = env.single_action_space.low, env.single_action_space.high
    obs_dim, act_dim = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    net = ActorCritic(obs_dim, act_dim, hidden)
    raw, _ = env.reset(seed=reset_seeds)
    ep_ret, ep_len = np.zeros(n), np.zeros(n, dtype=int)
    try:
        conn.send(raw)
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            state, bounds, stats, T, noise_seed = arg
            net.load_state_dict(state)
            net.bounds = bounds
            gen = torch.Generator().manual_seed(noise_seed)
            out = {k: [] for k in FIELDS}
            finished = []  # (t, env index in the whole vector, return, length)
            x = torch.as_tensor(_normalize(raw, stats))
            with torch.no_grad():
                v = net.value(x)
                for t in range(T):
                    a, logp = net.sample(x, gen)
                    raw, r, term, trunc, info = env.step(np.clip(a.numpy(), low, high))
                    ep_ret += r
                    ep_len += 1
                    done = term | trunc
                    nxt = _normalize(raw, stats)
                    x_next = torch.as_tensor(nxt)
                    v_next = net.value(x_next)
                    boot = v_next
                    if done.any():  # bootstrap from the finished episode's final observation
                        idx = np.flatnonzero(done)
                        b = nxt.copy()
                        b[idx] = _normalize(np.stack(info["final_obs"][idx]), stats)
                        boot = net.value(torch.as_tensor(b))
                        finished += [(t, first + i, float(ep_ret[i]), int(ep_len[i])) for i in idx]
                        ep_ret[idx], ep_len[idx] = 0.0, 0
                    for key, val in (("obs", x.numpy()), ("raw_next_obs", raw), ("act", a.numpy()),
                                     ("log_prob", logp.numpy()), ("val", v.numpy()),
                                     ("next_val", boot.numpy()), ("rew", r), ("term", term),
                                     ("trunc", trunc)):
                        out[key].append(val)
                    x, v = x_next, v_next
            conn.send(({k: np.stack(val) for k, val in out.items()}, finished))
    finally:
        env.close()
        conn.close()


class RolloutWorkers(WorkerPool):
    """``n_envs`` copies of ``env_id`` in ``n_workers`` processes that collect whole rollouts."""

    _pending = False  # a rollout started and not yet finished

    @property
    def pending(self) -> bool:
        """Whether a rollout was started (:meth:`start`) and not yet taken (:meth:`finish`)."""
        return self._pending

    def __init__(self, env_id: str, n_envs: int, n_workers: int, seed: int, hidden: tuple,
                 env_kwargs: dict | None = None):
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or not 1 <= n_workers <= n_envs:
            raise ValueError(f"rollout_workers must be an integer from 1 to n_envs = {n_envs}, "
                             f"got {n_workers!r}")
        sizes = [n_envs // n_workers + (k < n_envs % n_workers) for k in range(n_workers)]
        self.slices = np.cumsum([0, *sizes])
        self.seed, self.n_envs = seed, n_envs
        ctx = mp.get_context()
        self._conns, self._procs = [], []
        for k, n in enumerate(sizes):
            first = int(self.slices[k])
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, daemon=True,
                            args=(child, env_id, env_kwargs or {}, first, n, tuple(hidden),
                                  [seed + first + i for i in range(n)]))
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)
        self.closed, self._pending = False, False
        self.initial_obs = np.concatenate([self._recv(c) for c in self._conns])

    def _recv(self, conn):
        try:
            return conn.recv()
        except EOFError:
            raise RuntimeError("a PPO rollout worker died (see its error above)") from None

    def start(self, net, stats: tuple | None, T: int, update: int) -> None:
        """Send every worker ``net``'s current weights and let it collect a rollout of ``T``
        steps; returns at once (:meth:`finish` waits for the result). At most one in flight."""
        if self._pending:
            raise RuntimeError("RolloutWorkers.start: the previous rollout was not finished")
        state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        for k, conn in enumerate(self._conns):
            noise_seed = int(np.random.SeedSequence([self.seed, update, k]).generate_state(1)[0])
            conn.send(("rollout", (state, net.bounds, stats, T, noise_seed)))
        self._pending = True

    def finish(self) -> tuple[dict, list]:
        """Wait for the rollout :meth:`start` began; returns what :meth:`rollout` returns."""
        if not self._pending:
            raise RuntimeError("RolloutWorkers.finish: no rollout was started")
        self._pending = False
        parts = [self._recv(conn) for conn in self._conns]
        data = {k: np.concatenate([p[0][k] for p in parts], axis=1) for k in FIELDS}
        finished = sorted(e for p in parts for e in p[1])
        return data, finished

    def rollout(self, net, stats: tuple | None, T: int, update: int) -> tuple[dict, list]:
        """One rollout of ``T`` steps of every environment with ``net``'s current weights.

        ``stats``: ``(mean, var)`` of the observation normalization, or None if disabled.
        Returns the fields of :data:`FIELDS` as arrays of shape ``(T, n_envs, ...)`` and the
        finished episodes ``(t, env, return, length)`` sorted by step, then environment.
        """
        self.start(net, stats, T, update)
        return self.finish()

    def close(self):
        if self._pending and not self.closed:  # a rollout in flight: take it, so no worker
            self._pending = False              # blocks on sending it and misses "close"
            for conn in self._conns:
                try:
                    conn.recv()
                except (EOFError, OSError):
                    pass
        super().close()
