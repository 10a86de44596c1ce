"""Exercise 6's checks: the references pass, typical mistakes get their specific messages, and inputs
and results are plain data that can cross the grader's sandbox boundary."""

import numpy as np
import pytest

from course_lib.envs import pursuit_evasion as pe
from course_lib.grading import exercises
from course_lib.grading.ex06_pursuit import _variant_step
from tests.grading_contract import contract_tests, says


def _obs_reference(P, E, v_p, v_e):
    return pe.pursuer_observations(P, np.zeros(len(P)), E, 0.0, v_p, v_e)


REFERENCE = {"6-1": pe.evader_step, "6-2": _obs_reference}


def test_exercise_6_has_two_parts():
    assert {i for i in exercises() if i.startswith("6-")} == set(REFERENCE)


(test_reference_passes, test_placeholder_is_not_attempted,
 test_inputs_and_results_are_plain_data) = contract_tests(REFERENCE)


def test_the_reference_step_is_the_envs_evader():
    env = pe.PursuitEvasionEnv(substeps=1)
    env.reset(seed=4)
    for _ in range(20):
        expected, omega = pe.evader_step(env.pursuers[:, :2], env.evader, 2.0, 2.0, 1.0, 100.0)
        env.step({a: np.array([0.3]) for a in env.agents})
        if not env.agents:
            break
        np.testing.assert_allclose(env.evader, expected, atol=1e-12)
        assert env.omega_e == pytest.approx(omega)


@pytest.mark.parametrize("mistake, fragment", [
    ("flee", "flees straight away"), ("to_mid", "toward* the pursuer's side"),
    ("pursuer0", "pursuer 0 instead"), ("no_wrap", "long way round"), ("no_limit", "does not limit"),
    ("euler", "Euler step"), ("no_walls", "leave the arena"),
])
def test_evader_step_mistakes_are_named(mistake, fragment):
    def student(P, E, v_e, omega_max, dt, size):
        return _variant_step(P, E, v_e, omega_max, dt, size, mistake)

    says("6-1", student, fragment)


def test_evader_step_bad_return_types():
    says("6-1", lambda *a: np.zeros(3), "must return a pair")
    says("6-1", lambda P, E, *a: (E[:2], 0.0), "expected (3,)")


def test_observation_mistakes_are_named():
    def with_self(P, E, v_p, v_e):
        ref = _obs_reference(P, E, v_p, v_e)
        D = np.linalg.norm(P[:, None, :2] - P[None, :, :2], axis=2)
        return np.hstack([ref[:, :8], D])

    def swapped(P, E, v_p, v_e):
        ref = _obs_reference(P, E, v_p, v_e)
        ref[:, [2, 3, 6, 7]] = ref[:, [3, 2, 7, 6]]
        return ref

    def slow_evader(P, E, v_p, v_e):
        return _obs_reference(P, E, v_p, v_p)

    def only_first(P, E, v_p, v_e):
        return _obs_reference(P, E, v_p, v_e)[0]

    def off_by_a_bit(P, E, v_p, v_e):
        ref = _obs_reference(P, E, v_p, v_e)
        ref[1, 9] += 0.5
        return ref

    says("6-2", with_self, "distance 0 of each pursuer to itself")
    says("6-2", swapped, "swaps cos and sin")
    says("6-2", slow_evader, "the pursuers' speed v_p")
    says("6-2", only_first, "expected all N")
    says("6-2", off_by_a_bit, "pursuer 1, entry 9 (d^(i,j) entry 1)")
