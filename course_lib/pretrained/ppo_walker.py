"""The pretrained PPO walker: its training recipe, its record, and loading it.

``rlcourse train ppo-walker [--seed S]`` trains :data:`CONFIG`, evaluates the result on
:data:`EVAL_EPISODES` deterministic episodes (episode ``i`` reset with ``EVAL_SEED + i``)
and writes ``ppo_walker.pt`` (the agent with its observation statistics) and
``ppo_walker.json`` (command, seed, steps, wall time, the evaluation, and the training
curve's figures for the results table) next to this file.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

HERE = Path(__file__).parent
CHECKPOINT = HERE / "ppo_walker.pt"
RECORD = HERE / "ppo_walker.json"
EVAL_SEED = 1_000
EVAL_EPISODES = 100

#: The configuration of the shipped checkpoint (issue 23's recipe, benchmarks/RESULTS.md round 5):
#: 16 envs x 256 steps, minibatches of 512, 10 epochs, lr 1e-3 annealed to zero over the run's
#: 560 updates (2,293,760 steps), gamma 0.99 (it learns to walk within about 0.6M steps), sigma
#: free, and a penalty on policy means outside the action box (``mean_bound_coef``): without it
#: the means drift beyond [-1, 1], where every action is clipped to full torque and the surrogate
#: has no gradient, and the deterministic walker pays 65-80 in torque instead of about 50. Two
#: worker processes collect the rollouts (``rollout_workers=2``: both cores busy). Chosen on
#: held-out episodes (seeds 200000... and 300000...), never on the evaluation seeds.
ROLLOUT = 16 * 256
CONFIG = dict(env_id="BipedalWalker-v3", n_envs=16, n_steps=256, total_steps=560 * ROLLOUT,
              gamma=0.99, lam=0.95, n_epochs=10, batch_size=512, lr=1e-3, anneal_lr=True,
              lr_decay_steps=560 * ROLLOUT, clip=0.18, ent_coef=0.0, vf_coef=0.5,
              max_grad_norm=0.5, norm_obs=True, norm_reward=True, hidden=(64, 64),
              log_std_bounds=None, mean_bound_coef=0.1, rollout_workers=2)

#: The previous shipped recipe (2026-12-13: 309.7 over the evaluation episodes after 3.4M steps
#: in 21.7 min on one core): rl-zoo's hyperparameters for the walker (32 envs x 2048 steps,
#: minibatch 64, lr 3e-4, gamma 0.999, clip 0.18), log sigma kept at or below -0.7, the lr
#: annealed on a 76-update schedule, stopped after 52 updates. Kept for the research script.
PREVIOUS_CONFIG = dict(env_id="BipedalWalker-v3", n_envs=32, n_steps=2048, total_steps=52 * 32 * 2048,
                       gamma=0.999, lam=0.95, n_epochs=10, batch_size=64, lr=3e-4, anneal_lr=True,
                       lr_decay_steps=76 * 32 * 2048, clip=0.18, ent_coef=0.0, vf_coef=0.5,
                       max_grad_norm=0.5, norm_obs=True, norm_reward=True, hidden=(64, 64),
                       log_std_bounds=(-5.0, -0.7))


#: What lecture 04 trains live (its budget set by the notebook): 16 envs x 256 steps, minibatches
#: of 512, lr 1e-3 annealed over 6M steps, gamma 0.99, no bound on sigma, in one process. It rises
#: above the random policy within about 131k steps (fast mode) and walks after 0.4-1M, but it
#: falls more often than :data:`CONFIG`'s walker (benchmarks/RESULTS.md).
LECTURE_CONFIG = {**PREVIOUS_CONFIG, "n_envs": 16, "n_steps": 256, "batch_size": 512, "lr": 1e-3,
                  "lr_decay_steps": 6_000_000, "gamma": 0.99, "log_std_bounds": None}


def moving_average_max(returns: list[float], window: int = 100) -> float:
    """The paper's "max average reward": the best mean of ``window`` consecutive episodes."""
    import numpy as np

    r = np.asarray(returns, dtype=float)
    if len(r) < window:
        return float(r.mean()) if len(r) else float("nan")
    c = np.cumsum(np.insert(r, 0, 0.0))
    return float(((c[window:] - c[:-window]) / window).max())


def moving_average(returns: list[float], episodes_per_update: list[int], window: int = 100) -> list:
    """After each update, the mean of the last ``window`` training episodes (None until there are)."""
    import numpy as np

    c = np.cumsum(np.insert(np.asarray(returns, dtype=float), 0, 0.0))
    out, n = [], 0
    for k in episodes_per_update:
        n += k
        out.append(float((c[n] - c[n - window]) / window) if n >= window else None)
    return out


