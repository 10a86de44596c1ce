"""Lecture 06's residual swarm: MADDPG learns a *correction* of the cooperative Voronoi heuristic.

``rlcourse train maddpg-pursuit-residual [--seed S]`` trains the same MADDPG as
:mod:`~course_lib.pretrained.maddpg_pursuit` (one shared actor, the arena's symmetries,
:func:`~course_lib.pretrained.maddpg_pursuit.course_config`) with four changes, and writes
``maddpg_pursuit_residual.pt`` and ``.json`` (the same record as the swarm learned from scratch,
evaluated on the same reserved starts next to the same hand-made teams).
``rlcourse eval maddpg-pursuit-residual --episodes K --seed S`` evaluates it on other starts.

The changes (:data:`RESIDUAL_ENV`, :data:`RESIDUAL`):

* **a base controller** (``base_controller="voronoi"``): pursuer *i*'s action ``a_i`` no longer
  is its turn rate but a correction of the Voronoi heuristic's turn ``u_i`` (head for the
  midpoint of the edge shared with the evader's cell): the turn is
  ``ω_max · clip(u_i + 2 a_i, −1, 1)`` (residual RL). An action of zero is the heuristic;
* **a reward on the evader's Voronoi area** (``reward="area"``): ``−A_e / 100²`` per step, the
  quantity the paper says the pursuers minimize, instead of eq. (19)'s distance of the closest
  pursuer, which pays only the closest one;
* **a critic that looks further ahead and less exploration**: γ = 0.99 (Table 1's; a capture
  takes about 100 steps, and γ = 0.95 looks about 20 ahead) and σ from 0.15 down to 0.05
  instead of 0.6 → 0.1: the base is already good, so large random corrections only spoil it;
* **a price on corrections**: ``action_reg = 0.1`` (lecture 05's default 0.001) on the actor's
  pre-tanh output, so a correction has to earn its keep in Q.

Budget: 250 × 256 transitions (a 350 × 256 run took 20 minutes, beside another run, in this
env, whose base and reward compute Voronoi cells every step).

Measured (2026-12-17, ``benchmarks/RESULTS.md``, "The shipped residual swarm"), two training
seeds, each 13 minutes with the other on the second core; deterministic; 200 reserved
evaluation starts and 200 fresh starts from :data:`FRESH_SEED`:

| | seed 0, evaluation | seed 0, fresh | seed 1, evaluation | seed 1, fresh |
|---|---|---|---|---|
| residual swarm: rate, steps to capture | 100 %, 73.6 | 99.5 %, 71.6 | 100 %, 75.5 | 100 %, 73.2 |
| pure pursuit | 81 %, 104.9 | 87 %, 102.0 | (the same starts) | |
| time / pure pursuit's (target ≤ 0.85) | 0.70 | 0.70 | 0.72 | 0.72 |
| the Voronoi heuristic alone | 100 %, 72.1 | 100 %, 67.8 | | |

So the target holds on both seeds and both sets of starts. But the swarm is 1.5–5.4 steps
*slower than its own zero-correction start*, the heuristic alone, and it captures as well when
shown its teammates frozen at their start positions: the cooperation is the heuristic's, and
what the learning achieved is to stay close to it. With lecture 05's penalty of 0.001 the same
recipe drifted further from its base (86.2 steps on seed 0 and 101.7 on seed 1, 0.82 × and
0.97 × pure pursuit's: the target failed on seed 1). Lecture 06 section 7 teaches it that way.

The reserved evaluation starts (``maddpg_pursuit.EVAL_SEED``) were used to choose this recipe
among the runs in RESULTS, so :func:`train` also evaluates on :data:`FRESH_SEED`'s starts
(``record["fresh_starts"]``). The run from seed 1 ships as ``maddpg_pursuit_residual_seed1.pt``
and ``.json`` (:func:`seed_files`).
"""

from __future__ import annotations

