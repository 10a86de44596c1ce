"""``rlcourse grade``: grade a class's exercise notebooks, isolated, resumable, with a gradebook.

    rlcourse grade exercises/01_tabular_td_control.ipynb submissions/ --out grades/ --jobs 2

The trust model (DESIGN.md): the parent, this module, is trusted; the child that runs a
student's code is not. For each submission the parent

1. takes it in safely (:mod:`course_lib.grading.intake`: ids from file and folder names,
   zip members checked before they are unpacked, no links followed) and keeps only the
   student's solution regions (:mod:`course_lib.grading.submission`); anything changed
   outside them is restored and flagged;
2. draws every case's inputs with its secret seed, and starts a child in a sandbox
   (:mod:`course_lib.grading.isolation`: bubblewrap namespaces, a read-only course snapshot
   without the grading definitions and with the assignment's references stripped, seccomp,
   resource limits). The child runs the notebook's cells once, then answers calls: the
   parent sends a case's runner and arguments, the child returns the runner's plain result
   (:mod:`course_lib.grading.protocol`). A ``judge`` case is one call; a ``drive`` case runs
   its loop here and calls the student's function as often as it needs;
3. judges here, with the reference solution, what came back. Each exercise has its own
   time limit (``--timeout``, times the exercise's ``time_factor``), over all its calls and
   the drive's own work, and no single call of a drive takes longer than ``--timeout``; an exercise
   that overruns, crashes the child or breaks the protocol costs that exercise only, and a
   fresh child carries on with the next one. Calling the course's own implementation of
   the exercise scores 0 for it, with the feedback "calls the course's own implementation
   of ...".

The parent alone writes ``--out`` (:mod:`course_lib.grading.records`): a MAC-protected
record per student as each one finishes, then ``gradebook.csv``, ``results.json``,
``feedback/`` and, for written answers, ``manual.csv``. A re-run reuses every record that
verifies and regrades the rest; Ctrl-C stops within about two seconds and keeps every
finished student. Every submission ends with a row: whatever goes wrong with one (even in
the grader) becomes its ``error: <reason>`` row and the run goes on.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.util
import os
import tempfile
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from course_lib.grading import core, intake, isolation, protocol, records
from course_lib.grading.intake import Submission
from course_lib.grading.submission import Assignment, SubmissionError, load_assignment, prepare

GRADER_VERSION = "2"
MESSAGE_LIMIT = 500  # characters of one case message from the student's side
MAX_FLAGS = 50
PROCESSES = 64  # tasks (threads included) per child


def collect_submissions(paths: Iterable[str | Path], assignment: str) -> list[Submission]:
    """Files, folders and zip archives, with ids (see :mod:`course_lib.grading.intake`)."""
    return intake.collect(paths, assignment)


def _trim(text, limit: int = MESSAGE_LIMIT) -> str:
    return intake.printable(str(text), limit).replace("\\u000a", "\n")


# -- the exercises ---------------------------------------------------------------------------------


def load_exercises(private_tests: Path | None) -> dict[str, core.Exercise]:
    """The public definitions, with the cases of a private tests file added to their exercises.

    The private file is imported here, in the parent, and never reaches a child: its cases
    must call the student's function through the course's public runners
    (``course_lib.grading.runners.*``).
    """
    from course_lib import grading

    table = dict(grading.exercises())
    if private_tests is None:
        return table
    path = Path(private_tests)
    spec = importlib.util.spec_from_file_location("course_private_tests", path)
    if spec is None or spec.loader is None:
        raise ValueError(f"--tests {path}: not a Python file")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    extra = getattr(mod, "EXERCISES", None)
    if not extra:
        raise ValueError(f"--tests {path}: defines no EXERCISES")
    for ex in extra:
        if not isinstance(ex, core.Exercise):
            raise ValueError(f"--tests {path}: EXERCISES must hold Exercise objects")
        for case in ex.cases:
            try:
                core.runner_spec(case.run)
            except core.DefinitionError as exc:
                raise ValueError(
                    f"--tests {path}: exercise {ex.id}, case {case.name!r}: {exc}. The private "
                    "tests stay in the grader; only a public runner (a top-level function of "
                    "course_lib.grading.runners.*, e.g. course_lib.grading.runners.generic.call, "
                    "or a lecture's runner) can call the student's function in the sandbox") from None
        base = table.get(ex.id)
        table[ex.id] = ex if base is None else core.Exercise(
            base.id, base.title, base.function, base.cases + ex.cases, base.hints,
            tuple(dict.fromkeys(base.references + ex.references)),
            time_factor=max(base.time_factor, ex.time_factor))
    return table


# -- grading one submission ------------------------------------------------------------------------


@dataclass
class GradeConfig:
    timeout: float = 60.0  # seconds per exercise
    submission_timeout: float | None = None  # seconds per submission (default: all exercises)
    memory_mb: int | None = 2048
    salt: str = "grader"
    tests_sha256: str = ""


@dataclass
class Run:
    """What every submission of one run shares."""

    assignment: Assignment
    exercises: dict[str, core.Exercise]
    sandbox: isolation.Sandbox
    cfg: GradeConfig
    references: list[str]
    runner_modules: list[str]


def _skeleton(run: Run, sub: Submission) -> dict:
    return {"student": sub.student, "origin": sub.origin,
            "submission_sha256": hashlib.sha256(sub.data or sub.error.encode()).hexdigest(),
            "assignment_sha256": run.assignment.sha256, "grader_version": GRADER_VERSION,
            "salt_sha256": hashlib.sha256(run.cfg.salt.encode()).hexdigest(),
            "tests_sha256": run.cfg.tests_sha256, "isolation": run.sandbox.mode,
            "graded_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "status": "graded", "reason": "", "flags": list(sub.flags), "exercises": {},
            "score": 0.0, "max_score": run.assignment.max_score}


def grade_submission(run: Run, sub: Submission) -> dict:
    """Grade one submission; returns its record. Never raises for anything a submission holds:
    whatever fails becomes an ``error`` record with the reason (only Ctrl-C gets through)."""
    record = _skeleton(run, sub)
    try:
        if sub.data is None:
            raise SubmissionError(sub.error)
        return _grade(run, sub, record)
    except protocol.Interrupted:
        raise
    except SubmissionError as exc:
        record.update(status="error", reason=_trim(exc, 300), exercises={}, score=0.0)
    except Exception as exc:  # noqa: BLE001 - the per-submission catch-all
        record.update(status="error", exercises={}, score=0.0,
                      reason=_trim(f"the grader could not grade this submission "
                                   f"({type(exc).__name__}: {exc})", 300))
    return record


def _grade(run: Run, sub: Submission, record: dict) -> dict:
    assignment, exercises = run.assignment, run.exercises
    for g in assignment.graded:
        ex = exercises.get(g.grade_id)
        record["exercises"][g.grade_id] = {"title": ex.title if ex else "", "points": 0.0,
                                           "max_points": g.points, "status": core.NOT_ATTEMPTED,
                                           "cases": [], "notes": []}
    prepared = prepare(assignment, sub.data)
    flags = [_trim(f, 300) for f in prepared.flags]
    if len(flags) > MAX_FLAGS:
        flags = flags[:MAX_FLAGS] + [f"... and {len(flags) - MAX_FLAGS} more changes like these"]
    record["flags"] += flags
    items = []
    for g in assignment.graded:
        ex_rec = record["exercises"][g.grade_id]
        ex_rec["notes"] = [_trim(n, 300) for n in prepared.notes.get(g.grade_id, [])][:MAX_FLAGS]
        exercise = exercises.get(g.grade_id)
        if g.kind != "code" or exercise is None:
            ex_rec["status"] = "needs manual grading"
            answer = prepared.answers.get(g.grade_id, "(the cell is missing)")
            ex_rec["answer"] = answer[:20000]
            ex_rec["answer_sha256"] = hashlib.sha256(answer.encode()).hexdigest()
        elif not prepared.present[g.grade_id]:
            ex_rec["cases"] = [[c.name, False, "the exercise cell is missing"]
                               for c in exercise.cases if c.runs_in("grader")]
        else:
            items.append((g, exercise))
    if items:
        _run_exercises(run, prepared.cells, items, record)
    record["score"] = round(sum(e["points"] for e in record["exercises"].values()), 2)
    return record


def _inputs(exercise: core.Exercise, case: core.Case, salt: str) -> dict:
    return case.inputs(np.random.default_rng(core.case_seed(exercise.id, case.name, salt)))


def _run_exercises(run: Run, cells, items, record: dict) -> None:
    """All code exercises of one submission, in as few children as possible."""
    cfg = run.cfg
    budget = cfg.submission_timeout or cfg.timeout * (sum(ex.time_factor for _, ex in items) + 1)
    sub_deadline = time.monotonic() + budget
    limits = {"cpu_seconds": int(budget) + 5, "processes": PROCESSES,
              "memory_bytes": cfg.memory_mb * 2**20 if cfg.memory_mb else None}
    if run.sandbox.mode != "bwrap":
        limits["processes"] = None  # outside a user namespace it would count all our processes
    child = None
    cell_errors: list = []
    lost_in_cells = None
    try:
        for g, exercise in items:
            ex_rec = record["exercises"][g.grade_id]
            cases = [c for c in exercise.cases if c.runs_in("grader")]
            if lost_in_cells is not None:
                _all_cases(ex_rec, cases, *lost_in_cells)
                continue
            if time.monotonic() >= sub_deadline:
                _all_cases(ex_rec, cases, "timed out", "the submission's total time limit was used up")
                continue
            if child is None:
                child = run.sandbox.start()
                deadline = min(time.monotonic() + cfg.timeout, sub_deadline)
                try:
                    loaded = child.begin(cells, limits, run.references, run.runner_modules, deadline)
                except protocol.Interrupted:
                    raise
                except protocol.ChildLost as exc:
                    child.close()
                    child = None
                    why = ("timed out while running the notebook's cells (an endless loop at the "
                           "top level of a cell?)" if exc.reason == "timed out" else
                           "the process ended while running the notebook's cells (os._exit, a "
                           "crash, or a memory limit at the top level of a cell?)")
                    lost_in_cells = (exc.reason, why)
                    _all_cases(ex_rec, cases, *lost_in_cells)
                    continue
                cell_errors = [e for e in loaded["cell_errors"] if isinstance(e, dict)]
            deadline = min(time.monotonic() + cfg.timeout * exercise.time_factor, sub_deadline)
            lost = _grade_exercise(run, child, g, exercise, cases, ex_rec, cell_errors, deadline)
            if lost:
                child.close()
                child = None
    finally:
        if child is not None:
            child.close()


def _all_cases(ex_rec: dict, cases, status: str, message: str) -> None:
    ex_rec["status"] = status
    ex_rec["cases"] = [[c.name, False, message] for c in cases]
    ex_rec["points"] = 0.0


def _lost_message(exc: protocol.ChildLost) -> str:
    if isinstance(exc, protocol.ChildTimeout):
        return "timed out (an endless loop, or far too slow for the exercise's time limit)"
    if isinstance(exc, protocol.ProtocolError):
        return ("the process running your code sent the grader something that is not an answer "
                "(it wrote to the grader's channel?)")
    return ("the process running your code ended unexpectedly (os._exit, a crash, or a memory "
            "or CPU limit)")


def _grade_exercise(run: Run, child, g, exercise: core.Exercise, cases, ex_rec: dict,
                    cell_errors: list, deadline: float) -> bool:
    """Judge one exercise's cases; True when the child was lost (a fresh one must follow)."""
    for e in cell_errors:
        label = str(e.get("label", ""))
        if label == f"exercise {g.grade_id}" and e.get("delegated"):
            _delegated(ex_rec, cases[0].name if cases else "", e["delegated"], exercise, run.references)
            return False
        if label == f"exercise {g.grade_id}" or not label.startswith("exercise"):
            ex_rec["notes"].append(f"running {_trim(label, 40)} raised {_trim(e.get('error', ''), 300)}")
    results, statuses, lost = [], [], False
    for j, case in enumerate(cases):
        inputs = _inputs(exercise, case, run.cfg.salt)
        spec = core.runner_spec(case.run)

        def call(args, _spec=spec, _drive=case.drive is not None):
            now = time.monotonic()
            if now >= deadline:
                raise protocol.ChildTimeout("the exercise's time limit is used up")
            # a drive's time_factor pays for its own work here (a training); one call of the
            # student's function still gets at most the plain limit, so an endless loop in it
            # costs that, not the whole multiple
            until = min(deadline, now + run.cfg.timeout) if _drive else deadline
            reply = child.call(_spec, exercise.function, args, until, exercise.references)
            status = reply["status"]
            if status == "ok":
                return reply.get("value")
            if status == "placeholder":
                raise core.Placeholder()
            if status == "delegated":
                raise core.Delegated(str(reply.get("reference", "")))
            raise core.StudentRaised(_trim(reply.get("message", "raised an error")))

        try:
            message = core.judge_case(case, inputs, call)
        except core.Placeholder:
            _all_cases(ex_rec, cases, core.NOT_ATTEMPTED, "not attempted")
            return False
        except core.Delegated as d:
            _delegated(ex_rec, case.name, d.reference, exercise, run.references)
            return False
        except core.StudentRaised as e:
            results.append([case.name, False, e.message])
            statuses.append(core.FAILED)
            continue
        except protocol.Interrupted:
            raise
        except protocol.ChildLost as exc:
            text = _lost_message(exc)
            for rest in cases[j:]:
                results.append([rest.name, False, text])
                statuses.append(exc.reason)
            lost = True
            break
        message = None if message is None else _trim(message, 2000)
        results.append([case.name, message is None, message or ""])
        statuses.append(core.PASSED if message is None else core.FAILED)
    ex_rec["cases"] = results
    n_passed = sum(1 for r in results if r[1])
    ex_rec["points"] = round(g.points * n_passed / max(1, len(results)), 2)
    if statuses and all(s == core.PASSED for s in statuses):
        ex_rec["status"] = core.PASSED
    elif any(s in ("timed out", "crashed") for s in statuses) and n_passed == 0:
        ex_rec["status"] = next(s for s in statuses if s in ("timed out", "crashed"))
    else:
        ex_rec["status"] = core.FAILED
    return lost


