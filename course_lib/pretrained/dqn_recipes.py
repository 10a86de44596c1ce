"""Recipes ``dqn-cartpole`` and ``dqn-lunar-lander``: DQN agents of lecture 08.

``rlcourse train dqn-cartpole [--seed S]`` trains :data:`CARTPOLE` with
:func:`course_lib.algos.dqn.train`; ``rlcourse train dqn-lunar-lander`` trains :data:`LUNAR`.
During training the greedy policy is evaluated every ``eval_every`` steps on
``eval_episodes`` *validation* episodes (seeds ``eval_seed + i``) and the Q-network of the
best evaluation is kept (``keep_best``): DQN's greedy policy can get worse again after it
was good, and keeping the best validated network is the usual cure. The kept network is then
evaluated on :data:`EVAL_EPISODES` *test* episodes whose seeds (``SPECS[name]["eval_seed"]
+ i``) neither training nor the choice of network saw, and saved with its record:

* ``dqn_cartpole.pt`` / ``dqn_lunar_lander.pt``: the Q-network and the configuration;
* ``dqn_cartpole.json`` / ``dqn_lunar_lander.json``: command, seed, configuration, steps,
  updates, wall and CPU time (with the load average), the validation curve, the training
  episodes' returns and the test evaluation per episode.

``rlcourse eval dqn-cartpole --episodes K --seed S`` evaluates a shipped agent.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from course_lib.algos.dqn import DQNConfig
from course_lib.pretrained import RECIPES, Recipe

HERE = Path(__file__).parent
EVAL_EPISODES = 100

#: CartPole-v1: four environments stepped together, a 256 × 256 network (rl-zoo's), bursts of
#: updates, ε down to 0.04 over the first 10 % of the steps. The earlier 64 × 64 network with ε
#: over 16 % reached 475 on only 6 of 10 seeds (benchmarks/RESULTS.md has the runs that led here,
#: on tuning seeds 100-119, and the comparison with SB3 on seeds 0-9).
CARTPOLE = DQNConfig(env_id="CartPole-v1", n_envs=4, total_steps=40_000, buffer_size=100_000, batch_size=64,
                     lr=2.3e-3, gamma=0.99, learning_starts=1_000, train_freq=64, gradient_steps=32,
                     target_update_interval=32, exploration_fraction=0.10, eps_end=0.04, hidden=(128, 128),
                     eval_every=1_000, eval_episodes=10, eval_seed=100_000)

#: LunarLander-v3: eight environments, Double DQN, a 128 × 128 network, one update per four steps.
LUNAR = DQNConfig(env_id="LunarLander-v3", n_envs=8, total_steps=400_000, buffer_size=100_000, batch_size=128,
                  lr=6.3e-4, gamma=0.99, learning_starts=10_000, train_freq=8, gradient_steps=2,
                  target_update_interval=250, exploration_fraction=0.25, eps_end=0.05, double=True,
                  hidden=(128, 128), eval_every=20_000, eval_episodes=20, eval_seed=200_000)

#: rl-zoo's published DQN result for LunarLander (DLR-RM/rl-baselines3-zoo, benchmark.md: "dqn
#: LunarLander-v2 154.382 ± 79.241, 100k steps, 200 evaluation episodes", one training run,
#: deterministic policy; its hyperparams/dqn.yml now lists the same settings for LunarLander-v3).
RL_ZOO_LUNAR = {"mean_reward": 154.382, "std_reward": 79.241, "n_timesteps": 100_000, "eval_episodes": 200,
                "env_id": "LunarLander-v2",
                "source": "github.com/DLR-RM/rl-baselines3-zoo, benchmark.md (dqn, LunarLander-v2)"}

SPECS = {
    "dqn-cartpole": {"config": CARTPOLE, "file": "dqn_cartpole", "eval_seed": 1_000_000, "solved": 475.0},
    "dqn-lunar-lander": {"config": LUNAR, "file": "dqn_lunar_lander", "eval_seed": 2_000_000,
                         "solved": 200.0},
}


def paths(name: str, out_dir: Path | str = HERE) -> tuple[Path, Path]:
    """``(checkpoint, record)`` of recipe ``name`` in ``out_dir``."""
    if name not in SPECS:
        raise ValueError(f"unknown DQN recipe {name!r}; known: {sorted(SPECS)}")
    out_dir = Path(out_dir)
    return out_dir / f"{SPECS[name]['file']}.pt", out_dir / f"{SPECS[name]['file']}.json"


def load(name: str, path: Path | str | None = None):
    """The shipped :class:`~course_lib.algos.dqn.DQNAgent` of recipe ``name``."""
    from course_lib.algos.dqn import DQNAgent

    path = Path(path) if path is not None else paths(name)[0]
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `rlcourse train {name}`")
    return DQNAgent.load(path)


def shipped(name: str, out_dir: Path | str = HERE) -> bool:
    """Whether recipe ``name``'s checkpoint and record are both in ``out_dir``."""
    return all(p.exists() for p in paths(name, out_dir))


