"""Checkpoints trained by this project's own ``rlcourse train NAME`` recipes.

The recipe protocol
-------------------
Each recipe registers a :class:`Recipe` in :data:`RECIPES` with two functions:

``train(seed=0) -> int | None``
    trains, writes the checkpoint and records command, seed, steps and wall time next to
    it (``rlcourse train NAME --seed S``); returns an exit code (``None`` counts as 0).

``evaluate(episodes, seed=None) -> dict``
    evaluates the shipped checkpoint on ``episodes`` deterministic episodes, episode ``i``
    started with ``reset(seed=seed + i)`` (for a multi-environment evaluation: environment
    ``i``'s starts follow from ``seed`` and ``i`` the same way on every call). ``seed=None``
    (or the parameter's default) means the recipe's own evaluation seed, the one its record
    was measured on. Returns a dict that ``json.dumps`` accepts (plain ``int``/``float``/
    ``str``/``bool``, lists, dicts) with at least ``"name"``, ``"episodes"`` (as asked)
    and ``"seed"`` (the seed actually used), then the figures.

``rlcourse eval NAME --episodes K [--seed S]`` calls :meth:`Recipe.run_evaluation`, which
checks both arguments, calls ``evaluate`` and checks that the result echoes ``episodes`` and
``seed``; it prints the result as one JSON line.

Recipes written before the seed was part of the protocol define ``evaluate(episodes)`` (a
fixed seed, reported as ``"seed"``): they keep working without ``--seed``, and ``--seed``
gives a clear error naming the recipe until it takes a ``seed`` parameter.
"""

from __future__ import annotations

import inspect
import json
import math
from collections.abc import Callable
from dataclasses import dataclass


def _plain(value, where: str):
    """``value`` with numpy scalars and arrays turned into Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v, where) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy scalar or array
        return _plain(value.tolist(), where)
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    raise TypeError(f"{where}: {type(value).__name__} is not a plain number, string or list")


@dataclass(frozen=True)
class Recipe:
    """A training recipe and the evaluation of its shipped checkpoint (see the module doc)."""

    name: str
    train: Callable[..., int | None]
    evaluate: Callable[..., dict]

    @property
    def takes_seed(self) -> bool:
        """Whether ``evaluate`` accepts ``seed`` (recipes written before the protocol do not)."""
        params = inspect.signature(self.evaluate).parameters.values()
        return any(p.name == "seed" or p.kind is p.VAR_KEYWORD for p in params)

    def run_evaluation(self, episodes: int, seed: int | None = None) -> dict:
        """``evaluate(episodes, seed)``, checked: plain figures echoing ``episodes`` and ``seed``.

        Raises ``ValueError`` naming the problem for bad arguments or a result that does
        not follow the protocol.
        """
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if seed is None:
            figures = self.evaluate(episodes=episodes)
        elif self.takes_seed:
            figures = self.evaluate(episodes=episodes, seed=seed)
        else:
            raise ValueError(f"{self.name}'s evaluate() takes no seed yet: it always evaluates on "
                             "its own fixed starts; run it without --seed (the JSON names that seed)")
        if not isinstance(figures, dict):
            raise ValueError(f"{self.name}'s evaluate() returned {type(figures).__name__}, not a dict")
        try:
            figures = _plain(figures, f"{self.name}'s evaluate()")
        except TypeError as exc:
            raise ValueError(str(exc)) from None
        if figures.get("episodes") != episodes:
            raise ValueError(f"{self.name}'s evaluate() reports episodes={figures.get('episodes')!r} "
                             f"for a request of {episodes}")
        if "seed" not in figures:
            raise ValueError(f"{self.name}'s evaluate() must report the seed it used as \"seed\"")
        if seed is not None and figures["seed"] != seed:
            raise ValueError(f"{self.name}'s evaluate() reports seed={figures['seed']!r} "
                             f"for a request of {seed}")
        figures.setdefault("name", self.name)
        json.dumps(figures)  # plain by construction; fails loudly otherwise
        return figures


RECIPES: dict[str, Recipe] = {}


def _register() -> None:
    from course_lib.pretrained import ddpg_walker, ppo_walker

    RECIPES["ppo-walker"] = Recipe("ppo-walker", ppo_walker.train, ppo_walker.evaluate)
    RECIPES["ddpg-walker"] = Recipe("ddpg-walker", ddpg_walker.train, ddpg_walker.evaluate)


_register()

from course_lib.pretrained import ddpg_panda_reach as _ddpg_panda_reach  # noqa: E402,F401  (registers itself)
from course_lib.pretrained import dqn_recipes as _dqn_recipes  # noqa: E402,F401  (lecture 08)
from course_lib.pretrained import linear_q_mountain_car as _linear_q_mountain_car  # noqa: E402,F401  (lecture 08)
from course_lib.pretrained import maddpg_position_control as _maddpg_position_control  # noqa: E402,F401  (registers itself)
from course_lib.pretrained import maddpg_pursuit as _maddpg_pursuit  # noqa: E402,F401  (registers itself)
from course_lib.pretrained import maddpg_pursuit_residual as _maddpg_pursuit_residual  # noqa: E402,F401  (lecture 06)