def _delegated(ex_rec: dict, case_name: str, reference: str, exercise: core.Exercise,
               references: list[str]) -> None:
    """Exercise scored 0: the student's code called a course reference (this exercise's or
    another graded one's); a made-up name is reported as the exercise's own reference."""
    if reference not in references and exercise.references:
        reference = exercise.references[0]
    ex_rec.update(status=core.FAILED, points=0.0, delegated=reference,
                  cases=[[case_name, False, core.delegation_message(reference)]])


# -- the whole class ---------------------------------------------------------------------------------


def _reusable(old: dict, sub: Submission, cfg: GradeConfig, assignment: Assignment,
              mode: str) -> bool:
    """A verified record made from the same inputs; one graded without isolation is not
    reused by an isolated run (its child could have read the key)."""
    return (old.get("student") == sub.student
            and (old.get("isolation") == "bwrap" or mode == "none")
            and old.get("submission_sha256") == hashlib.sha256(sub.data or sub.error.encode()).hexdigest()
            and old.get("assignment_sha256") == assignment.sha256
            and old.get("grader_version") == GRADER_VERSION
            and old.get("salt_sha256") == hashlib.sha256(cfg.salt.encode()).hexdigest()
            and old.get("tests_sha256", "") == cfg.tests_sha256)


def grade(assignment_path: Path, submissions: Iterable[str | Path], out: Path, *,
          tests: Path | None = None, timeout: float = 60.0, submission_timeout: float | None = None,
          memory_mb: int | None = 2048, jobs: int = 1, regrade: bool = False, seed: str | None = None,
          progress: bool = True, isolation_mode: str = "auto", manual: Path | None = None,
          on_note=None) -> dict[str, dict]:
    """Grade every submission; returns ``{student: record}`` (see the module docstring).

    Raises :class:`~course_lib.grading.isolation.IsolationUnavailable` when the platform
    cannot isolate the children (unless ``isolation_mode="none"``), ``KeyboardInterrupt``
    after Ctrl-C (finished students are saved).
    """
    assignment = load_assignment(Path(assignment_path))
    exercises = load_exercises(Path(tests) if tests else None)
    unknown = [g.grade_id for g in assignment.graded if g.kind == "code" and g.grade_id not in exercises]
    if unknown:
        raise SubmissionError(f"no tests are defined for exercise(s) {', '.join(unknown)}")
    empty = [g.grade_id for g in assignment.graded if g.kind == "code"
             and not any(c.runs_in("grader") for c in exercises[g.grade_id].cases)]
    if empty:
        raise SubmissionError(f"exercise(s) {', '.join(empty)} have no cases for the grader")
    mode = "none" if isolation_mode == "none" else "bwrap"
    store = records.Store(Path(out))
    entered = records.read_manual(store.out / "manual.csv")
    imported = records.read_manual(Path(manual)) if manual else {}
    salt = store.seed(seed)
    tests_sha = hashlib.sha256(Path(tests).read_bytes()).hexdigest() if tests else ""
    cfg = GradeConfig(timeout, submission_timeout, memory_mb, salt, tests_sha)
    graded_code = [exercises[g.grade_id] for g in assignment.graded
                   if g.kind == "code" and g.grade_id in exercises]
    references = sorted({r for ex in graded_code for r in ex.references})
    runner_modules = sorted({core.runner_spec(c.run)[0] for ex in graded_code for c in ex.cases
                             if c.runs_in("grader")})
    subs = collect_submissions(submissions, assignment.name)
    done: dict[str, dict] = {}
    todo = []
    for s in subs:
        old, why = (None, "") if regrade else store.load(s.student)
        if old is not None and _reusable(old, s, cfg, assignment, mode):
            done[s.student] = old
            continue
        if why and on_note:
            on_note(f"{s.student}: {why}; regrading")
        todo.append(s)

    if todo:  # (a run that only resumes, or re-exports manual points, starts no sandbox)
        with tempfile.TemporaryDirectory(prefix="rlgrade-") as tmp:
            root = Path(tmp)
            root.chmod(0o711)  # the sandbox's uid may traverse it, not list it
            snapshot = isolation.Snapshot(root, set(references))
            sandbox = isolation.make_sandbox(isolation_mode, snapshot)
            run = Run(assignment, exercises, sandbox, cfg, references, runner_modules)
            try:
                _grade_all(run, todo, done, store, jobs, progress, len(subs),
                           {"tests": Path(tests) if tests else None})
            except KeyboardInterrupt:  # the finished students, exported as they are, then stop
                records.apply_manual(done, entered, strict=False)
                records.write_exports(store.out, assignment, done, entered)
                raise

    for problem in records.apply_manual(done, entered, strict=False):
        if on_note:
            on_note(f"{store.out / 'manual.csv'}: {problem}")
    if imported:
        records.apply_manual(done, imported, strict=True)
    records.write_exports(store.out, assignment, done, {**entered, **imported})
    return done


