"""The parent-child protocol: its framing against a hostile writer, and drive cases end to end.

The drive test grades a small made-up assignment (a "corridor" policy called once per
step by a drive that keeps the environment on the trusted side) with private tests, so
it proves the protocol on its own, whatever the lectures hold.
"""

from __future__ import annotations

import csv
import io
import json
import os
import struct
import threading
import time
from pathlib import Path

import nbformat
import numpy as np
import pytest

from course_lib.grading import plain, protocol, records
from course_lib.grading.grader import grade as _grade

from . import grading_corpus as corpus

ISOLATION, WHY_NOT = corpus.isolation()


def grade(*args, **kwargs):
    return _grade(*args, isolation_mode=ISOLATION, progress=False, **kwargs)


# -- framing -------------------------------------------------------------------------------------


def _channel(data: bytes | None, close: bool = True, stop=None):
    """A channel whose child side writes ``data`` (from a thread: a pipe holds 64 KB)."""
    r, w = os.pipe()

    def child():
        if data:
            try:
                os.write(w, data)
            except OSError:  # the parent stopped reading: fine
                pass
        if close:
            os.close(w)

    threading.Thread(target=child, daemon=True).start()
    return protocol.Channel(r, os.open(os.devnull, os.O_WRONLY), stop)


def test_a_message_round_trips():
    ch = _channel(protocol.encode_message({"op": "reply", "value": np.arange(3.0), "t": (1, None)}))
    msg = ch.recv(time.monotonic() + 5)
    assert msg["t"] == (1, None) and msg["value"].tolist() == [0.0, 1.0, 2.0]


@pytest.mark.parametrize("data, error", [
    (b"garbage that is long enough", protocol.ProtocolError),
    (struct.pack("<4sIQ", b"RLG1", 2**31, 2**40), protocol.ProtocolError),  # over the limit
    (struct.pack("<4sIQ", b"RLG1", 2, 0) + b"[]", protocol.ProtocolError),  # not a dict message
    (struct.pack("<4sIQ", b"RLG1", 100, 0) + b"{}", protocol.ChildGone),  # cut short, then EOF
    (b"", protocol.ChildGone),
])
def test_anything_the_child_sends_ends_cleanly(data, error):
    with pytest.raises(error):
        _channel(data).recv(time.monotonic() + 5)


def test_a_nested_json_bomb_or_a_lying_array_is_refused():
    deep = ("[" * 100_000 + "]" * 100_000).encode()
    bomb = struct.pack("<4sIQ", b"RLG1", len(deep), 0) + deep
    with pytest.raises(protocol.ProtocolError):
        _channel(bomb).recv(time.monotonic() + 5)
    text = json.dumps({"v": {"__array__": [0, "<f8", [10**9]]}, "arrays": [[0, "<f8", [10**9]]]})
    lie = struct.pack("<4sIQ", b"RLG1", len(text), 8) + text.encode() + b"\0" * 8
    with pytest.raises(protocol.ProtocolError, match="array"):
        _channel(lie).recv(time.monotonic() + 5)
    with pytest.raises(plain.PlainDataError):
        plain.loads(json.dumps({"v": {"__array__": [0, "|O", [1]]}, "arrays": [[0, "|O", [1]]]}), b"x" * 8)