def train(seed: int = 0, out_dir: Path = HERE, progress: bool = True, **overrides) -> int:
    """``rlcourse train ppo-walker --seed S``: train :data:`CONFIG` from scratch, evaluate, write both files.

    The record's ``wall_time_minutes`` is the training alone (``steps_per_second`` with it);
    the evaluation afterwards takes ``eval_minutes``. The load average of the machine before
    and after says how far other work may have slowed the run down.
    """
    import os

    import numpy as np
    import torch

    from course_lib.algos import ppo

    torch.set_num_threads(1)
    cfg = ppo.PPOConfig(**{**CONFIG, **overrides, "seed": seed})
    load_start = os.getloadavg()[0]
    t0 = time.time()
    agent, history = ppo.train(cfg, progress=progress)
    minutes = (time.time() - t0) / 60
    load_end = os.getloadavg()[0]
    t1 = time.time()
    returns = ppo.evaluate(agent, episodes=EVAL_EPISODES, seed=EVAL_SEED)
    out_dir = Path(out_dir)
    agent.save(out_dir / CHECKPOINT.name)
    record_ = {
        "command": f"rlcourse train ppo-walker --seed {seed}", "seed": seed,
        "steps": history["steps"][-1], "wall_time_minutes": round(minutes, 2),
        "steps_per_second": round(history["steps"][-1] / (minutes * 60)),
        "eval_minutes": round((time.time() - t1) / 60, 2),
        "load_average_start": round(load_start, 2), "load_average_end": round(load_end, 2),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "date": time.strftime("%Y-%m-%d"), "config": {**CONFIG, **overrides, "hidden": list(cfg.hidden)},
        "eval_episodes": EVAL_EPISODES, "eval_seed": EVAL_SEED,
        "eval_mean_return": float(returns.mean()), "eval_std_return": float(returns.std()),
        "eval_min_return": float(returns.min()), "eval_falls": int((returns < 0).sum()),
        "max_average_reward": moving_average_max(history["all_returns"]),
        "max_episode_reward": float(np.max(history["all_returns"])),
        "training_episodes": len(history["all_returns"]),
        "curve": {"steps": history["steps"], "episode_return": history["episode_return"],
                  "average_100": moving_average(history["all_returns"], history["episodes"])},
    }
    (out_dir / RECORD.name).write_text(json.dumps(record_, indent=1))
    print(f"wrote {out_dir / CHECKPOINT.name}: {minutes:.1f} min of training, mean return "
          f"{returns.mean():.1f} ± {returns.std():.1f} over {EVAL_EPISODES} episodes, best average of "
          f"100 training episodes {record_['max_average_reward']:.1f}")
    return 0


def record() -> dict:
    if not RECORD.exists():
        raise FileNotFoundError(f"{RECORD} is missing: run `rlcourse train ppo-walker`")
    return json.loads(RECORD.read_text())


def load():
    from course_lib.algos.ppo import PPOAgent

    if not CHECKPOINT.exists():
        raise FileNotFoundError(f"{CHECKPOINT} is missing: run `rlcourse train ppo-walker`")
    return PPOAgent.load(CHECKPOINT)


def evaluate(episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED) -> dict:
    """The shipped walker on ``episodes`` deterministic episodes, episode ``i`` reset with ``seed + i``.

    The defaults are the record's evaluation (:data:`EVAL_EPISODES` from :data:`EVAL_SEED`).
    """
    from course_lib.algos import ppo

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    returns = ppo.evaluate(load(), episodes=episodes, seed=seed)
    return {"name": "ppo-walker", "episodes": int(episodes), "seed": int(seed),
            "mean_return": float(returns.mean()), "std_return": float(returns.std()),
            "min_return": float(returns.min()), "max_return": float(returns.max())}


def walk(agent, seed: int = EVAL_SEED, n_envs: int = 10) -> dict:
    """One deterministic episode of ``agent``, its return taken apart as the environment makes it.

    ``BipedalWalker-v3`` pays each step the change of ``130 x / SCALE`` (moving forward) and of
    ``−5 |hull angle|`` (tilting the hull), minus ``0.00035 · 80 · Σ |a_j|`` (torque), and
    replaces all of it by −100 on a fall. Returns ``return``, ``steps``, the parts
    ``forward``, ``hull``, ``torque`` and ``fall`` (their sum is the return), ``end``:
    ``"falling"`` or ``"arriving"`` (both terminations) or ``"time limit"`` (a truncation),
    and ``full_torque``: the share of the walk's (step, joint) pairs at full torque, ``|a_j| = 1``
    (a policy mean at or beyond the action box's edge).
    The return is that of ``ppo.evaluate(agent, 1, seed, n_envs=n_envs)``, bit for bit.
    """
    import gymnasium as gym
    import numpy as np
    from gymnasium.envs.box2d.bipedal_walker import SCALE

    env = gym.make("BipedalWalker-v3")
    obs, _ = env.reset(seed=seed)
    w = env.unwrapped
    x, angle = w.hull.position[0], w.hull.angle
    out = {"return": 0.0, "steps": 0, "forward": 0.0, "hull": 0.0, "torque": 0.0, "fall": 0.0}
    full = 0
    while True:
        # in a batch of the shape ppo.evaluate uses, so that this walk is its episode, bit for bit
        a = agent.act(np.repeat(obs[None], n_envs, axis=0))[0]
        obs, r, terminated, truncated, _ = env.step(a)
        out["return"] += r
        out["steps"] += 1
        full += int((np.abs(a) >= 1.0).sum())
        if terminated and (w.game_over or w.hull.position[0] < 0):
            out["fall"] += r
            out["end"] = "falling"
            break
        out["forward"] += 130 * (w.hull.position[0] - x) / SCALE
        out["hull"] -= 5.0 * (abs(w.hull.angle) - abs(angle))
        out["torque"] -= 0.00035 * 80 * float(np.clip(np.abs(a), 0, 1).sum())
        x, angle = w.hull.position[0], w.hull.angle
        if terminated or truncated:
            out["end"] = "arriving" if terminated else "time limit"
            break
    env.close()
    out["full_torque"] = full / (out["steps"] * env.action_space.shape[0])
    return {k: (float(v) if isinstance(v, float) else v) for k, v in out.items()}


def table_rows() -> list[tuple[str, dict]]:
    """Our rows of the paper's results table, from the records of our own training runs."""
    rows = [("PPO (ours, pretrained)", record())]
    ddpg = HERE / "ddpg_walker.json"
    if ddpg.exists():
        rows.append(("DDPG (ours)", json.loads(ddpg.read_text())))
    return rows
