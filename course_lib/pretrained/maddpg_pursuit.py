"""MADDPG pursuers of lecture 06: four pursuers against the Voronoi evader, the paper's Table 1.

``rlcourse train maddpg-pursuit [--seed S]`` trains lecture 05's MADDPG
(:mod:`course_lib.algos.maddpg`) on :class:`~course_lib.envs.pursuit_evasion.PursuitEvasionEnv`
with :func:`course_config` on the arena's symmetries and writes ``maddpg_pursuit.pt`` (the
actors only: that is all decentralized execution needs) and ``maddpg_pursuit.json`` (command, seed, steps,
episodes, wall time, the capture-rate curve's milestones and a deterministic evaluation
next to the hand-made pursuers of :data:`BASELINES` on the same reserved evaluation starts).
``rlcourse eval maddpg-pursuit --episodes K --seed S`` evaluates the shipped actors and the
baselines on the starts of seeds ``S … S + K − 1``.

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

Those evaluations used seeds 50 000 … (now :data:`TUNE_SEED`: every choice above was made on
them). The shipped record re-evaluates the same actors on 200 starts from :data:`EVAL_SEED`,
reserved for that (2026-12-17): the swarm captures 92 % in 153 steps on average, pure pursuit
81 % in 105, the intercept heuristic 99 % in 86 and the Voronoi heuristic 100 % in 72. So the
swarm captures more often than pure pursuit but takes 1.46 × its time, short of lecture 06's
target (≤ 0.85 ×). Shown its teammates frozen at their start positions it captures only 49 %:
the actors use their teammates' observations. Runs with the env's other options (a reward on
the evader's cell area, teammates' offsets, a residual policy on top of pure pursuit), stopped
before their budget was spent, are in ``benchmarks/RESULTS.md``. The one that reached the target,
a correction of the Voronoi heuristic paid by the evader's cell area, is shipped as a second
recipe, :mod:`course_lib.pretrained.maddpg_pursuit_residual` (lecture 06, section 7).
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
PAPER_ENV: dict = {}   # PursuitEvasionEnv's defaults: the paper's reward (eq. 19) and observation
COURSE_ENV: dict = {}  # the env options the course trains with: the paper's (see the docstring)
TUNE_SEED = 50_000     # starts 50 000 … : every choice of the recipe was made on these
EVAL_SEED, EVAL_EPISODES = 1_000_000, 200  # starts 1 000 000 … : reserved for the final evaluation
BASELINES = ("random", "pure_pursuit", "intercept", "voronoi")
AREA_STEPS = 100  # the cooperation measure: the evader's mean cell area over the first 100 steps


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


def make_env(env: dict | None = None, **kwargs):
    """A :class:`PursuitEvasionEnv` with the options ``env`` (default :data:`COURSE_ENV`)."""
    from course_lib.envs.pursuit_evasion import PursuitEvasionEnv

    return PursuitEvasionEnv(**{**(COURSE_ENV if env is None else env), **kwargs})


def train_swarm(config, seed: int = 0, progress: bool = True, augment: bool = COURSE_AUGMENT,
                desc: str = "MADDPG pursuers", env: dict | None = None, callback=None):
    """Lecture 05's ``maddpg.train`` on :class:`PursuitEvasionEnv` (``config.n_envs`` copies with the
    options ``env``, default :data:`COURSE_ENV`), with every replay mini-batch mapped by a random
    symmetry of the arena if ``augment``. Returns ``(agents, history)``; ``agents.env_kwargs``
    holds the env options."""
    from course_lib.algos.maddpg import train
    from course_lib.envs.pursuit_evasion import symmetry_augment

    env = dict(COURSE_ENV if env is None else env)
    agents, history = train(lambda: make_env(env), config, seed=seed, progress=progress, desc=desc,
                            augment=symmetry_augment if augment else None, callback=callback)
    agents.env_kwargs = env
    return agents, history


def initial_actors(config, seed: int = 0, env: dict | None = None):
    """The actors :func:`train_swarm` starts from with this ``seed``: the same random weights,
    before any training (the baseline "untrained swarm")."""
    import torch

    from course_lib.algos.maddpg import MADDPG

    e = make_env(env)
    old = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)
    torch.manual_seed(seed)  # as maddpg.train does before it builds the networks
    agents = MADDPG(e.n_pursuers, e.obs_dim, 1, config, e.possible_agents)
    torch.set_num_threads(old)
    agents.env_kwargs = dict(COURSE_ENV if env is None else env)
    return agents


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


def capture_time_curve(history: dict, window: int = 50):
    """The mean length [steps] of the captured ones among the last ``window`` training episodes,
    after every episode (NaN while none of them is captured)."""
    import numpy as np

    c = np.asarray(history.get("captured", []), dtype=float)
    t = np.asarray(history.get("step", np.zeros(len(c))), dtype=float)
    out = np.full(len(c), np.nan)
    for k in range(len(c)):
        lo = max(0, k + 1 - window)
        caught = c[lo:k + 1] > 0
        if caught.any():
            out[k] = t[lo:k + 1][caught].mean()
    return out


def first_episode_reaching(history: dict, rate: float = 0.9, window: int = 50) -> int | None:
    """The first training episode (1-based) after which the last ``window`` episodes' capture rate is
    at least ``rate`` (only counted once ``window`` episodes exist); None if never."""
    import numpy as np

    curve = capture_curve(history, window)
    ok = np.flatnonzero(curve[window - 1:] >= rate) if len(curve) >= window else []
    return int(ok[0] + window) if len(ok) else None


def save_actors(agents, path: Path | str) -> None:
    """Save what decentralized execution needs: the actors, the configuration and the env options
    (a few hundred kB)."""
    import dataclasses

    import torch

    cfg = dataclasses.asdict(agents.config)
    cfg["hidden"] = list(cfg["hidden"])
    torch.save({"n_agents": agents.n_agents, "obs_dim": agents.obs_dim, "act_dim": agents.act_dim,
                "agents": agents.agents, "config": cfg, "actors": agents.actors.state_dict(),
                "env": dict(getattr(agents, "env_kwargs", PAPER_ENV))}, path)


def load_actors(path: Path | str = CHECKPOINT, name: str = NAME):
    """A :class:`~course_lib.algos.maddpg.MADDPG` with the actors from ``path`` (critics untrained);
    ``agents.env_kwargs``: the env options it was trained with."""
    import dataclasses

    import torch

    from course_lib.algos.maddpg import MADDPG, MADDPGConfig

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `rlcourse train {name}`")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or "actors" not in state:
        raise ValueError(f"{path} is not a checkpoint written by maddpg_pursuit.save_actors")
    known = {f.name for f in dataclasses.fields(MADDPGConfig)}  # only the actors matter for acting
    cfg = {k: v for k, v in state["config"].items() if k in known}
    cfg["hidden"] = tuple(cfg["hidden"])
    agents = MADDPG(state["n_agents"], state["obs_dim"], state["act_dim"], MADDPGConfig(**cfg),
                    state["agents"])
    agents.actors.load_state_dict(state["actors"])
    agents.env_kwargs = dict(state.get("env", PAPER_ENV))
    return agents


def policy_of(agents, teammates: str = "seen"):
    """The actors without noise, as ``policy(env, obs, rng)`` for ``pursuit_evasion.run_episodes``.

    ``teammates="frozen"`` is the test of cooperation: every pursuer is shown its teammates
    (the observation's entries after the first 8: distances or offsets) where they were at the
    episode's start, while everything about itself and the evader stays true. A policy that
    ignores its teammates plays exactly as before; one that uses them plays differently.
    """
    import numpy as np

    if teammates not in ("seen", "frozen"):
        raise ValueError(f"teammates must be 'seen' or 'frozen', got {teammates!r}")
    start: dict = {}

    def policy(env, obs, rng=None):
        if teammates == "frozen":
            if env.t == 0:
                start.clear()
                start.update({a: np.array(o[8:]) for a, o in obs.items()})
            obs = {a: np.concatenate([o[:8], start[a]]).astype(o.dtype) for a, o in obs.items()}
        return agents.act(obs)
    return policy


def baseline_policy(name: str):
    """``"random"``, ``"pure_pursuit"``, ``"intercept"`` or ``"voronoi"``: the hand-made pursuers of
    :mod:`course_lib.envs.pursuit_evasion`."""
    from course_lib.envs import pursuit_evasion as pe

    policies = {"random": pe.random_policy, "pure_pursuit": pe.pure_pursuit_policy,
                "intercept": pe.intercept_policy, "voronoi": pe.voronoi_pursuit_policy}
    if name not in policies:
        raise ValueError(f"unknown baseline {name!r}; choose one of {sorted(policies)}")
    return policies[name]


def compare(agents, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED,
            baselines=BASELINES, frozen: bool = True) -> dict:
    """The trained actors (``"maddpg"``), the same actors with their teammates frozen
    (``"maddpg_frozen"``, :func:`policy_of`; skipped if not ``frozen``) and the ``baselines`` on the
    same starts (episode ``j`` from seed ``seed + j``): per team the capture rate, the captures
    and steps per episode, the mean steps to capture (over captured episodes) and over all
    episodes, the evader's mean cell area over the first :data:`AREA_STEPS` steps, and the
    pursuers' largest angular gap at the capture (its median, and the share of captures with
    the evader surrounded, gap < 180°)."""
    import numpy as np

    from course_lib.envs.pursuit_evasion import area_over_time, run_episodes

    kwargs = dict(getattr(agents, "env_kwargs", PAPER_ENV))
    env = make_env(kwargs)
    # the hand-made teams command the turn itself, so they run without a base controller (whose
    # correction the swarm's actions are); reset(seed) gives both envs the same starts
    plain = make_env({k: v for k, v in kwargs.items() if k not in ("base_controller", "correction_scale")})
    teams = {"maddpg": (env, policy_of(agents))}
    if frozen:
        teams["maddpg_frozen"] = (env, policy_of(agents, teammates="frozen"))
    teams.update({name: (plain, baseline_policy(name)) for name in baselines})
    out = {}
    for name, (team_env, pol) in teams.items():
        r = run_episodes(team_env, pol, episodes, seed)
        caught = r["captured"] > 0
        out[f"{name}_capture_rate"] = r["capture_rate"]
        out[f"{name}_mean_capture_steps"] = r["mean_capture_steps"]
        out[f"{name}_mean_steps"] = r["mean_steps"]
        out[f"{name}_mean_area"] = float(area_over_time(r, AREA_STEPS).mean())
        gaps = np.degrees(r["gap"][caught])
        out[f"{name}_median_gap_deg"] = float(np.median(gaps)) if caught.any() else None
        out[f"{name}_surrounded"] = float(np.mean(gaps < 180)) if caught.any() else None
        out[f"{name}_captured"] = [int(c) for c in r["captured"]]
        out[f"{name}_steps"] = [int(t) for t in r["steps"]]
    return out


def summary(figures: dict) -> dict:
    """``figures`` (of :func:`compare`) without the per-episode lists, plus the swarm's capture
    time as a share of pure pursuit's (the lecture's target: ≤ 0.85)."""
    out = {k: v for k, v in figures.items() if not k.endswith(("_captured", "_steps")) or
           k.endswith(("_mean_capture_steps", "_mean_steps"))}
    m, p = figures.get("maddpg_mean_capture_steps"), figures.get("pure_pursuit_mean_capture_steps")
    out["capture_time_vs_pure_pursuit"] = m / p if m is not None and p else None
    return out


def make_record(agents, history: dict, config, minutes: float, seed: int, command: str,
                augment: bool = COURSE_AUGMENT, eval_episodes: int = EVAL_EPISODES) -> dict:
    """The record of one training run (what ``maddpg_pursuit.json`` holds and the lecture reads):
    command, seed, configuration, env options, time, the capture-rate curve's milestones, and a
    deterministic evaluation next to the baselines on the reserved evaluation starts."""
    import os

    import torch

    curve = capture_curve(history)
    times = capture_time_curve(history)

    def at(arr, k):  # the value after episode k (1-based), None if there is none
        return float(arr[k - 1]) if k >= 1 and len(arr) >= k and arr[k - 1] == arr[k - 1] else None

    return {"command": command, "seed": seed, "date": time.strftime("%Y-%m-%d"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "torch": torch.__version__,
            "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()},
            "env": dict(getattr(agents, "env_kwargs", COURSE_ENV)),
            "augment": augment, "training_minutes": round(minutes, 2),
            "training_episodes": int(len(curve)),
            "transitions": int(history["env_steps"][-1]) if len(curve) else 0,
            "capture_rate_at_episode_350": at(curve, 350),
            "capture_steps_at_episode_350": at(times, 350),
            "capture_rate_last_50": float(curve[-1]) if len(curve) else None,
            "capture_steps_last_50": at(times, len(times)),
            "first_episode_capture_rate_90": first_episode_reaching(history, 0.9),
            "eval_episodes": eval_episodes, "eval_seed": EVAL_SEED,
            **compare(agents, eval_episodes, EVAL_SEED)}


def train_and_record(cfg, env: dict, name: str, checkpoint: Path, record_path: Path, seed: int = 0,
                     progress: bool = True, eval_episodes: int = EVAL_EPISODES) -> dict:
    """Train with ``cfg`` in ``env`` on the symmetries, write the actors to ``checkpoint`` and the
    record (:func:`make_record`, command ``rlcourse train NAME --seed S``) to ``record_path``;
    the recipes of this module and of :mod:`~course_lib.pretrained.maddpg_pursuit_residual`."""
    t0 = time.time()
    agents, history = train_swarm(cfg, seed=seed, progress=progress, augment=COURSE_AUGMENT, env=env)
    minutes = (time.time() - t0) / 60
    save_actors(agents, checkpoint)
    record = make_record(agents, history, cfg, minutes, seed, f"rlcourse train {name} --seed {seed}",
                         COURSE_AUGMENT, eval_episodes)
    Path(record_path).write_text(json.dumps(record, indent=1))
    print(json.dumps({k: v for k, v in summary(record).items() if k != "config"}))
    return record


def train(seed: int = 0, out_dir: Path | str = HERE, progress: bool = True, episodes: int = PAPER_EPISODES,
          eval_episodes: int = EVAL_EPISODES, **overrides) -> int:
    out_dir = Path(out_dir)
    train_and_record(course_config(episodes, **overrides), COURSE_ENV, NAME, out_dir / CHECKPOINT.name,
                     out_dir / RECORD.name, seed, progress, eval_episodes)
    return 0


def evaluate(episodes: int = EVAL_EPISODES, seed: int | None = None, path: Path | str = CHECKPOINT,
             name: str = NAME) -> dict:
    """``rlcourse eval maddpg-pursuit --episodes K --seed S``: the shipped swarm (also with its
    teammates frozen) and the hand-made pursuers of :data:`BASELINES` on the same ``K`` starts
    (seeds ``S … S + K − 1``; ``seed=None``: :data:`EVAL_SEED`, the record's): capture rates,
    mean steps to capture, the evader's cell area, angular spread at capture."""
    if seed is None:
        seed = EVAL_SEED
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return {"name": name, "episodes": episodes, "seed": seed,
            **summary(compare(load_actors(path, name), episodes, seed))}


RECIPES[NAME] = Recipe(NAME, train, evaluate)