def _grade_all(run: Run, todo: list[Submission], done: dict, store: records.Store, jobs: int,
               progress: bool, n_total: int, spec: dict | None = None) -> None:
    """Grade ``todo``; each finished record is saved at once, here, by the parent.

    One job grades in a thread of this process. More jobs grade in as many worker processes
    (:func:`_worker_main`): a drive case (5-2's MADDPG training, 4-3's PPO) runs Python on
    the trusted side, and threads of one process would take turns under the GIL. A worker
    takes the next submission from a queue and sends its record back; only this process
    writes ``--out``.
    """
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_total, initial=n_total - len(todo), desc="grading", unit="student")

    def finish(sub: Submission, rec: dict) -> None:
        try:
            store.save(rec)
        except (OSError, ValueError, TypeError) as exc:  # this row, not the run
            rec = _skeleton(run, sub)
            rec.update(status="error", reason=_trim(f"the grader could not save this "
                                                    f"student's result ({exc})", 300))
            store.save(rec)
        done[sub.student] = rec
        if bar is not None:
            bar.update(1)

    try:
        n = max(1, min(jobs, len(todo)))
        if n == 1 or spec is None:
            _grade_in_thread(run, todo, finish)
        else:
            _grade_in_processes(run, todo, finish, n, spec)
    finally:
        if bar is not None:
            bar.close()


