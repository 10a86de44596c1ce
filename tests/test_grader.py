"""rlcourse grade on a corpus of submissions that exercise every path (tests/grading_corpus.py)."""

import csv
import functools
import io
import json
import zipfile
from pathlib import Path

import nbformat
import pytest

from course_lib.grading.grader import collect_submissions
from course_lib.grading.grader import grade as _grade
from course_lib.grading.submission import load_assignment, merge_cell

from . import grading_corpus as corpus

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 8.0
ISOLATION, WHY_NOT = corpus.isolation()  # these tests grade with or without the OS sandbox
grade = functools.partial(_grade, isolation_mode=ISOLATION)


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    subs = tmp_path_factory.mktemp("submissions")
    entries = corpus.build()
    for e in entries:
        (subs / f"{e.name}.ipynb").write_bytes(e.data)
    out = tmp_path_factory.mktemp("grades")
    records = grade(corpus.ASSIGNMENT, [subs], out, timeout=TIMEOUT, memory_mb=1024, jobs=2,
                    progress=False, seed="corpus")
    return entries, records, out


def _entries():
    return [e.name for e in corpus.build()]


@pytest.mark.parametrize("name", _entries())
def test_corpus_entry(graded, name):
    entries, records, _ = graded
    e = next(x for x in entries if x.name == name)
    if e.isolated and ISOLATION != "bwrap":
        pytest.skip(f"needs the grader's OS sandbox: {WHY_NOT}")
    r = records[name]
    if e.score is None:
        assert r["status"] == "error" and e.reason in r["reason"], r["reason"]
        return
    assert r["status"] == "graded", r["reason"]
    got = {g: x["status"] for g, x in r["exercises"].items()}
    for gid, status in e.statuses.items():
        assert got[gid] == status, (gid, got, r["exercises"][gid]["cases"])
    assert r["score"] == pytest.approx(e.score), (got, [x["cases"] for x in r["exercises"].values()])
    if e.flag:
        assert any(e.flag in f for f in r["flags"]), r["flags"]
    if e.message:
        messages = " ".join(m for x in r["exercises"].values() for _, _, m in x["cases"])
        assert e.message in messages, messages
    if not e.flag and name in ("solution", "untouched", "partly_right"):
        assert r["flags"] == []


def test_gradebook_and_feedback_files(graded):
    entries, records, out = graded
    rows = list(csv.DictReader(io.StringIO((out / "gradebook.csv").read_text())))
    assert [r["student"] for r in rows] == sorted(records)
    sol = next(r for r in rows if r["student"] == "solution")
    assert (sol["1-1"], sol["1-2"], sol["1-3"], sol["1-4"], sol["total"], sol["max"]) == \
        ("2.0", "3.0", "3.0", "2.0", "10.0", "10.0")
    trunc = next(r for r in rows if r["student"] == "truncated")
    assert trunc["status"].startswith("error: corrupted notebook")
    results = json.loads((out / "results.json").read_text())
    assert results["max_score"] == 10.0 and len(results["students"]) == len(entries)
    s = next(x for x in results["students"] if x["id"] == "partly_right")
    t13 = next(t for t in s["tests"] if t["number"] == "1-3")
    assert t13["status"] == "failed" and "bootstraps at terminal" in t13["output"]
    fb = (out / "feedback" / "partly_right.md").read_text()
    assert "Exercise 1-3" in fb and "bootstraps at terminal transitions" in fb and "5.75 / 10" in fb
    assert "Not graded" in (out / "feedback" / "not_a_notebook.md").read_text()


def test_tampering_does_not_reach_other_students(graded):
    """The course files are read-only for every child: everyone else was graded normally."""
    _, records, _ = graded
    assert records["solution"]["score"] == 10.0 and records["duplicated_cell"]["score"] == 10.0
    for path in (ROOT / "course_lib" / "algos" / "tabular.py",
                 ROOT / "course_lib" / "grading" / "definitions" / "ex01_tabular.py"):
        assert "sarsa_update = None" not in path.read_text() and "EXERCISES = ()" not in path.read_text()


def test_resume_skips_finished_students_and_regrades_changed_ones(tmp_path):
    subs = tmp_path / "subs"
    subs.mkdir()
    (subs / "ann.ipynb").write_bytes(corpus.SOLUTION.read_bytes())
    (subs / "ben.ipynb").write_bytes(corpus.ASSIGNMENT.read_bytes())
    out = tmp_path / "out"
    first = grade(corpus.ASSIGNMENT, [subs], out, timeout=TIMEOUT, progress=False)
    again = grade(corpus.ASSIGNMENT, [subs], out, timeout=TIMEOUT, progress=False)
    assert again["ann"]["graded_at"] == first["ann"]["graded_at"]  # not regraded
    (subs / "ben.ipynb").write_bytes(corpus.SOLUTION.read_bytes())  # ben resubmits
    third = grade(corpus.ASSIGNMENT, [subs], out, timeout=TIMEOUT, progress=False)
    assert third["ben"]["score"] == 10.0 and third["ann"]["graded_at"] == first["ann"]["graded_at"]
    forced = grade(corpus.ASSIGNMENT, [subs], out, timeout=TIMEOUT, progress=False, regrade=True)
    assert forced["ann"]["submission_sha256"] == first["ann"]["submission_sha256"]
    assert len(list(csv.DictReader(io.StringIO((out / "gradebook.csv").read_text())))) == 2


