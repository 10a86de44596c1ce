"""Our PPO vs stable-baselines3's PPO on BipedalWalker-v3, same hyperparameters, same machine;
and the course's own recipe (``rlcourse train ppo-walker``) from scratch.

**Side by side** (the default). Both use rl-zoo's BipedalWalker-v3 configuration:
observation and reward normalization, 32 environments, n_steps 2048, batch 64, γ 0.999,
λ 0.95, 10 epochs, lr 3e-4, clip 0.18, ent_coef 0 (and the same MLP: two hidden layers of
64, tanh). Each is trained for ``--steps`` environment steps; at every ``--eval-every``
steps the deterministic policy is evaluated on the same ``--episodes`` episodes (episode
``i`` reset with ``seed + i``). Reported: environment steps per second of training
(evaluation time excluded) and the evaluation returns, side by side, with ratios.

    python benchmarks/ppo_walker.py [--steps 2000000] [--eval-every 1000000] [--episodes 20]

Ours runs its default configuration: :func:`course_lib.algos.ppo.choose_update` compiles the
minibatch update with ``torch.compile`` for these minibatches of 64 where a C++ compiler is
present (the compilation counts in our time) and says so when it runs eagerly; ``--eager``
forces the eager update. Our rollouts are collected by two worker processes, each stepping
half of the environments with its own copy of the policy (``PPOConfig(rollout_workers=2)``,
:mod:`course_lib.algos.ppo_workers`); ``--collect async`` steps the environments in
:class:`course_lib.envs.vector.ParallelVectorEnv` workers and computes the actions in the main
process (identical results to ``--collect sync``, everything in one process); ``--collect
overlap`` has the two workers collect the next rollout while the learner updates
(``overlap_rollouts=True``, one update of policy lag; RESULTS round 6). SB3 uses
rl-zoo's default ``DummyVecEnv``.
Needs the ``bench`` extra (stable-baselines3).

**The recipe** (``--recipe``): ``rlcourse train ppo-walker``'s training from scratch for each
``--seeds`` (default 0 1 2), written to ``--out`` (default a scratch folder, never the shipped
checkpoint), each seed's record printed: wall time in minutes, the evaluation over the
record's 100 deterministic episodes, and the paper's metric (the best average over 100
consecutive training episodes).

    python benchmarks/ppo_walker.py --recipe [--seeds 0 1 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import gymnasium as gym
import numpy as np
import torch

from course_lib.algos import ppo

ZOO = dict(n_envs=32, n_steps=2048, batch_size=64, gamma=0.999, lam=0.95, n_epochs=10, lr=3e-4,
           clip=0.18, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, hidden=(64, 64))


def evaluate_policy(act, episodes: int, seed: int) -> np.ndarray:
    """Returns of ``episodes`` deterministic episodes; ``act(obs_batch) -> actions``."""
    envs = [gym.make("BipedalWalker-v3") for _ in range(episodes)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    total, alive = np.zeros(episodes), np.ones(episodes, dtype=bool)
    while alive.any():
        a = act(obs)
        for i in np.flatnonzero(alive):
            o, r, term, trunc, _ = envs[i].step(a[i])
            obs[i], total[i], alive[i] = o, total[i] + r, not (term or trunc)
    return total


COLLECT = {"workers": {"rollout_workers": 2}, "overlap": {"rollout_workers": 2, "overlap_rollouts": True},
           "async": {"async_envs": True}, "sync": {}}


def run_ours(steps: int, eval_every: int, episodes: int, seed: int, collect: str = "workers",
             compile_loss: bool | None = None) -> dict:
    rollout = ZOO["n_envs"] * ZOO["n_steps"]
    steps = -(-steps // rollout) * rollout  # whole rollouts, at least `steps` (as SB3's learn does)
    cfg = ppo.PPOConfig(**ZOO, total_steps=steps, seed=seed, compile=compile_loss, **COLLECT[collect])
    marks, evals, eval_seconds = list(range(eval_every, steps + 1, eval_every)), {}, [0.0]

    def callback(history, agent):
        s = history["steps"][-1]
        while marks and s >= marks[0]:
            t0 = time.perf_counter()
            evals[marks.pop(0)] = float(evaluate_policy(agent.act, episodes, 10_000).mean())
            eval_seconds[0] += time.perf_counter() - t0

    t0 = time.perf_counter()
    _, history = ppo.train(cfg, progress=True, callback=callback)
    train_seconds = time.perf_counter() - t0 - eval_seconds[0]
    compiled = ppo.choose_update(cfg) is not ppo.ppo_minibatch_update
    return {"steps": history["steps"][-1], "seconds": train_seconds,
            "fps": history["steps"][-1] / train_seconds, "eval": evals, "compiled": compiled,
            "rollout_fps": [round(f) for f in history["fps"]]}  # per update (the first compiles)


def run_sb3(steps: int, eval_every: int, episodes: int, seed: int) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env("BipedalWalker-v3", n_envs=ZOO["n_envs"], seed=seed),
                        gamma=ZOO["gamma"])
    model = PPO("MlpPolicy", venv, n_steps=ZOO["n_steps"], batch_size=ZOO["batch_size"],
                gamma=ZOO["gamma"], gae_lambda=ZOO["lam"], n_epochs=ZOO["n_epochs"],
                learning_rate=ZOO["lr"], clip_range=ZOO["clip"], ent_coef=ZOO["ent_coef"],
                vf_coef=ZOO["vf_coef"], max_grad_norm=ZOO["max_grad_norm"], seed=seed, verbose=0,
                device="cpu")
    marks, evals, eval_seconds = list(range(eval_every, steps + 1, eval_every)), {}, [0.0]

    def act(obs):
        return model.predict(venv.normalize_obs(obs), deterministic=True)[0]

    def evaluate_due() -> None:
        while marks and model.num_timesteps >= marks[0]:
            t0 = time.perf_counter()
            evals[marks.pop(0)] = float(evaluate_policy(act, episodes, 10_000).mean())
            eval_seconds[0] += time.perf_counter() - t0

    class Evaluate(BaseCallback):
        # Evaluated where ours is: after the update of the first rollout that reaches the mark
        # (a rollout starts right after the previous update; the last one is checked after learn).
        def _on_rollout_start(self) -> None:
            evaluate_due()

        def _on_step(self) -> bool:
            return True

    rollout = ZOO["n_envs"] * ZOO["n_steps"]
    steps = -(-steps // rollout) * rollout  # whole rollouts, as for ours
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=Evaluate(), progress_bar=False)
    evaluate_due()
    train_seconds = time.perf_counter() - t0 - eval_seconds[0]
    return {"steps": int(model.num_timesteps), "seconds": train_seconds,
            "fps": model.num_timesteps / train_seconds, "eval": evals}


def run_recipe(seeds: list[int], out: str | None, json_path: str | None) -> None:
    """``rlcourse train ppo-walker --seed S`` for each seed, into ``out/seed_S``; prints the records."""
    import tempfile
    from pathlib import Path

    from course_lib.pretrained import ppo_walker

    root = Path(out) if out else Path(tempfile.mkdtemp(prefix="ppo_walker_"))
    records = {}
    for seed in seeds:
        folder = root / f"seed_{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        ppo_walker.train(seed=seed, out_dir=folder)
        records[seed] = json.loads((folder / ppo_walker.RECORD.name).read_text())
    print(f"\n{datetime.date.today()}  {platform.machine()}, {os.cpu_count()} CPUs, "
          f"torch {torch.__version__}; records in {root}")
    print(f"{'seed':>4} {'steps':>10} {'minutes':>8} {'steps/s':>8} {'load before/after':>18} "
          f"{'evaluation (100 episodes)':>26} {'lowest':>7} {'max avg. of 100 training episodes':>34}")
    for seed, r in records.items():
        load = f"{r['load_average_start']:.1f} / {r['load_average_end']:.1f}"
        print(f"{seed:4d} {r['steps']:10,d} {r['wall_time_minutes']:8.1f} {r['steps_per_second']:8.0f} "
              f"{load:>18} {r['eval_mean_return']:19.1f} ± {r['eval_std_return']:4.1f} "
              f"{r['eval_min_return']:7.1f} {r['max_average_reward']:34.1f}")
    print("goals: >= 300 over the 100 evaluation episodes within 10 minutes of training on 2 cores; "
          "max average > 252 (Boosted PPO)")
    if json_path:
        with open(json_path, "w") as f:
            json.dump({str(k): {kk: vv for kk, vv in v.items() if kk != "curve"} for k, v in records.items()},
                      f, indent=1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--eval-every", type=int, default=1_000_000)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--collect", choices=tuple(COLLECT), default="workers",
                    help="how ours uses the cores: 'workers' (default), two processes that collect "
                         "whole rollouts with their own copy of the policy (PPOConfig(rollout_workers=2)); "
                         "'async', the environments stepped in two ParallelVectorEnv workers, the "
                         "actions computed here (the results of 'sync'); 'sync', everything in this process")
    ap.add_argument("--sync", action="store_true", help="the same as --collect sync")
    ap.add_argument("--eager", action="store_true",
                    help="ours with PPOConfig(compile=False): the eager minibatch update (the "
                         "default compiles it with torch.compile where a C++ compiler is present; "
                         "the compilation counts in our training time)")
    ap.add_argument("--recipe", action="store_true",
                    help="train `rlcourse train ppo-walker`'s recipe from scratch for each of --seeds "
                         "and print its record (no SB3)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds for --recipe")
    ap.add_argument("--out", help="folder for --recipe's checkpoints and records "
                                  "(default: a new folder under the system's temporary folder)")
    ap.add_argument("--only", choices=("ours", "sb3"),
                    help="run one side only (e.g. the long runs one after the other; the speed "
                         "ratio is only meaningful when both ran in the same call)")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    torch.set_num_threads(1)  # the same for both: small networks, one thread is fastest
    if args.recipe:
        run_recipe(args.seeds, args.out, args.json)
        return
    none = {"steps": 0, "seconds": float("nan"), "fps": float("nan"), "eval": {}, "compiled": False}
    collect = "sync" if args.sync else args.collect
    ours = (run_ours(args.steps, args.eval_every, args.episodes, args.seed, collect,
                     False if args.eager else None)
            if args.only in (None, "ours") else none)
    sb3 = (run_sb3(args.steps, args.eval_every, args.episodes, args.seed)
           if args.only in (None, "sb3") else none)
    try:  # only its version, for the report (--only ours runs without it)
        import stable_baselines3

        sb3_version = stable_baselines3.__version__
    except ImportError:
        sb3_version = "not installed"

    print(f"\n{datetime.date.today()}  {platform.machine()}, {os.cpu_count()} CPUs, torch "
          f"{torch.__version__}, stable-baselines3 {sb3_version}")
    print(f"PPO on BipedalWalker-v3, rl-zoo hyperparameters, {args.steps:,} steps, seed {args.seed}; "
          f"ours: {collect} ({COLLECT[collect] or 'SyncVectorEnv'}), "
          f"{'compiled' if ours['compiled'] else 'eager'} update{'' if ours['steps'] else ' (not run)'}, "
          f"SB3: DummyVecEnv (rl-zoo's default){'' if sb3['steps'] else ' (not run)'}, both one torch thread")
    print(f"  load average (1, 5, 15 min) at the end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"  env steps per second: ours {ours['fps']:.0f}, SB3 {sb3['fps']:.0f}, "
          f"ratio {ours['fps'] / sb3['fps']:.2f}x (goal >= 1.5x)")
    print(f"  training time: ours {ours['seconds'] / 60:.1f} min, SB3 {sb3['seconds'] / 60:.1f} min")
    for mark in sorted(set(ours["eval"]) | set(sb3["eval"])):
        o, s = ours["eval"].get(mark, float("nan")), sb3["eval"].get(mark, float("nan"))
        print(f"  mean return over {args.episodes} deterministic episodes at {mark:,} steps: "
              f"ours {o:.1f}, SB3 {s:.1f} (goal: ours >= SB3)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"ours": ours, "sb3": sb3, "args": vars(args)}, f, indent=1)


if __name__ == "__main__":
    main()