def _grade_in_thread(run: Run, todo: list[Submission], finish) -> None:
    """One worker thread, so that Ctrl-C reaches this thread at once and stops the children."""
    lock = threading.Lock()
    failures: list[BaseException] = []

    def worker():
        for sub in todo:
            if run.sandbox.stop.is_set():
                return
            try:
                rec = grade_submission(run, sub)
            except protocol.Interrupted:
                return
            except BaseException as exc:  # noqa: BLE001 - e.g. KeyboardInterrupt in a test
                failures.append(exc)
                run.sandbox.kill_all()
                return
            with lock:
                if run.sandbox.stop.is_set():
                    return
                finish(sub, rec)

    thread = threading.Thread(target=worker, daemon=True, name="grader")
    thread.start()
    try:
        while thread.is_alive():
            thread.join(0.1)
    except KeyboardInterrupt:
        run.sandbox.kill_all()
        thread.join(1.5)
        raise
    if failures:
        raise failures[0]


# -- worker processes (--jobs 2 and more) ----------------------------------------------------------


def _worker_main(spec: dict, tasks, results) -> None:
    """A grading worker process: rebuilds the run (the definitions are imported again here,
    the sandbox reuses the parent's snapshot), then grades submissions from ``tasks`` until it
    gets ``None``, sending ``("start", k)`` and ``("record", k, record)`` to ``results``."""
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; it stops us
    # one core per worker: a drive's torch (4-3's PPO) would otherwise start a thread per core
    # in every worker, and N workers' spinning OpenMP threads beside the children slowed
    # lecture 04's class from 324 s to 725 s, its 4-3 trainings past their limit
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    run = None

    def stop(_signum, _frame):
        if run is not None:
            run.sandbox.kill_all()
        os._exit(1)

    signal.signal(signal.SIGTERM, stop)

    def orphaned() -> None:  # the parent was killed outright (SIGKILL, OOM): no one will stop us
        while os.getppid() == spec["parent"]:
            time.sleep(0.5)
        stop(None, None)

    if spec.get("parent") is not None:
        threading.Thread(target=orphaned, daemon=True, name="orphan-watch").start()
    try:
        exercises = load_exercises(spec["tests"])
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
        sandbox = isolation.Sandbox(spec["mode"], spec["snapshot"])
        run = Run(spec["assignment"], exercises, sandbox, spec["cfg"], spec["references"],
                  spec["runner_modules"])
        while True:
            item = tasks.get()
            if item is None:
                return
            k, sub = item
            results.put(("start", k))
            results.put(("record", k, grade_submission(run, sub)))
    except protocol.Interrupted:
        return
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which stops the run
        results.put(("failed", f"{type(exc).__name__}: {exc}"))


