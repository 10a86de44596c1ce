"""Lecture 05 speed benchmark: Exercise 5-2's experiment, and what batching buys.

1. The whole experiment of Exercise 5-2 (Codes 1, 2, 3 x 3 trainings, each evaluated
   on 100 episodes) with the notebook's configuration: wall time per training, total,
   and the success / collision rates. Targets (issue 6): total <= 10 minutes, Code 3
   >= 95 % success and <= 5 % collisions (means over the 3 trainings).
2. Wall time per 10k environment steps of the same MADDPG (same hyperparameters, same
   number of updates per transition) in three implementations:
   * ours: the batched env (4 copies as one numpy array) + the N agents' networks
     stacked into one batched matrix product (``course_lib.algos.maddpg``);
   * ours on the PettingZoo env: 4 ``PositionControlEnv`` copies stepped in a Python
     loop (``maddpg.ParallelEnvBatch``, what another PettingZoo env gets), same networks;
   * a plain per-agent loop: one PettingZoo env, one ``nn.Module`` actor and critic per
     agent (lecture 03's ``ddpg.Actor`` / ``ddpg.Critic``), one Adam per network, every
     agent updated in a Python loop.
   Ratios are printed against the plain loop.

    python benchmarks/marl.py                 # both parts
    python benchmarks/marl.py --skip-experiment --steps 10000
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time

import numpy as np
import torch

from course_lib.algos import ddpg, maddpg
from course_lib.algos.replay import ReplayBuffer
from course_lib.envs.position_control import BatchedPositionControl, PositionControlEnv
from course_lib.pretrained import maddpg_position_control as experiment


def plain_loop(steps: int, cfg: maddpg.MADDPGConfig, env_kwargs: dict, seed: int = 0) -> float:
    """MADDPG written the straightforward way; returns the wall time of ``steps`` env steps."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = PositionControlEnv(**env_kwargs)
    names = env.possible_agents
    N, obs_dim, act_dim = len(names), env.observation_space(names[0]).shape[0], 2
    actors = [ddpg.Actor(obs_dim, act_dim, cfg.hidden) for _ in names]
    critics = [ddpg.Critic(N * obs_dim, N * act_dim, cfg.hidden) for _ in names]
    actors_t, critics_t = copy.deepcopy(actors), copy.deepcopy(critics)
    opt_a = [torch.optim.Adam(a.parameters(), lr=cfg.actor_lr) for a in actors]
    opt_c = [torch.optim.Adam(c.parameters(), lr=cfg.critic_lr) for c in critics]
    buf = ReplayBuffer(cfg.buffer_size, {"obs": (N, obs_dim), "action": (N, act_dim), "reward": (N,),
                                         "next_obs": (N, obs_dim), "terminated": ()})
    obs, _ = env.reset(seed=seed)
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        with torch.no_grad():
            acts = {a: np.clip(actors[i](torch.as_tensor(obs[a])).numpy()
                               + cfg.action_noise * rng.standard_normal(act_dim), -1, 1)
                    for i, a in enumerate(names)}
        nxt, r, term, trunc, _ = env.step(acts)
        buf.add(obs=np.stack([obs[a] for a in names]), action=np.stack([acts[a] for a in names]),
                reward=np.array([r[a] for a in names]), next_obs=np.stack([nxt[a] for a in names]),
                terminated=float(term[names[0]]))
        obs = env.reset()[0] if trunc[names[0]] or term[names[0]] else nxt
        if step % cfg.n_envs or len(buf) < cfg.batch_size:     # same update ratio as ours
            continue
        b = {k: torch.as_tensor(v) for k, v in buf.sample(cfg.batch_size, rng).items()}
        B = cfg.batch_size
        s, s2 = b["obs"].reshape(B, -1), b["next_obs"].reshape(B, -1)
        for i in range(N):
            with torch.no_grad():
                a2 = torch.cat([actors_t[j](b["next_obs"][:, j]) for j in range(N)], dim=1)
                y = b["reward"][:, i] + cfg.gamma * (1 - b["terminated"]) * critics_t[i](s2, a2)
            loss_c = ((y - critics[i](s, b["action"].reshape(B, -1))) ** 2).mean()
            opt_c[i].zero_grad()
            loss_c.backward()
            opt_c[i].step()
            a = [b["action"][:, j] for j in range(N)]
            a[i] = actors[i](b["obs"][:, i])
            loss_a = -critics[i](s, torch.cat(a, dim=1)).mean()
            opt_a[i].zero_grad()
            loss_a.backward()
            opt_a[i].step()
        for i in range(N):
            ddpg.soft_update(critics_t[i], critics[i], cfg.tau)
            ddpg.soft_update(actors_t[i], actors[i], cfg.tau)
    return time.perf_counter() - t0


