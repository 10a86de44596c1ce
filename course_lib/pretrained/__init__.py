"""Checkpoints trained by this project's own ``rlcourse train NAME`` recipes.

Each recipe registers here with a ``train(seed)`` function (writes the checkpoint
and records command, seed, steps and wall time next to it) and an
``evaluate(episodes)`` function returning a dict of figures, which
``rlcourse eval NAME`` prints as one JSON line. Lectures 03 and 04 add theirs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Recipe:
    name: str
    train: Callable[..., int | None]
    evaluate: Callable[..., dict]


RECIPES: dict[str, Recipe] = {}


def _register() -> None:
    from course_lib.pretrained import ddpg_walker, ppo_walker

    RECIPES["ppo-walker"] = Recipe("ppo-walker", ppo_walker.train, ppo_walker.evaluate)
    RECIPES["ddpg-walker"] = Recipe("ddpg-walker", ddpg_walker.train, ddpg_walker.evaluate)


_register()

from course_lib.pretrained import ddpg_panda_reach as _ddpg_panda_reach  # noqa: E402,F401  (registers itself)
from course_lib.pretrained import maddpg_position_control as _maddpg_position_control  # noqa: E402,F401  (registers itself)
from course_lib.pretrained import maddpg_pursuit as _maddpg_pursuit  # noqa: E402,F401  (registers itself)
