"""MADDPG pursuers of lecture 06: four pursuers against the Voronoi evader, the paper's Table 1.

``rlcourse train maddpg-pursuit [--seed S]`` trains lecture 05's MADDPG
(:mod:`course_lib.algos.maddpg`) on :class:`~course_lib.envs.pursuit_evasion.PursuitEvasionEnv`
with :func:`course_config` on the arena's symmetries and writes ``maddpg_pursuit.pt`` (the
actors only: that is all decentralized execution needs) and ``maddpg_pursuit.json`` (command, seed, steps,
episodes, wall time, the capture-rate curve's milestones and a deterministic evaluation
against the random and pure-pursuit baselines on the same starts).
``rlcourse eval maddpg-pursuit`` evaluates the shipped actors.

Table 1 of the paper, and what we do with it:

| Table 1 | value | here |
|---|---|---|
| γ | 0.99 | ``gamma`` |
| τ | 0.1 | ``tau`` |
| actor / critic FC1, FC2 | 256, 128 | ``hidden=(256, 128)`` |
| actor / critic learning rate | 0.0001 | ``actor_lr``, ``critic_lr`` |
| batch size | 256 | ``batch_size`` |
| replay memory | 10M | a buffer holding the whole run (10M never fills in 350 episodes) |
| episodes | 2048 | the lecture trains 350, the paper's knee of Figure 5 |
| episode length | 256 | the env's ``max_cycles`` |

The paper does not give the exploration noise, the warm-up or how often the networks
are updated; :data:`UNSTATED` holds our choices (MADDPG's defaults for the noise, four
env copies stepped together with one update of every agent per joint step, i.e. one
update per four transitions: with Table 1's networks that is already about the most a
15-minute run on two CPU cores affords).

:func:`paper_config` is Table 1 exactly (the documented default). The course trains with
:func:`course_config`, which changes :data:`COURSE`, and on the arena's symmetries
(:data:`COURSE_AUGMENT`, :func:`course_lib.envs.pursuit_evasion.symmetry_augment`):

* **one actor for the four pursuers** (``shared_actor``): the swarm's robots are identical,
  so every pursuer's experience trains the one policy (execution stays decentralized);
* **every replay mini-batch mapped by a random symmetry of the square arena** (8 of them):
  eight times the data at no cost, exact because the simulator is equivariant;
* learning rates 3e-4 (actor) and 1e-3 (critic) instead of 1e-4, γ = 0.95 and τ = 0.01
  (lecture 05's MADDPG defaults) instead of 0.99 and 0.1;
* exploration noise σ from 0.6 down to 0.1 over the first :data:`NOISE_DECAY` = 5/7 of the
  transitions (250 of 350 episodes' worth), then constant (the paper gives none;
  :data:`UNSTATED` has our plain default 0.2 → 0.05 over the whole run);
* mini-batches of 512 transitions instead of 256.

Measured on 2026-12-13, seed 0, 350 × 256 transitions, one update per four transitions,
capture rate over training episodes 301–350 / deterministic evaluation on 100 starts
(benchmarks/RESULTS.md has every run):

* Table 1 exactly (learning rates 1e-4): 3 % captures in training episodes 120–160 (stopped);
* Table 1 with learning rates 1e-3: 38 % / 32 %;
* lr 1e-3, γ 0.95, τ 0.01, one actor per pursuer (the previously shipped run): 30 % / 45 %;
* plus the shared actor, noise 0.4 → 0.1, actor lr 3e-4: 72 % / 78 % (seed 1: 74 % / 86 %);
* plus the symmetries: 82 % / 68 %; with noise 0.6 → 0.1: 84 % / 85 % (seed 1: 68 % / 97 %);
* plus the noise reaching 0.1 after 5/7 of the transitions: 74 % / 90 % (seed 1: 86 % / 89 %);
* plus mini-batches of 512, i.e. :func:`course_config`, the shipped run: 88 % / 92 %, with
  ≥ 90 % first reached at episode 319 (seed 1: 96 % / 91 %, from episode 335);
* pure pursuit gets 91 %, random pursuers 0 % on the same starts.

Not kept: one critic shared by the pursuers (``shared_critic``), 72 % / 72 % (seed 1:
76 % / 86 %) with the noise over the whole run, no better than separate critics.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from course_lib.pretrained import RECIPES, Recipe

NAME = "maddpg-pursuit"
HERE = Path(__file__).parent
CHECKPOINT = HERE / "maddpg_pursuit.pt"
RECORD = HERE / "maddpg_pursuit.json"
EPISODE_LENGTH = 256      # Table 1
PAPER_EPISODES = 350      # "after approximately 350 episodes ... just under 100% captures" (Figure 5)
TABLE1 = dict(gamma=0.99, tau=0.1, hidden=(256, 128), actor_lr=1e-4, critic_lr=1e-4, batch_size=256)
UNSTATED = dict(n_envs=4, updates_per_step=1, learning_starts=2_000, action_noise=0.2, noise_final=0.05)
COURSE = dict(actor_lr=3e-4, critic_lr=1e-3, gamma=0.95, tau=0.01, shared_actor=True, action_noise=0.6,
              noise_final=0.1, batch_size=512)
NOISE_DECAY = 5 / 7  # σ reaches noise_final after this share of the budget: 250 of 350 episodes' steps
COURSE_AUGMENT = True  # train on the arena's 8 symmetries (pursuit_evasion.symmetry_augment)
EVAL_SEED, EVAL_EPISODES = 50_000, 100


def paper_config(episodes: int = PAPER_EPISODES, **overrides):
    """The MADDPG configuration of Table 1 for ``episodes`` episodes of 256 steps.

    ``total_steps = episodes × 256`` transitions: exactly ``episodes`` episodes if none ends
    early, more when captures end them early. ``overrides`` replace any field.
    """
    from course_lib.algos.maddpg import MADDPGConfig

    steps = int(episodes) * EPISODE_LENGTH
    fields = {**TABLE1, **UNSTATED, "total_steps": steps, "buffer_size": max(steps, 1)}
    fields.update(overrides)
    fields["hidden"] = tuple(fields["hidden"])
    return MADDPGConfig(**fields)


def course_config(episodes: int = PAPER_EPISODES, **overrides):
    """:func:`paper_config` with the course's changes (:data:`COURSE`, and the noise decaying over
    the first :data:`NOISE_DECAY` of the transitions); what the lecture trains."""
    noise_steps = max(1, round(int(episodes) * EPISODE_LENGTH * NOISE_DECAY))
    return paper_config(episodes, **{**COURSE, "noise_steps": noise_steps, **overrides})


def train_swarm(config, seed: int = 0, progress: bool = True, augment: bool = COURSE_AUGMENT,
                desc: str = "MADDPG pursuers"):
    """Lecture 05's ``maddpg.train`` on :class:`PursuitEvasionEnv` (``config.n_envs`` copies), with
    every replay mini-batch mapped by a random symmetry of the arena if ``augment``."""
    from course_lib.algos.maddpg import train
    from course_lib.envs.pursuit_evasion import PursuitEvasionEnv, symmetry_augment

    return train(PursuitEvasionEnv, config, seed=seed, progress=progress, desc=desc,
                 augment=symmetry_augment if augment else None)


def capture_curve(history: dict, window: int = 50):
    """The capture rate of the last ``window`` training episodes, after every episode (Figure 5)."""
    import numpy as np

    c = np.asarray(history.get("captured", []), dtype=float)  # none before an episode ends
    if not len(c):
        return c
    cs = np.concatenate([[0.0], np.cumsum(c)])
    idx = np.arange(1, len(c) + 1)
    lo = np.maximum(0, idx - window)
    return (cs[idx] - cs[lo]) / (idx - lo)


def first_episode_reaching(history: dict, rate: float = 0.9, window: int = 50) -> int | None:
    """The first training episode (1-based) after which the last ``window`` episodes' capture rate is
    at least ``rate`` (only counted once ``window`` episodes exist); None if never."""
    import numpy as np

    curve = capture_curve(history, window)
    ok = np.flatnonzero(curve[window - 1:] >= rate) if len(curve) >= window else []
    return int(ok[0] + window) if len(ok) else None


def save_actors(agents, path: Path | str) -> None:
    """Save what decentralized execution needs: the actors and the configuration (a few hundred kB)."""
    import dataclasses

    import torch

    cfg = dataclasses.asdict(agents.config)
    cfg["hidden"] = list(cfg["hidden"])
    torch.save({"n_agents": agents.n_agents, "obs_dim": agents.obs_dim, "act_dim": agents.act_dim,
                "agents": agents.agents, "config": cfg, "actors": agents.actors.state_dict()}, path)


def load_actors(path: Path | str = CHECKPOINT):
    """A :class:`~course_lib.algos.maddpg.MADDPG` with the actors from ``path`` (critics untrained)."""
    import dataclasses

    import torch

    from course_lib.algos.maddpg import MADDPG, MADDPGConfig

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `rlcourse train {NAME}`")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or "actors" not in state:
        raise ValueError(f"{path} is not a checkpoint written by maddpg_pursuit.save_actors")
    known = {f.name for f in dataclasses.fields(MADDPGConfig)}  # only the actors matter for acting
    cfg = {k: v for k, v in state["config"].items() if k in known}
    cfg["hidden"] = tuple(cfg["hidden"])
    agents = MADDPG(state["n_agents"], state["obs_dim"], state["act_dim"], MADDPGConfig(**cfg),
                    state["agents"])
    agents.actors.load_state_dict(state["actors"])
    return agents


def policy_of(agents):
    """The actors without noise, as ``policy(env, obs, rng)`` for ``pursuit_evasion.run_episodes``."""
    def policy(env, obs, rng=None):
        return agents.act(obs)
    return policy


def compare(agents, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED) -> dict:
    """Capture rates of the trained actors, random pursuers and pure pursuit on the same starts."""
    import numpy as np

    from course_lib.envs.pursuit_evasion import (
        PursuitEvasionEnv,
        pure_pursuit_policy,
        random_policy,
        run_episodes,
    )

    out = {}
    for name, pol in (("maddpg", policy_of(agents)), ("random", random_policy),
                      ("pure_pursuit", pure_pursuit_policy)):
        r = run_episodes(PursuitEvasionEnv(), pol, episodes, seed)
        caught = r["captured"] > 0
        out[f"{name}_capture_rate"] = r["capture_rate"]
        out[f"{name}_captured"] = [int(c) for c in r["captured"]]
        out[f"{name}_mean_capture_steps"] = float(np.mean(r["steps"][caught])) if caught.any() else None
    return out


def make_record(agents, history: dict, config, minutes: float, seed: int, command: str,
                augment: bool = COURSE_AUGMENT, eval_episodes: int = EVAL_EPISODES) -> dict:
    """The record of one training run (what ``maddpg_pursuit.json`` holds and the lecture reads):
    command, seed, configuration, time, the capture-rate curve's milestones, and a deterministic
    evaluation next to the random and pure-pursuit baselines on the same starts."""
    import os

    import torch

    curve = capture_curve(history)
    return {"command": command, "seed": seed, "date": time.strftime("%Y-%m-%d"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "torch": torch.__version__,
            "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()},
            "augment": augment, "training_minutes": round(minutes, 2),
            "training_episodes": int(len(curve)),
            "transitions": int(history["env_steps"][-1]) if len(curve) else 0,
            "capture_rate_at_episode_350": float(curve[349]) if len(curve) >= 350 else None,
            "capture_rate_last_50": float(curve[-1]) if len(curve) else None,
            "first_episode_capture_rate_90": first_episode_reaching(history, 0.9),
            "eval_episodes": eval_episodes, "eval_seed": EVAL_SEED,
            **compare(agents, eval_episodes, EVAL_SEED)}


def train(seed: int = 0, out_dir: Path | str = HERE, progress: bool = True, episodes: int = PAPER_EPISODES,
          eval_episodes: int = EVAL_EPISODES, **overrides) -> int:
    cfg = course_config(episodes, **overrides)
    t0 = time.time()
    agents, history = train_swarm(cfg, seed=seed, progress=progress, augment=COURSE_AUGMENT)
    minutes = (time.time() - t0) / 60
    out_dir = Path(out_dir)
    save_actors(agents, out_dir / CHECKPOINT.name)
    record = make_record(agents, history, cfg, minutes, seed, f"rlcourse train {NAME} --seed {seed}",
                         COURSE_AUGMENT, eval_episodes)
    (out_dir / RECORD.name).write_text(json.dumps(record, indent=1))
    print(json.dumps({k: v for k, v in record.items() if k != "config" and not k.endswith("_captured")}))
    return 0


def evaluate(episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED, path: Path | str = CHECKPOINT) -> dict:
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    return {"name": NAME, "episodes": episodes, "seed": seed, **compare(load_actors(path), episodes, seed)}


RECIPES[NAME] = Recipe(NAME, train, evaluate)
