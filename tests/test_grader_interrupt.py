"""Class 7 of issue 15: Ctrl-C stops ``rlcourse grade`` within about two seconds, keeps every
finished student, leaves nothing half-written and no sandbox behind; the same command resumes.
"""

from __future__ import annotations

import csv
import io
import os
import signal
import subprocess
import sys
import time

from course_lib.grading import records
from course_lib.grading.grader import grade

from . import grading_corpus as corpus

ISOLATION, _ = corpus.isolation()


def _start_grading(subs, out) -> subprocess.Popen:
    """`rlcourse grade` of the corpus assignment on ``subs`` with two workers, as a teacher runs it."""
    cmd = [sys.executable, "-m", "course_lib.cli", "grade", str(corpus.ASSIGNMENT), str(subs),
           "--out", str(out), "--jobs", "2", "--timeout", "60", "--no-progress",
           "--isolation", ISOLATION]
    env = {**os.environ, "PYTHONPATH": str(corpus.ROOT)}
    # Ctrl-C as in a terminal, however this suite was started: a shell without job control
    # starts background jobs (`make test &`) with SIGINT ignored, and children inherit that
    def as_in_a_terminal():
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=as_in_a_terminal)


def _press_ctrl_c(proc: subprocess.Popen, wait: float):
    """SIGINT to the grader: its process tree just before, its stderr, and the seconds it took to exit."""
    tree = corpus.descendants(proc.pid)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=wait)
    return tree, err, time.monotonic() - t0


def test_ctrl_c_stops_promptly_keeps_finished_students_and_resumes(tmp_path):
    subs, out = tmp_path / "subs", tmp_path / "out"
    subs.mkdir()
    for sid in ("a1", "a2"):  # graded first (ids in order), quickly
        (subs / f"{sid}.ipynb").write_bytes(corpus.SOLUTION.read_bytes())
    slow = corpus.dump(corpus.solved(ex1_1="while True:\n    pass"))
    for sid in ("z1", "z2", "z3", "z4"):
        (subs / f"{sid}.ipynb").write_bytes(slow)
    proc = _start_grading(subs, out)
    try:
        deadline = time.monotonic() + 300
        while len(list((out / "results").glob("a*.json"))) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        time.sleep(3)  # the slow students are running now
        tree, err, stopped_after = _press_ctrl_c(proc, wait=60)
        assert tree, "no sandbox running"
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"Ctrl-C to exit: {stopped_after:.2f} s")
    assert proc.returncode == 130 and "interrupted" in err, err
    assert stopped_after < 4.0, f"took {stopped_after:.1f} s to stop"
    time.sleep(0.5)
    assert not [p for p in tree if corpus.alive(p)], "a sandbox outlived the grader"
    store = records.Store(out)
    saved = sorted(p.stem for p in (out / "results").glob("*.json"))
    assert saved[:2] == ["a1", "a2"] and not list(out.rglob("*.tmp"))
    for sid in saved:
        rec, why = store.load(sid)
        assert rec is not None and rec["score"] == 10.0, (sid, why)
    book = list(csv.DictReader(io.StringIO((out / "gradebook.csv").read_text())))
    assert sorted(r["student"] for r in book) == saved  # the finished ones, exported at Ctrl-C
    first = {sid: store.load(sid)[0]["graded_at"] for sid in saved}
    again = grade(corpus.ASSIGNMENT, [subs], out, jobs=2, timeout=10.0, progress=False,
                  isolation_mode=ISOLATION)
    assert sorted(again) == ["a1", "a2", "z1", "z2", "z3", "z4"]
    assert all(again[sid]["graded_at"] == first[sid] for sid in saved)  # resumed, not regraded
    assert again["z1"]["exercises"]["1-1"]["status"] == "timed out" and again["z1"]["score"] == 8.0


def test_ctrl_c_exits_even_with_more_students_queued_than_a_pipe_holds(tmp_path):
    """Twenty stuck students (about 220 kB of notebooks queued for the workers, more than a 64 kB
    pipe holds): Ctrl-C must still end the grader at once. Before the fix the queue's feeder
    thread, blocked on the full pipe to the stopped workers, held the exit forever."""
    subs, out = tmp_path / "subs", tmp_path / "out"
    subs.mkdir()
    slow = corpus.dump(corpus.solved(ex1_1="while True:\n    pass"))
    for k in range(20):
        (subs / f"z{k:02d}.ipynb").write_bytes(slow)
    assert 20 * len(slow) > 3 * 65536
    proc = _start_grading(subs, out)
    try:
        deadline = time.monotonic() + 120
        while len(corpus.descendants(proc.pid)) < 4 and time.monotonic() < deadline:  # 2 workers, 2 sandboxes
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        time.sleep(2)
        tree, err, stopped_after = _press_ctrl_c(proc, wait=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "interrupted" in err, err
    assert stopped_after < 6.0, f"took {stopped_after:.1f} s to stop"
    time.sleep(0.5)
    assert not [p for p in tree if corpus.alive(p)], "a sandbox outlived the grader"