def test_a_stalled_child_times_out_and_ctrl_c_interrupts_at_once():
    ch = _channel(b"RLG1\x10", close=False)
    t0 = time.monotonic()
    with pytest.raises(protocol.ChildTimeout):
        ch.recv(time.monotonic() + 0.5)
    assert time.monotonic() - t0 < 2
    stop = threading.Event()
    ch = _channel(b"", close=False, stop=stop)
    threading.Timer(0.2, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(protocol.Interrupted):
        ch.recv(time.monotonic() + 60)
    assert time.monotonic() - t0 < 1


def test_a_child_that_does_not_read_cannot_block_the_parent():
    r, w = os.pipe()
    ch = protocol.Channel(os.open(os.devnull, os.O_RDONLY), w)
    t0 = time.monotonic()
    with pytest.raises(protocol.ChildTimeout):  # 8 MB into a pipe nobody reads
        ch.send({"big": np.zeros(2**20)}, time.monotonic() + 0.5)
    assert time.monotonic() - t0 < 2
    os.close(r)


# -- drive cases, end to end -------------------------------------------------------------------------


PRIVATE = '''
import numpy as np

from course_lib.grading.core import Case, Exercise
from course_lib.grading.runners import generic


def _x(rng):
    return {"args": [float(rng.integers(1, 100))]}


def _double(inp, got):
    x = inp["args"][0]
    return None if isinstance(got, (int, float)) and got == 2 * x else f"double({x:g}) returned {got!r}"


def _corridor(far):
    def make(rng):
        return {"length": 30 if far else 10, "start": int(rng.integers(0, 3)), "max_steps": 60}
    return make


def _drive(inp, call):
    """The environment lives here; the student's policy is called once per step."""
    x, goal = inp["start"], inp["length"] - 1
    for step in range(inp["max_steps"]):
        move = call({"args": [x, goal]})
        if move not in (-1, 1):
            return f"policy({x}, {goal}) returned {move!r}; expected -1 or +1"
        x = min(max(x + move, 0), goal)
        if x == goal:
            return None if step + 1 == goal - inp["start"] else f"reached the goal in {step + 1} steps"
    return f"did not reach the goal in {inp['max_steps']} steps (ended at {x})"


EXERCISES = (
    Exercise("T-1", "double a number", "double",
             (Case("doubles", _x, generic.call, _double),), hints=("twice", "x + x")),
    Exercise("T-2", "walk the corridor", "policy",
             (Case("a short corridor", _corridor(False), generic.call, drive=_drive),
              Case("a long corridor", _corridor(True), generic.call, drive=_drive)),
             hints=("towards the goal", "compare"),
             references=("course_lib.algos.tabular:greedy_policy",)),
)
'''

CELLS = {
    "T-1": 'def double(x):\n    """Twice x."""\n    # YOUR CODE HERE (Exercise T-1)\n'
           '    raise NotImplementedError("Exercise T-1: double")',
    "T-2": 'def policy(x, goal):\n    """+1 or -1: the step to take from x."""\n'
           '    # YOUR CODE HERE (Exercise T-2)\n    raise NotImplementedError("Exercise T-2: policy")',
}
QUESTION = "**Exercise T-3.** Why does the drive keep the corridor on the grader's side?"


def _assignment(path: Path) -> Path:
    cells = [nbformat.v4.new_code_cell("import numpy as np")]
    for gid, points in (("T-1", 2), ("T-2", 3)):
        cells.append(nbformat.v4.new_code_cell(CELLS[gid], metadata={"course": {"grade_id": gid,
                                                                                 "points": points}}))
    cells.append(nbformat.v4.new_markdown_cell(f"{QUESTION}\n\nWrite your answer here.",
                                               metadata={"course": {"grade_id": "T-3", "points": 4}}))
    nb = nbformat.v4.new_notebook(cells=cells)
    nbformat.write(nb, path)
    return path


def _submission(assignment: Path, double: str | None, policy: str | None, answer: str = "") -> bytes:
    nb = nbformat.read(assignment, as_version=4)
    for cell in nb.cells:
        gid = cell.metadata.get("course", {}).get("grade_id")
        body = {"T-1": double, "T-2": policy}.get(gid)
        if body is not None:
            cell.source = "\n".join(ln for ln in cell.source.splitlines()
                                    if "YOUR CODE" not in ln and "NotImplementedError" not in ln)
            cell.source += "\n" + "\n".join("    " + ln for ln in body.strip("\n").splitlines())
        if gid == "T-3" and answer:
            cell.source = f"{QUESTION}\n\n{answer}"
    return nbformat.writes(nb).encode()


GOOD_POLICY = """
import sys
print("thinking about", x, "x" * 10_000)  # prints must not disturb the protocol
sys.stdout.write("RLG1\\x00\\x00 not a message")
sys.stdout.flush()
global CALLS
CALLS = globals().get("CALLS", 0) + 1  # the child stays alive between calls: state is kept
return 1 if x < goal else -1
"""


@pytest.fixture(scope="module")
def drive_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("drive")
    assignment = _assignment(base / "corridor.ipynb")
    private = base / "private.py"
    private.write_text(PRIVATE)
    subs = base / "subs"
    subs.mkdir()
    students = {
        "good": ("return 2 * x", GOOD_POLICY, "Because the student's process must not score itself."),
        "slow": ("return x + x", "import time\ntime.sleep(1.0)\nreturn 1", ""),  # >= 7 steps: > 3 s
        "raises": ("return 2 * x", "if x == 5:\n    raise ValueError('no way past five')\nreturn 1", ""),
        "wrong": ("return str(2 * x)", "return 0", "I do not know."),
        "delegates": ("return 2 * x",
                      "import numpy as np\nfrom course_lib.algos import tabular as T\n"
                      "T.greedy_policy(np.zeros((1, 2, 2)))\nreturn 1", ""),
        "counts": ("return 2 * x", "global N\nN = globals().get('N', 0) + 1\nreturn 1 if N < 12 else -1",
                   ""),
        "blank": (None, None, ""),
    }
    for sid, (d, p, a) in students.items():
        (subs / f"{sid}.ipynb").write_bytes(_submission(assignment, d, p, a))
    out = base / "out"
    records_ = grade(assignment, [subs], out, tests=private, timeout=3.0, jobs=2)
    return assignment, private, subs, out, records_


def test_a_drive_calls_the_student_many_times_and_judges_here(drive_run):
    *_, recs = drive_run
    good = recs["good"]["exercises"]
    assert good["T-1"]["status"] == "passed" and good["T-2"]["status"] == "passed", good
    assert recs["good"]["score"] == 5.0  # T-3 is graded by hand, below
    # one child answers every call of a submission: a counter kept between calls, and cases,
    # turns this policy around after its 11th step: the short corridor (at most 9 steps from any start)
    # passes, the long one (at least 27) does not
    counts = recs["counts"]["exercises"]["T-2"]
    assert counts["cases"][0][1] and "did not reach the goal" in counts["cases"][1][2], counts


def test_the_time_limit_covers_the_whole_drive(drive_run):
    *_, recs = drive_run
    slow = recs["slow"]["exercises"]
    assert slow["T-1"]["status"] == "passed"  # the exercise before is not affected
    assert slow["T-2"]["status"] == "timed out" and slow["T-2"]["points"] == 0.0, slow["T-2"]


def test_student_endings_pass_through_a_drive(drive_run):
    *_, recs = drive_run
    raised = recs["raises"]["exercises"]["T-2"]
    assert raised["status"] == "failed"
    msg = raised["cases"][0][2]
    assert msg.startswith("raised ValueError: no way past five (line ") and \
        msg.endswith(": raise ValueError('no way past five'))"), msg
    deleg = recs["delegates"]["exercises"]["T-2"]
    assert deleg["points"] == 0.0 and "calls the course's own implementation of `greedy_policy`" in \
        deleg["cases"][0][2]
    wrong = recs["wrong"]["exercises"]
    assert "returned '" in wrong["T-1"]["cases"][0][2] and "expected -1 or +1" in wrong["T-2"]["cases"][0][2]
    blank = recs["blank"]["exercises"]
    assert blank["T-1"]["status"] == blank["T-2"]["status"] == "not attempted"


# -- manual grading of written answers ------------------------------------------------------------


def _rows(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def test_written_answers_are_listed_graded_by_hand_and_exported(drive_run, tmp_path):
    assignment, private, subs, out, recs = drive_run
    assert recs["good"]["exercises"]["T-3"]["status"] == "needs manual grading"
    manual = _rows(out / "manual.csv")
    assert {r["student"] for r in manual} == set(recs) and {r["exercise"] for r in manual} == {"T-3"}
    good = next(r for r in manual if r["student"] == "good")
    assert good["points"] == "" and good["max_points"] == "4.0"
    answer = (out / good["answer_file"]).read_text()
    assert "must not score itself" in answer and "Write your answer here" not in answer
    book = {r["student"]: r for r in _rows(out / "gradebook.csv")}
    assert book["good"]["T-3"] == "" and "manual grading pending: T-3" in book["good"]["status"]
    # the instructor fills in points for two students and runs the same command again
    for r in manual:
        if r["student"] in ("good", "wrong"):
            r["points"], r["comment"] = ("3.5", "clear") if r["student"] == "good" else ("0", "")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=records.MANUAL_COLUMNS)
    w.writeheader()
    w.writerows(manual)
    (out / "manual.csv").write_text(buf.getvalue())
    again = grade(assignment, [subs], out, tests=private, timeout=3.0)
    assert again["good"]["graded_at"] == recs["good"]["graded_at"]  # resumed, not regraded
    book = {r["student"]: r for r in _rows(out / "gradebook.csv")}
    assert book["good"]["T-3"] == "3.5" and book["good"]["total"] == "8.5"
    assert book["good"]["status"] == "graded" and book["wrong"]["T-3"] == "0.0"
    fb = (out / "feedback" / "good.md").read_text()
    assert "## Exercise T-3 — graded by hand (3.5 / 4)" in fb and "comment: clear" in fb
    res = json.loads((out / "results.json").read_text())
    t3 = next(t for s in res["students"] if s["id"] == "good" for t in s["tests"] if t["number"] == "T-3")
    assert t3["score"] == 3.5 and t3["status"] == "graded by hand"
    # points from another file with --manual: checked before anything is written
    bad = tmp_path / "points.csv"
    bad.write_text("student,exercise,points\ngood,T-3,9\n")
    with pytest.raises(records.OutputError, match="outside 0..4"):
        grade(assignment, [subs], out, tests=private, timeout=3.0, manual=bad)
    ok = tmp_path / "ok.csv"
    ok.write_text("student,exercise,points,comment\nslow,T-3,2,short\n")
    grade(assignment, [subs], out, tests=private, timeout=3.0, manual=ok)
    book = {r["student"]: r for r in _rows(out / "gradebook.csv")}
    assert book["slow"]["T-3"] == "2.0" and book["good"]["T-3"] == "3.5"
    assert any(r["student"] == "slow" and r["points"] == "2" for r in _rows(out / "manual.csv"))


def _short_corridor_setup(tmp_path, factor: float, student: str, policy: str):
    """The private tests with T-2 on the short corridor alone and ``time_factor=factor``, and
    one submission (``student``, whose T-2 policy is ``policy``): (assignment, private, subs)."""
    variant = PRIVATE.replace(
        '''             (Case("a short corridor", _corridor(False), generic.call, drive=_drive),
              Case("a long corridor", _corridor(True), generic.call, drive=_drive)),''',
        f'''             (Case("a short corridor", _corridor(False), generic.call, drive=_drive),),
             time_factor={factor!r},''')
    assert variant != PRIVATE
    private = tmp_path / "private.py"
    private.write_text(variant)
    assignment = _assignment(tmp_path / "corridor.ipynb")
    subs = tmp_path / "subs"
    subs.mkdir()
    (subs / f"{student}.ipynb").write_bytes(_submission(assignment, "return x + x", policy))
    return assignment, private, subs


def test_an_exercise_with_a_time_factor_gets_that_many_limits(tmp_path):
    """The slow student above times out in 3 s; the same walk on the short corridor alone, with
    ``time_factor=6`` (18 s), finishes and passes (at most 9 steps of 1 s)."""
    assignment, private, subs = _short_corridor_setup(tmp_path, 6.0, "slow",
                                                      "import time\ntime.sleep(1.0)\nreturn 1")
    t0 = time.monotonic()
    recs = grade(assignment, [subs], tmp_path / "out", tests=private, timeout=3.0, jobs=1)
    walk = recs["slow"]["exercises"]["T-2"]
    assert walk["status"] == "passed", walk
    assert time.monotonic() - t0 > 3.0  # it did take longer than one plain limit


def test_a_time_factor_out_of_range_is_named():
    from course_lib.grading.core import Exercise

    with pytest.raises(ValueError, match="time_factor must be a number from 1 to 10"):
        Exercise("X-1", "t", "f", (), time_factor=0.5)


WHERE = PRIVATE.replace(
    '''             (Case("doubles", _x, generic.call, _double),), hints=("twice", "x + x")),''',
    '''             (Case("doubles", _x, generic.call, drive=_where),), hints=("twice", "x + x")),''',
).replace("EXERCISES = (", '''def _where(inp, call):
    import os

    import torch
    if call({"args": [3.0]}) == -1:
        os._exit(1)  # the trusted side itself ends, as if the system had killed it for memory
    return f"{torch.get_num_threads()} torch threads, graded in process {os.getpid()}"


EXERCISES = (''')


def test_jobs_grade_in_worker_processes_and_a_lost_worker_costs_its_row_only(tmp_path):
    """With ``--jobs 2`` the drives run in worker processes (not threads of the parent, where
    they would take turns under the GIL); a worker that dies takes only its submission's row
    with it, an error that says so, and the other worker grades the rest."""
    assert WHERE != PRIVATE and "drive=_where" in WHERE
    private = tmp_path / "private.py"
    private.write_text(WHERE)
    assignment = _assignment(tmp_path / "corridor.ipynb")
    subs = tmp_path / "subs"
    subs.mkdir()
    for sid in ("a", "b", "c", "d"):
        (subs / f"{sid}.ipynb").write_bytes(_submission(assignment, "return 2 * x", "return 1"))
    (subs / "crash.ipynb").write_bytes(_submission(assignment, "return -1", "return 1"))
    recs = grade(assignment, [subs], tmp_path / "out", tests=private, timeout=10.0, jobs=2)
    assert sorted(recs) == ["a", "b", "c", "crash", "d"]
    crash = recs["crash"]
    assert crash["status"] == "error" and "grading process ended unexpectedly" in crash["reason"], crash
    pids = set()
    for sid in "abcd":
        msg = recs[sid]["exercises"]["T-1"]["cases"][0][2]
        # one thread per worker: torch's default (one per core) in each of N workers slowed a
        # drive's PPO past its limit
        assert msg.startswith("1 torch threads, graded in process "), recs[sid]
        pids.add(int(msg.split()[-1]))
        assert recs[sid]["exercises"]["T-2"]["status"] == "passed", recs[sid]
    assert os.getpid() not in pids
    book = _rows(tmp_path / "out" / "gradebook.csv")
    assert len(book) == 5


def test_one_call_of_a_drive_gets_the_plain_limit_not_the_multiple(tmp_path):
    """``time_factor`` pays for a drive's own work; a student's call that never returns is
    stopped after ``--timeout`` (5 s here), not after the exercise's 10 × 5 s."""
    assignment, private, subs = _short_corridor_setup(tmp_path, 10.0, "stuck", "while True:\n    pass")
    t0 = time.monotonic()
    recs = grade(assignment, [subs], tmp_path / "out", tests=private, timeout=5.0, jobs=1)
    took = time.monotonic() - t0
    walk = recs["stuck"]["exercises"]["T-2"]
    assert walk["status"] == "timed out" and walk["points"] == 0.0, walk
    assert recs["stuck"]["exercises"]["T-1"]["status"] == "passed"
    # about 15 s on a quiet machine (the snapshot, the probe, the child, 5 s of the loop)
    assert took < 40.0, f"grading took {took:.1f} s: the stuck call was given the whole 50 s"


def test_jobs_from_a_script_without_a_main_guard(tmp_path):
    """An instructor's script that calls grade(jobs=2) at its top level (no ``if __name__ ==
    "__main__"``) grades: the spawned workers do not run the script again."""
    import subprocess
    import sys

    private = tmp_path / "private.py"
    private.write_text(PRIVATE)
    assignment = _assignment(tmp_path / "corridor.ipynb")
    subs = tmp_path / "subs"
    subs.mkdir()
    for sid in ("a", "b"):
        (subs / f"{sid}.ipynb").write_bytes(_submission(assignment, "return 2 * x", "return 1"))
    script = tmp_path / "grade_my_class.py"
    script.write_text(
        "from course_lib.grading.grader import grade\n"
        f"recs = grade({str(assignment)!r}, [{str(subs)!r}], {str(tmp_path / 'out')!r}, "
        f"tests={str(private)!r}, timeout=10.0, jobs=2, progress=False, "
        f"isolation_mode={ISOLATION!r})\n"
        "print('SCORES', sorted((k, r['score']) for k, r in recs.items()))\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "SCORES [('a', 5.0), ('b', 5.0)]" in done.stdout, (done.stdout, done.stderr[-3000:])
    assert done.stdout.count("SCORES") == 1  # the script ran once, not again in the workers


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc), zombies left out."""
    parent_of = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[0] != "Z":
                parent_of[int(d.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parent_of.items() if pp in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


def test_workers_and_their_sandboxes_end_when_the_grader_is_killed_outright(tmp_path):
    """SIGKILL gives the parent no chance to stop its workers; each worker notices that its
    parent is gone, kills its sandboxed children and exits, instead of grading on as an orphan."""
    import signal
    import subprocess
    import sys

    assignment, private, subs = _short_corridor_setup(tmp_path, 1.0, "stuck", "while True:\n    pass")
    (subs / "stuck2.ipynb").write_bytes((subs / "stuck.ipynb").read_bytes())
    script = tmp_path / "grade_and_wait.py"
    script.write_text(
        "from course_lib.grading.grader import grade\n"
        "if __name__ == '__main__':\n"
        f"    grade({str(assignment)!r}, [{str(subs)!r}], {str(tmp_path / 'out')!r}, tests={str(private)!r}, "
        f"timeout=120.0, jobs=2, progress=False, isolation_mode={ISOLATION!r})\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        below: set[int] = set()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # two workers, each with a student's child spinning
            below = _descendants(proc.pid)
            if len(below) >= 4:
                time.sleep(2.0)
                below = _descendants(proc.pid)
                break
            time.sleep(0.5)
        assert len(below) >= 4, f"the workers and their children never started: {below}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(_alive(p) for p in below):
            time.sleep(0.25)
        left = sorted(p for p in below if _alive(p))
        for p in left:  # do not leave them spinning if the test fails
            os.kill(p, signal.SIGKILL)
        assert not left, f"processes still running 20 s after the grader was killed: {left}"
    finally:
        if proc.poll() is None:
            proc.kill()
