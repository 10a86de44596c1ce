"""The contract every exercise definition keeps, as tests a grading test file can adopt.

    from tests.grading_contract import contract_tests, says
    test_reference_passes, test_placeholder_is_not_attempted, test_plain_data = contract_tests(REFERENCE)

* the reference solution passes, on the public inputs and on inputs drawn with grader salts;
* the notebook's placeholder (``NotImplementedError``) is reported "not attempted";
* inputs and results survive the grader's plain-data transport (``grading.plain``) and the
  judge accepts the reference's transported result.
"""

import numpy as np
import pytest

from course_lib.grading import ExerciseCheckFailed, check, get_exercise, plain
from course_lib.grading.core import NOT_ATTEMPTED, case_seed, run_exercise

SALTS = ("public", "grader-a", "grader-b")


def contract_tests(reference: dict):
    """Three parametrized tests over the exercises of ``reference`` (id -> reference function)."""
    ids = sorted(reference)

    @pytest.mark.parametrize("ex_id", ids)
    @pytest.mark.parametrize("salt", SALTS)
    def test_reference_passes(ex_id, salt):
        report = run_exercise(get_exercise(ex_id), reference[ex_id], salt=salt)
        assert report.passed, report.text()

    @pytest.mark.parametrize("ex_id", ids)
    def test_placeholder_is_not_attempted(ex_id):
        def todo(*args, **kwargs):
            raise NotImplementedError(f"Exercise {ex_id}: ...")

        assert check(ex_id, todo, quiet=True).status == NOT_ATTEMPTED

    @pytest.mark.parametrize("ex_id", ids)
    def test_inputs_and_results_are_plain_data(ex_id):
        for case in get_exercise(ex_id).cases:
            inputs = case.inputs(np.random.default_rng(case_seed(ex_id, case.name)))
            inputs2 = plain.loads(*plain.dumps(inputs))
            got = plain.loads(*plain.dumps(case.run(reference[ex_id], inputs2)))
            assert case.judge(inputs2, got) is None

    return test_reference_passes, test_placeholder_is_not_attempted, test_inputs_and_results_are_plain_data


def says(ex_id: str, fn, fragment: str) -> None:
    """``fn`` fails the check of ``ex_id``, and the feedback contains ``fragment``."""
    with pytest.raises(ExerciseCheckFailed):
        check(ex_id, fn, quiet=True)
    text = run_exercise(get_exercise(ex_id), fn).text()
    assert fragment in text, text
