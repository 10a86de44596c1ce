"""The shipped linear-Q Mountain Car weights (lecture 08) still reach their recorded score."""

import json
import subprocess
import sys

import numpy as np
import pytest

from course_lib.algos.linear_q import evaluate_greedy
from course_lib.pretrained import RECIPES
from course_lib.pretrained import linear_q_mountain_car as lq


def test_the_shipped_weights_reproduce_their_recorded_evaluation():
    rec = lq.record()
    assert rec["command"].startswith(f"rlcourse train {lq.NAME}") and rec["eval_episodes"] == 100
    assert rec["config"] == lq.CONFIG                       # made by today's recipe
    # issue 21: the greedy policy's mean over 100 episodes reaches gym's "solved" -110
    assert rec["eval_mean_return"] >= lq.SOLVED and len(rec["eval_returns"]) == 100
    assert rec["training_cpu_seconds"] <= 60 and rec["training_seconds"] <= 60   # issue 21: within a minute
    w, features = lq.load()
    n = 20
    got = evaluate_greedy(w, features, n, rec["eval_seed"])
    np.testing.assert_array_equal(got, rec["eval_returns"][:n])
    assert lq.CHECKPOINT.stat().st_size < 100_000


def test_the_recipe_writes_what_the_lecture_and_the_tests_read(tmp_path):
    assert lq.NAME in RECIPES
    assert lq.train(seed=0, out_dir=tmp_path, progress=False, eval_episodes=3, n_runs=2, n_episodes=4,
                    chunk=2) == 0
    rec = json.loads((tmp_path / lq.RECORD.name).read_text())
    shipped = lq.record()
    assert set(rec) == set(shipped)
    assert rec["training_episodes"] == 8 and len(rec["val_curve"]) == 2 and len(rec["eval_returns"]) == 3
    w, features = lq.load(tmp_path / lq.CHECKPOINT.name)
    assert w.shape == (3, features.n_features)


def test_evaluate_takes_episodes_and_seed():
    a = lq.evaluate(episodes=3, seed=7)
    b = lq.evaluate(episodes=3, seed=7)
    assert a == b and a["episodes"] == 3 and a["seed"] == 7
    assert {"mean_return", "std_return"} <= set(a)
    with pytest.raises(ValueError, match="episodes"):
        lq.evaluate(episodes=0)


def test_rlcourse_eval_prints_one_json_line():
    out = subprocess.run([sys.executable, "-m", "course_lib.cli", "eval", lq.NAME, "--episodes", "4"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    assert figures["episodes"] == 4 and figures["seed"] == lq.EVAL_SEED and figures["mean_return"] > -200


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match=f"rlcourse train {lq.NAME}"):
        lq.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", something=np.zeros(3))
    with pytest.raises(ValueError, match="not a checkpoint"):
        lq.load(tmp_path / "bad.npz")