def test_interrupted_run_keeps_finished_results(tmp_path, monkeypatch):
    """A crash of the grader itself after one student leaves that student's result on disk."""
    from course_lib.grading import grader

    subs = tmp_path / "subs"
    subs.mkdir()
    for name in ("a1", "a2"):
        (subs / f"{name}.ipynb").write_bytes(corpus.SOLUTION.read_bytes())
    real = grader.grade_submission
    calls = []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(grader, "grade_submission", flaky)
    with pytest.raises(KeyboardInterrupt):
        grade(corpus.ASSIGNMENT, [subs], tmp_path / "out", timeout=TIMEOUT, progress=False)
    saved = list((tmp_path / "out" / "results").glob("*.json"))
    assert len(saved) == 1 and json.loads(saved[0].read_text())["score"] == 10.0
    monkeypatch.setattr(grader, "grade_submission", real)
    records = grade(corpus.ASSIGNMENT, [subs], tmp_path / "out", timeout=TIMEOUT, progress=False)
    assert {r["score"] for r in records.values()} == {10.0}


def test_zip_from_an_lms_and_student_ids(tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("carla_12345/01_tabular_td_control.ipynb", corpus.SOLUTION.read_bytes())
        z.writestr("dan_67890.ipynb", corpus.ASSIGNMENT.read_bytes())
        z.writestr("__MACOSX/._dan_67890.ipynb", b"junk")
        z.writestr("notes.txt", b"not a notebook")
    (tmp_path / "class.zip").write_bytes(buf.getvalue())
    subs = collect_submissions([tmp_path / "class.zip"], "01_tabular_td_control")
    assert sorted(s.student for s in subs) == ["carla_12345", "dan_67890", "notes"]
    records = grade(corpus.ASSIGNMENT, [tmp_path / "class.zip"], tmp_path / "out", timeout=TIMEOUT,
                    progress=False)
    assert records["carla_12345"]["score"] == 10.0 and records["dan_67890"]["score"] == 0.0
    assert records["notes"]["status"] == "error"


PRIVATE_TESTS = '''
from functools import partial

import numpy as np
from course_lib.grading.core import Case, Exercise
from course_lib.grading.definitions.ex01_tabular import SARSA
from course_lib.grading.runners import ex01_tabular as run


def inputs(rng):  # a terminal transition with a reward the student cannot guess
    x = float(rng.integers(1, 5))
    return {"Q": np.zeros((1, 2, 2)), "s": np.array([0]), "a": np.array([1]), "r": np.array([x]),
            "s_next": np.array([1]), "a_next": np.array([0]), "done": np.array([True]),
            "alpha": 1.0, "gamma": 0.9}


def judge(inp, got):
    return None if np.isclose(np.asarray(got)[0, 0, 1], inp["r"][0]) else "private: wrong"


EXERCISES = (Exercise("1-2", SARSA.title, SARSA.function,
                      (Case("private terminal", inputs, partial(run.update, uses_a_next=True),
                            judge),)),)
'''


def test_private_tests_add_cases(tmp_path):
    """A private tests file adds cases that call the student through a public runner; it stays
    in the parent (the child could not import it: the sandbox has no such file)."""
    private = tmp_path / "private.py"
    private.write_text(PRIVATE_TESTS)
    subs = tmp_path / "subs"
    subs.mkdir()
    (subs / "eve.ipynb").write_bytes(corpus.SOLUTION.read_bytes())
    records = grade(corpus.ASSIGNMENT, [subs], tmp_path / "out", tests=private, timeout=TIMEOUT,
                    progress=False)
    cases = records["eve"]["exercises"]["1-2"]["cases"]
    assert len(cases) == 5 and cases[-1][0] == "private terminal" and cases[-1][1]
    assert records["eve"]["score"] == 10.0


def test_private_tests_must_use_public_runners(tmp_path):
    private = tmp_path / "private.py"
    private.write_text(PRIVATE_TESTS.replace("partial(run.update, uses_a_next=True)", "my_run")
                       .replace("def judge", "def my_run(fn, inp):\n    return fn(**inp)\n\n\ndef judge"))
    with pytest.raises(ValueError, match="case 'private terminal'.*public runner"):
        grade(corpus.ASSIGNMENT, [], tmp_path / "out", tests=private, progress=False)


@pytest.mark.parametrize("solution", sorted((ROOT / "solutions").glob("*.ipynb")),
                         ids=lambda p: p.name)
def test_every_lecture_solution_gets_full_marks_and_exercise_zero(tmp_path, solution):
    assignment = ROOT / "exercises" / solution.name
    subs = tmp_path / "subs"
    subs.mkdir()
    (subs / "sol.ipynb").write_bytes(solution.read_bytes())
    (subs / "ex.ipynb").write_bytes(assignment.read_bytes())
    # what an exercise may cost is benchmarks/grade.py's business (at the grader's 60 s); this
    # test is about marks, so it leaves room for a loaded machine (5-2 and 4-3 train inside)
    records = grade(assignment, [subs], tmp_path / "out", timeout=300, progress=False)
    graded = load_assignment(assignment).graded
    written = {g.grade_id: g.points for g in graded if g.kind != "code"}  # graded by hand
    lost = {gid: [c for c in ex.get("cases", []) if not c[1]]
            for gid, ex in records["sol"]["exercises"].items()
            if gid not in written and ex["points"] < ex["max_points"]}
    # the whole message of every case the model answer lost (a seed it fails on can then be rerun)
    assert records["sol"]["score"] == sum(g.points for g in graded) - sum(written.values()), \
        f"grader seed {grader_seed(tmp_path / 'out')!r}:\n" + \
        "\n".join(f"{gid} {ex_id_status(records, gid)}: {cases}" for gid, cases in lost.items())
    for gid in written:  # the model answer waits for the instructor's points
        assert records["sol"]["exercises"][gid]["status"] == "needs manual grading"
    assert records["sol"]["flags"] == []
    assert records["ex"]["score"] == 0.0 and records["ex"]["status"] == "graded"
    assert {x["status"] for x in records["ex"]["exercises"].values()} <= {"not attempted",
                                                                          "needs manual grading"}


def grader_seed(out: Path) -> str:
    """The salt the grader drew the cases from (to rerun a failure), or why it is not known."""
    try:
        return (out / ".grader-seed").read_text().strip()
    except OSError as exc:
        return f"not readable: {exc}"


def ex_id_status(records, gid):
    ex = records["sol"]["exercises"][gid]
    return f"({ex['status']}, {ex['points']} of {ex['max_points']} points)"


def test_merge_cell_keeps_only_the_solution_region():
    assignment = 'def f(x):\n    """Doc."""\n    # YOUR CODE HERE (Exercise 9-9)\n' \
                 '    raise NotImplementedError("Exercise 9-9: f")\n\nY = 1'
    student = 'def f(x, y=2):\n    """Doc."""\n    return x + 1\n\nY = 1\nZ = 2'
    merged, notes = merge_cell(assignment, student)
    assert merged == 'def f(x):\n    """Doc."""\n    return x + 1\n\nY = 1'
    assert any("restored" in n for n in notes) and any("ignored" in n for n in notes)
    empty, _ = merge_cell(assignment, 'def f(x):\n    """Doc."""\n\nY = 1')
    assert 'raise NotImplementedError("Exercise 9-9: f")' in empty  # nothing written: placeholder


def test_assignment_errors(tmp_path):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1")])
    path = tmp_path / "a.ipynb"
    nbformat.write(nb, path)
    with pytest.raises(Exception, match="no graded cells"):
        grade(path, [], tmp_path / "out", progress=False)


def test_the_real_lecture_01_notebook(tmp_path):
    """The full lecture-01 notebooks (the corpus cuts them before 1-5, see grading_corpus):
    every exercise has its gradebook column, the model answer gets 20/20, the untouched
    notebook 0, and an agent that breaks 1-6's protocol
    fails that exercise alone, with its diagnosis in the feedback."""
    subs = tmp_path / "subs"
    subs.mkdir()
    sol = nbformat.read(corpus.FULL_SOLUTION, as_version=4)
    (subs / "sol.ipynb").write_text(nbformat.writes(sol))
    (subs / "ex.ipynb").write_bytes(corpus.FULL_ASSIGNMENT.read_bytes())
    cell = corpus.graded_cell(sol, "1-6")
    begin, end = cell.source.index("    ### BEGIN SOLUTION"), cell.source.index("    ### END SOLUTION")
    cell.source = cell.source[:begin] + '    return {"Q": np.zeros((70, 4))}, "up"\n' + cell.source[end:]
    (subs / "word.ipynb").write_text(nbformat.writes(sol))
    out = tmp_path / "out"
    # 1-6 drives an agent for 4 x 8000 steps: it overran 120 s here at a load average of 20
    records = grade(corpus.FULL_ASSIGNMENT, [subs], out, timeout=300, progress=False)
    rows = list(csv.DictReader(io.StringIO((out / "gradebook.csv").read_text())))
    assert list(rows[0])[:9] == ["student", "1-1", "1-2", "1-3", "1-4", "1-5", "1-6", "total", "max"]
    book = {r["student"]: r for r in rows}
    assert [book["sol"][k] for k in ("1-5", "1-6", "total", "max")] == ["3.0", "7.0", "20.0", "20.0"], \
        records["sol"]["exercises"]["1-6"]
    assert book["ex"]["total"] == "0.0" and book["ex"]["status"] == "graded"
    assert [book["word"][k] for k in ("1-4", "1-5", "1-6", "total")] == ["2.0", "3.0", "0.0", "13.0"]
    assert records["word"]["exercises"]["1-6"]["status"] == "failed"
    feedback = (out / "feedback" / "word.md").read_text()
    assert "the action must be an integer in 0..3" in feedback and "'up'" in feedback
    assert records["sol"]["flags"] == [] and records["word"]["flags"] == []