def timed_train(env, steps: int, cfg: maddpg.MADDPGConfig) -> float:
    from dataclasses import replace

    cfg = replace(cfg, total_steps=steps, learning_starts=cfg.batch_size)
    t0 = time.perf_counter()
    maddpg.train(env, cfg, seed=0)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000, help="env steps per speed measurement")
    ap.add_argument("--skip-experiment", action="store_true")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--n-agents", type=int, nargs="+", default=[2, 4],
                    help="team sizes for the speed comparison (Code 3's task with n_agents robots)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out: dict = {"date": time.strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(),
                 "load_avg_start": os.getloadavg()[0], "torch": torch.__version__,
                 "config": experiment.CONFIG, "codes": experiment.CODES}
    print(f"load average at start: {out['load_avg_start']:.2f} on {out['cpus']} CPUs", flush=True)
    if not args.skip_experiment:
        t0, c0 = time.perf_counter(), time.process_time()
        results = experiment.run_experiment(seeds=(0, 1, 2))
        total, cpu = time.perf_counter() - t0, time.process_time() - c0
        table = experiment.summary(results)
        print(f"\nExercise 5-2 experiment: 3 codes x 3 trainings of {experiment.CONFIG['total_steps']} "
              f"env steps, total {total:.0f} s wall ({cpu:.0f} s CPU of this process)")
        for code, row in table.items():
            print(f"  {code}: success {np.round(row['success'], 2)} (mean {row['mean_success']:.3f}), "
                  f"collision {np.round(row['collision'], 2)} (mean {row['mean_collision']:.3f}), "
                  f"time per training {np.round(row['wall_time'], 1)} s")
        c3 = table["Code 3"]
        ok = total <= 600 and c3["mean_success"] >= 0.95 and c3["mean_collision"] <= 0.05
        print("  targets (<= 600 s, Code 3 >= 0.95 success, <= 0.05 collisions):",
              "met" if ok else "NOT met")
        out["experiment"] = {"total_wall_s": total, "cpu_s": cpu, "table": table, "targets_met": ok}
    if not args.skip_speed:
        cfg = experiment.config()
        n = args.steps
        out["speed_s_per_10k"] = {}
        for n_agents in args.n_agents:
            kw = {**experiment.CODES["Code 3"], "n_agents": n_agents}
            plain_name = "plain per-agent loop (1 env, nn.Module per agent)"
            rows = {
                "ours: batched env + stacked networks":
                    timed_train(BatchedPositionControl(cfg.n_envs, **kw), n, cfg),
                "ours on 4 PettingZoo envs (ParallelEnvBatch)":
                    timed_train(lambda kw=kw: PositionControlEnv(**kw), n, cfg),
                plain_name: plain_loop(n, cfg, kw),
            }
            plain = rows[plain_name]
            print(f"\nwall time per 10k env steps, {n_agents} agents (MADDPG, Code 3's task, "
                  f"1 update of every agent per {cfg.n_envs} steps, measured over {n} steps):")
            for name, t in rows.items():
                print(f"  {name:52s} {t * 10_000 / n:6.1f} s   speed-up vs plain {plain / t:4.2f}x",
                      flush=True)
            out["speed_s_per_10k"][n_agents] = {k: v * 10_000 / n for k, v in rows.items()}
    out["load_avg_end"] = os.getloadavg()[0]
    print(f"load average at end: {out['load_avg_end']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
