"""Student self-checks (and, later, the instructor grader) over shared test definitions.

In a notebook, after writing ``sarsa_update``::

    from course_lib.grading import check
    check("1-2", sarsa_update)

prints which checks passed and, for each one that did not, the input, what was
expected and what came back. An unfilled exercise reports "not attempted"
without raising, so the exercise notebooks still run top to bottom.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from course_lib.grading.core import (
    ERROR,
    FAILED,
    NOT_ATTEMPTED,
    PASSED,
    Case,
    CheckReport,
    Exercise,
    ExerciseCheckFailed,
    run_exercise,
)

# modules that define exercises; each has an EXERCISES tuple
_DEFINITION_MODULES = ("course_lib.grading.ex01_tabular", "course_lib.grading.ex02_gae",
                       "course_lib.grading.ex03_ddpg",
                       "course_lib.grading.ex04_ppo",
                       "course_lib.grading.ex05_marl",
                       "course_lib.grading.ex06_pursuit",
                       "course_lib.grading.ex07_distributed_td")
_REGISTRY: dict[str, Exercise] = {}


def exercises() -> dict[str, Exercise]:
    """All exercises of the course by id (e.g. ``"1-2"``)."""
    if not _REGISTRY:
        for name in _DEFINITION_MODULES:
            for ex in importlib.import_module(name).EXERCISES:
                if ex.id in _REGISTRY:
                    raise RuntimeError(f"exercise id {ex.id} is defined twice")
                _REGISTRY[ex.id] = ex
    return dict(_REGISTRY)


def get_exercise(exercise_id: str) -> Exercise:
    table = exercises()
    if exercise_id not in table:
        raise KeyError(f"unknown exercise {exercise_id!r}; known: {', '.join(sorted(table))}")
    return table[exercise_id]


def check(exercise_id: str, fn: Callable, *, raise_on_fail: bool = True,
          quiet: bool = False) -> CheckReport:
    """Run the public checks of an exercise on the student's function and print a report.

    Returns the :class:`CheckReport`. When a check fails (and ``raise_on_fail``),
    raises :class:`ExerciseCheckFailed` after printing, so a wrong answer cannot
    go unnoticed; an exercise that is not attempted yet never raises.
    """
    report = run_exercise(get_exercise(exercise_id), fn)
    if not quiet:
        print(report.text())
    if raise_on_fail and report.status not in (PASSED, NOT_ATTEMPTED):
        raise ExerciseCheckFailed(f"Exercise {exercise_id}: some checks failed (see above)")
    return report


__all__ = ["ERROR", "FAILED", "NOT_ATTEMPTED", "PASSED", "Case", "CheckReport", "Exercise",
           "ExerciseCheckFailed", "check", "exercises", "get_exercise"]
