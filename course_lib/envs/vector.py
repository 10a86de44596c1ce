"""A vector environment that steps its sub-environments in a few worker processes.

gymnasium's ``AsyncVectorEnv`` gives every sub-environment its own process, so 32 walkers
cost 32 pipe round trips per step. :class:`ParallelVectorEnv` splits the sub-environments
into ``n_workers`` groups (default: one per CPU core, at most 2 here), each stepped by a
``SyncVectorEnv`` inside one worker: one message per worker per step. It speaks the
subset of the vector API that the course's trainers use (``reset``, ``step``, the spaces,
``info["final_obs"]`` with same-step autoreset, ``close``), and gives exactly the results
of a ``SyncVectorEnv`` over the same environments and seeds.
"""

from __future__ import annotations

import multiprocessing as mp
import os

import gymnasium as gym
import numpy as np


def _worker(conn, env_id: str, env_kwargs: dict, n: int) -> None:
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from course_lib.algos.ppo import make_env

    env = SyncVectorEnv([lambda: make_env(env_id, env_kwargs) for _ in range(n)],
                        autoreset_mode=AutoresetMode.SAME_STEP)
    obs_shape = env.single_observation_space.shape
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "reset":
                obs, _ = env.reset(seed=arg)
                conn.send(obs)
            elif cmd == "step":
                obs, r, term, trunc, info = env.step(arg)
                done = term | trunc
                final = np.zeros((n, *obs_shape), dtype=obs.dtype)
                for i in np.flatnonzero(done):
                    final[i] = info["final_obs"][i]
                conn.send((obs, r, term, trunc, final))
            elif cmd == "close":
                break
    finally:
        env.close()
        conn.close()


class WorkerPool:
    """Worker processes behind pipes (``self._conns``, ``self._procs``): told to close, then joined."""

    closed = True

    def close(self):
        if self.closed:
            return
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self.closed = True

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


class ParallelVectorEnv(WorkerPool):
    """``num_envs`` copies of ``env_id`` stepped by ``n_workers`` processes (see module doc)."""

    def __init__(self, env_id: str, num_envs: int, n_workers: int | None = None,
                 env_kwargs: dict | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        n_workers = n_workers or min(os.cpu_count() or 1, 2)
        n_workers = max(1, min(n_workers, num_envs))
        from course_lib.algos.ppo import make_env

        probe = make_env(env_id, env_kwargs)
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        probe.close()
        self.num_envs = num_envs
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        sizes = [num_envs // n_workers + (k < num_envs % n_workers) for k in range(n_workers)]
        self._slices = np.cumsum([0, *sizes])
        ctx = mp.get_context()  # fork on Linux (the workers use no torch), as gymnasium does
        self._conns, self._procs = [], []
        for n in sizes:
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, env_id, env_kwargs or {}, n), daemon=True)
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)
        self.closed = False

    def _split(self, x):
        return [x[a:b] for a, b in zip(self._slices[:-1], self._slices[1:])]

    def reset(self, *, seed=None, options=None):
        seeds = list(seed) if isinstance(seed, (list, tuple)) else (
            [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)])
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset needs {self.num_envs} seeds, got {len(seeds)}")
        for conn, part in zip(self._conns, self._split(seeds)):
            conn.send(("reset", part))
        return np.concatenate([conn.recv() for conn in self._conns]), {}

    def step(self, actions):
        actions = np.asarray(actions)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {actions.shape}")
        for conn, part in zip(self._conns, self._split(actions)):
            conn.send(("step", part))
        parts = [conn.recv() for conn in self._conns]
        obs, r, term, trunc, final = (np.concatenate(x) for x in zip(*parts))
        done = term | trunc
        final_obs = np.empty(self.num_envs, dtype=object)
        for i in np.flatnonzero(done):
            final_obs[i] = final[i]
        return obs, r, term, trunc, {"final_obs": final_obs, "_final_obs": done}