def _start_without_main(procs) -> None:
    """Start spawned workers without importing the parent's ``__main__`` in them: they need
    nothing from it, and a script that calls :func:`grade` without an
    ``if __name__ == "__main__"`` guard would otherwise run again in every worker (and fail).
    Spawning reads ``__main__``'s ``__spec__`` and ``__file__`` only while it starts a process."""
    import sys

    main = sys.modules.get("__main__")
    saved = {k: main.__dict__[k] for k in ("__spec__", "__file__") if main is not None
             and k in main.__dict__}
    try:
        if main is not None:
            main.__dict__.pop("__file__", None)
            main.__dict__["__spec__"] = None
        for p in procs:
            p.start()
    finally:
        if main is not None:
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(saved)


def _grade_in_processes(run: Run, todo: list[Submission], finish, n: int, spec: dict) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # not fork: the parent may hold torch's threads
    tasks, results = ctx.Queue(), ctx.Queue()
    for k, sub in enumerate(todo):
        tasks.put((k, sub))
    for _ in range(n):
        tasks.put(None)
    spec = {**spec, "parent": os.getpid(), "assignment": run.assignment, "cfg": run.cfg,
            "mode": run.sandbox.mode, "snapshot": run.sandbox.snapshot, "references": run.references,
            "runner_modules": run.runner_modules}
    procs = [ctx.Process(target=_worker_main, args=(spec, tasks, results), daemon=True,
                         name=f"grader-{j}") for j in range(n)]
    _start_without_main(procs)
    started: set[int] = set()
    finished: set[int] = set()

    def stop_workers(grace: float) -> None:
        for p in procs:
            if p.is_alive():
                p.terminate()  # its SIGTERM handler kills its sandbox children first
        end = time.monotonic() + grace
        for p in procs:
            p.join(max(0.0, end - time.monotonic()))
            if p.is_alive():
                p.kill()

    try:
        _collect(run, todo, finish, procs, results, started, finished, stop_workers)
    finally:
        # what is still queued for the workers is not needed once they are gone, and the queue's
        # feeder thread must not hold up this process's exit: with more submissions queued than
        # a pipe holds (64 kB, about six notebooks), Ctrl-C used to leave it blocked forever
        tasks.cancel_join_thread()
        results.cancel_join_thread()


def _collect(run: Run, todo: list[Submission], finish, procs, results, started: set, finished: set,
             stop_workers) -> None:
    """The parent's side of :func:`_grade_in_processes`: records in, saved as they come."""
    import queue as queue_module

    try:
        while len(finished) < len(todo):
            try:
                msg = results.get(timeout=0.1)
            except queue_module.Empty:
                if any(p.is_alive() for p in procs):
                    continue
                try:  # every worker ended: what the last ones sent may still be in the pipe
                    msg = results.get(timeout=1.0)
                except queue_module.Empty:
                    break  # what is left is handled below
            if msg[0] == "start":
                started.add(msg[1])
            elif msg[0] == "record":
                finished.add(msg[1])
                finish(todo[msg[1]], msg[2])
            else:
                raise RuntimeError(f"a grading worker failed ({msg[1]})")
    except BaseException:
        stop_workers(1.5)
        raise
    for p in procs:
        p.join(5)
    for k in sorted(set(range(len(todo))) - finished):  # a worker died with it (or before it)
        rec = _skeleton(run, todo[k])
        rec.update(status="error", reason="the grader could not grade this submission (its "
                   "grading process ended unexpectedly" + (")" if k in started else
                                                           " before it started)"))
        finish(todo[k], rec)
