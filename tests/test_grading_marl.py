"""Exercise 5-2's checks: the references pass, each typical mistake gets its message, and inputs
and results are plain data that can cross the grader's sandbox boundary."""

import numpy as np
import pytest

from course_lib.envs import position_control as pc
from course_lib.grading import check, exercises
from tests.grading_contract import contract_tests, says

REFERENCE = {"5-2a": pc.collision_penalty, "5-2b": pc.full_observation}


def test_exercise_5_2_has_two_parts():
    assert {i for i in exercises() if i.startswith("5-2")} == set(REFERENCE)


(test_reference_passes, test_placeholder_is_not_attempted,
 test_inputs_and_results_are_plain_data) = contract_tests(REFERENCE)


@pytest.mark.parametrize("fn, fragment", [
    (lambda d, r, c: 0 if d < 2 * r else 0, "0 in both branches"),            # the template's slip
    (lambda d, r, c: -c if d < 2 * r else 0.0, "sign is flipped"),
    (lambda d, r, c: c if d < r else 0.0, "closer than r + r = 2r"),
    (lambda d, r, c: c if d < 4 * r else 0.0, "threshold is 4r"),
    (lambda d, r, c: 0.0 if d < 2 * r else c, "inverted"),
    (lambda d, r, c: 1.0 if d < 2 * r else 0.0, "instead of the given penalty"),
    (lambda d, r, c: None, "expected one number"),
    (lambda d, r, c: [c, c], "expected one number"),
])
def test_penalty_mistakes(fn, fragment):
    says("5-2a", fn, fragment)


def test_penalty_with_le_boundary_is_accepted():
    """``<=`` instead of ``<`` differs only at exactly 2r, which the checks avoid on purpose."""
    assert check("5-2a", lambda d, r, c: c if d <= 2 * r else 0.0, quiet=True).passed


@pytest.mark.parametrize("fn, fragment", [
    (lambda P, i: np.asarray(P).reshape(-1), "fixed order [p_0, p_1, ...]"),
    (lambda P, i: np.asarray(P)[i], "only the agent's own position"),
    (lambda P, i: np.concatenate([*[P[j] for j in range(len(P)) if j != i], P[i]]), "own position first"),
    (lambda P, i: np.concatenate([P[i], *[P[j] - P[i] for j in range(len(P)) if j != i]]), "relative"),
    (lambda P, i: np.concatenate([P[i], np.asarray(P).reshape(-1)]), "appears twice"),
    (lambda P, i: np.stack([P[i], *[P[j] for j in range(len(P)) if j != i]]), "flatten"),
    (lambda P, i: "p", "expected an array"),
])
def test_observation_mistakes(fn, fragment):
    says("5-2b", fn, fragment)


def test_a_list_answer_is_fine():
    assert check("5-2b", lambda P, i: [float(x) for x in pc.full_observation(P, i)], quiet=True).passed