import json
from pathlib import Path

from course_lib.pretrained import RECIPES, Recipe
from course_lib.pretrained import maddpg_pursuit as mp

NAME = "maddpg-pursuit-residual"
HERE = Path(__file__).parent
CHECKPOINT = HERE / "maddpg_pursuit_residual.pt"
RECORD = HERE / "maddpg_pursuit_residual.json"
RESIDUAL_ENV: dict = {"base_controller": "voronoi", "reward": "area"}
RESIDUAL = dict(gamma=0.99, action_noise=0.15, noise_final=0.05, action_reg=0.1)
FRESH_SEED = 2_000_000  # starts 2 000 000 … : see train()
OTHER_SEEDS = (1,)  # the same recipe from other training seeds: their actors and records ship too
EPISODES = 250  # the budget: 250 × 256 transitions (see the docstring)


def residual_config(episodes: int = EPISODES, **overrides):
    """:func:`~course_lib.pretrained.maddpg_pursuit.course_config` with :data:`RESIDUAL`."""
    return mp.course_config(episodes, **{**RESIDUAL, **overrides})


def fresh_evaluation(agents, episodes: int = mp.EVAL_EPISODES) -> dict:
    """:func:`~course_lib.pretrained.maddpg_pursuit.compare` on ``episodes`` starts from
    :data:`FRESH_SEED`, with ``"seed"`` and ``"episodes"``."""
    return {"seed": FRESH_SEED, "episodes": episodes, **mp.compare(agents, episodes, FRESH_SEED)}


def train(seed: int = 0, out_dir: Path | str = HERE, progress: bool = True, episodes: int = EPISODES,
          eval_episodes: int = mp.EVAL_EPISODES, **overrides) -> int:
    """Train, write the actors and the record; the record also evaluates the actors on starts
    from :data:`FRESH_SEED` (``"fresh_starts"``): this recipe was chosen among runs evaluated on
    the reserved starts of ``maddpg_pursuit.EVAL_SEED``, so only starts nobody looked at can
    say whether it holds."""
    out_dir = Path(out_dir)
    record = mp.train_and_record(residual_config(episodes, **overrides), RESIDUAL_ENV, NAME,
                                 out_dir / CHECKPOINT.name, out_dir / RECORD.name, seed, progress,
                                 eval_episodes)
    record["fresh_starts"] = fresh_evaluation(load_actors(out_dir / CHECKPOINT.name), eval_episodes)
    (out_dir / RECORD.name).write_text(json.dumps(record, indent=1))
    return 0


def seed_files(seed: int) -> tuple[Path, Path]:
    """The checkpoint and record of the run from training seed ``seed`` (0: the shipped swarm;
    :data:`OTHER_SEEDS`: the same recipe's other runs, written by ``train(seed, out_dir)`` and
    renamed)."""
    if seed == 0:
        return CHECKPOINT, RECORD
    if seed not in OTHER_SEEDS:
        raise ValueError(f"no shipped run of {NAME} from seed {seed!r}; shipped: {(0, *OTHER_SEEDS)}")
    return (HERE / f"{CHECKPOINT.stem}_seed{seed}.pt", HERE / f"{RECORD.stem}_seed{seed}.json")


def load_actors(path: Path | str = CHECKPOINT):
    """The shipped residual actors (``agents.env_kwargs``: :data:`RESIDUAL_ENV`)."""
    return mp.load_actors(path, NAME)


def evaluate(episodes: int = mp.EVAL_EPISODES, seed: int | None = None,
             path: Path | str = CHECKPOINT) -> dict:
    """``rlcourse eval maddpg-pursuit-residual --episodes K --seed S``: as
    :func:`~course_lib.pretrained.maddpg_pursuit.evaluate`, for the residual swarm."""
    return mp.evaluate(episodes, seed, path, NAME)


RECIPES[NAME] = Recipe(NAME, train, evaluate)