def record(name: str, out_dir: Path | str = HERE) -> dict:
    rec = paths(name, out_dir)[1]
    if not rec.exists():
        raise FileNotFoundError(f"{rec} is missing: run `rlcourse train {name}`")
    return json.loads(rec.read_text())


def config_dict(config: DQNConfig) -> dict:
    from dataclasses import asdict

    d = asdict(config)
    d["hidden"] = list(d["hidden"])
    return d


def evaluate(name: str, episodes: int = EVAL_EPISODES, seed: int | None = None,
             path: Path | str | None = None) -> dict:
    """Greedy returns of recipe ``name``'s shipped agent on ``episodes`` test episodes
    (episode ``i`` reset with seed ``seed + i``; default seed: the recipe's test seed)."""
    from course_lib.algos.dqn import evaluate as run

    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    spec = SPECS[name]
    seed = spec["eval_seed"] if seed is None else int(seed)
    agent = load(name, path)
    G = run(agent, agent.config.env_id, int(episodes), seed)
    return {"name": name, "env_id": agent.config.env_id, "episodes": int(episodes), "seed": seed,
            "mean_return": float(G.mean()), "std_return": float(G.std()), "min_return": float(G.min()),
            "max_return": float(G.max()), "solved_threshold": spec["solved"]}


def train(name: str, seed: int = 0, out_dir: Path | str = HERE, progress: bool = True,
          test_episodes: int = EVAL_EPISODES, **overrides) -> int:
    """Train recipe ``name`` (``overrides`` replace fields of its configuration), keep the best
    validated network, evaluate it on ``test_episodes`` test episodes, write checkpoint and record."""
    from dataclasses import replace

    import torch

    from course_lib.algos import dqn

    spec = SPECS[name]
    config = replace(spec["config"], **overrides)
    load_before = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    agent, h = dqn.train(config, seed=seed, progress=progress, desc=name, keep_best=True)
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    checkpoint, rec_path = paths(name, out_dir)
    agent.save(checkpoint)
    G = dqn.evaluate(agent, config.env_id, test_episodes, spec["eval_seed"])
    every = max(1, len(h["episode_return"]) // 500)          # at most ~500 points of the training curve
    rec = {
        "command": f"rlcourse train {name} --seed {seed}", "recipe": name, "seed": seed,
        "config": config_dict(config), "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "load_average": [round(load_before, 1), round(os.getloadavg()[0], 1)],
        "wall_seconds": round(seconds, 1), "cpu_seconds": round(cpu_seconds, 1),
        "train_seconds": round(float(h["train_time"]), 1),
        "steps": int(h["steps"]), "updates": int(h["updates"]),
        "best_step": h["best_step"], "best_validation_return": h["best_eval"],
        "validation": {"step": h["eval_step"].tolist(), "mean_return": h["eval_mean_return"].tolist()},
        "training_episodes": {"step": h["episode_step"][::every].tolist(),
                              "return": h["episode_return"][::every].tolist()},
        "eval_episodes": test_episodes, "eval_seed": spec["eval_seed"],
        "eval_mean_return": float(G.mean()), "eval_std_return": float(G.std()),
        "eval_returns": [float(g) for g in G], "solved_threshold": spec["solved"],
        "checkpoint_bytes": checkpoint.stat().st_size,
    }
    if name == "dqn-lunar-lander":
        rec["reference"] = RL_ZOO_LUNAR
    rec_path.write_text(json.dumps(rec, indent=1) + "\n")
    print(json.dumps({k: rec[k] for k in ("command", "steps", "wall_seconds", "cpu_seconds", "best_step",
                                           "best_validation_return", "eval_mean_return", "eval_std_return")}))
    return 0


# -- lecture 08's study: what replay, the target network and Double DQN buy on CartPole ------------

STUDY_RECORD = HERE / "dqn_cartpole_study.json"
STUDY_VARIANTS = {"DQN": {}, "no replay": {"replay": False}, "no target network": {"target_network": False},
                  "Double DQN": {"double": True}}
STUDY_STEPS, STUDY_SEEDS = 30_000, (0, 1, 2, 3, 4)
STUDY_EVAL_SEED = 3_000_000


def study(steps: int = STUDY_STEPS, seeds=STUDY_SEEDS, variants: dict | None = None, eval_episodes: int = 20,
          progress: bool = True) -> dict:
    """Train :data:`CARTPOLE` and each of :data:`STUDY_VARIANTS` (one change each) for ``steps``
    env steps per seed, and measure every final network (no choice of the best one here):

    * ``final``: the greedy policy's mean return on ``eval_episodes`` test episodes;
    * ``curve``: the validation evaluations during training (``CARTPOLE.eval_every`` apart),
      and ``area``: their mean, a measure of how fast and how steadily a variant learns;
    * ``predicted``, ``obtained``: :func:`~course_lib.algos.dqn.overestimation` over the first
      100 steps of 5 greedy episodes: the network's ``Q(s_t, a_t)`` against the discounted return
      that followed.

    Returns ``{"steps", "seeds", "config", "variants": {name: {"overrides", "runs": [...]}}}``.
    """
    from dataclasses import replace

    from course_lib.algos import dqn

    variants = STUDY_VARIANTS if variants is None else variants
    out = {"steps": int(steps), "seeds": [int(s) for s in seeds], "config": config_dict(CARTPOLE),
           "eval_episodes": eval_episodes, "eval_seed": STUDY_EVAL_SEED, "variants": {}}
    for name, overrides in variants.items():
        cfg = replace(CARTPOLE, total_steps=int(steps), **overrides)
        runs = []
        for seed in seeds:
            agent, h = dqn.train(cfg, seed=int(seed), progress=progress, desc=f"{name}, seed {seed}")
            G = dqn.evaluate(agent, cfg.env_id, eval_episodes, STUDY_EVAL_SEED)
            over = dqn.overestimation(agent, cfg.env_id, episodes=5, seed=STUDY_EVAL_SEED, horizon=100)
            runs.append({"seed": int(seed), "final": float(G.mean()),
                         "area": float(h["eval_mean_return"].mean()),
                         "curve": {"step": h["eval_step"].tolist(),
                                   "mean_return": h["eval_mean_return"].tolist()},
                         "predicted": over["predicted"], "obtained": over["obtained"],
                         "train_seconds": round(float(h["train_time"]), 1)})
        out["variants"][name] = {"overrides": overrides, "runs": runs}
    return out


def write_study(path: Path | str = STUDY_RECORD, **kwargs) -> dict:
    """Run :func:`study` and write it as the record lecture 08 reads (``benchmarks/dqn.py --study``)."""
    t0 = time.perf_counter()
    result = study(**kwargs)
    result.update(command="python benchmarks/dqn.py --study", date=time.strftime("%Y-%m-%d"),
                  wall_seconds=round(time.perf_counter() - t0, 1),
                  load_average=round(os.getloadavg()[0], 1))
    Path(path).write_text(json.dumps(result, indent=1) + "\n")
    return result


def study_record(path: Path | str = STUDY_RECORD) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `python benchmarks/dqn.py --study`")
    return json.loads(path.read_text())


for _name in SPECS:
    RECIPES[_name] = Recipe(_name, functools.partial(train, _name), functools.partial(evaluate, _name))
