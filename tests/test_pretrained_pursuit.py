"""The shipped MADDPG pursuers (lecture 06) still capture as recorded; the recipe's pieces."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from course_lib.envs.pursuit_evasion import PursuitEvasionEnv, run_episodes
from course_lib.pretrained import RECIPES
from course_lib.pretrained import maddpg_pursuit as mp


def test_recipe_is_registered_and_the_default_config_is_table_1():
    assert mp.NAME in RECIPES
    cfg = mp.paper_config()
    assert (cfg.gamma, cfg.tau, cfg.hidden, cfg.actor_lr, cfg.critic_lr, cfg.batch_size) == \
        (0.99, 0.1, (256, 128), 1e-4, 1e-4, 256)
    assert cfg.total_steps == 350 * 256 and cfg.buffer_size >= cfg.total_steps
    assert mp.paper_config(10, actor_lr=1e-3).actor_lr == 1e-3


def test_capture_curve_and_first_episode():
    h = {"captured": np.r_[np.zeros(50), np.ones(50)]}
    curve = mp.capture_curve(h, window=50)
    assert curve[49] == 0 and curve[-1] == 1 and curve[74] == pytest.approx(25 / 50)
    assert mp.first_episode_reaching(h, 0.9, 50) == 95  # episodes 51..95 are 45 of the last 50
    assert mp.first_episode_reaching({"captured": np.zeros(80)}, 0.9, 50) is None


def test_shipped_actors_reproduce_their_recorded_captures():
    torch.set_num_threads(1)
    rec = json.loads(mp.RECORD.read_text())
    for key in ("command", "seed", "config", "training_minutes", "training_episodes",
                "first_episode_capture_rate_90", "maddpg_capture_rate", "random_capture_rate"):
        assert key in rec
    agents = mp.load_actors()
    n = 15
    got = run_episodes(PursuitEvasionEnv(), mp.policy_of(agents), n, rec["eval_seed"])
    np.testing.assert_array_equal(got["captured"], rec["maddpg_captured"][:n])
    assert rec["maddpg_capture_rate"] >= rec["random_capture_rate"] + 0.5  # recorded: 0.85 vs 0.00


def test_the_shipped_record_was_made_by_todays_recipe():
    """The record's configuration is course_config() with the symmetries: a change to the recipe
    without retraining the shipped actors fails here."""
    rec = json.loads(mp.RECORD.read_text())
    cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in mp.course_config().__dict__.items()}
    assert rec["config"] == cfg
    assert rec["augment"] is mp.COURSE_AUGMENT and rec["seed"] == 0
    assert mp.load_actors().config.shared_actor == cfg["shared_actor"]


def test_the_recipe_and_the_benchmark_write_the_record_the_lecture_reads(tmp_path):
    """`rlcourse train maddpg-pursuit` (here 4 episodes, 3 evaluation starts) writes actors that load
    and a record with every field lecture 06 and the tests above read, like the shipped one."""
    torch.set_num_threads(1)
    assert mp.train(seed=0, out_dir=tmp_path, progress=False, episodes=4, eval_episodes=3) == 0
    rec = json.loads((tmp_path / mp.RECORD.name).read_text())
    shipped = json.loads(mp.RECORD.read_text())
    needed = {"command", "seed", "config", "augment", "training_minutes", "training_episodes", "transitions",
              "capture_rate_at_episode_350", "first_episode_capture_rate_90", "date", "machine",
              "eval_episodes", "eval_seed", "maddpg_capture_rate", "maddpg_captured", "random_capture_rate",
              "pure_pursuit_capture_rate"}
    assert needed <= set(rec) and needed <= set(shipped)
    assert 0 < rec["transitions"] <= 4 * 256 and rec["training_episodes"] >= 1
    assert len(rec["maddpg_captured"]) == 3 and rec["augment"] is True
    agents = mp.load_actors(tmp_path / mp.CHECKPOINT.name)
    assert agents.config.shared_actor and agents.n_agents == 4


def test_rlcourse_eval_maddpg_pursuit_prints_one_json_line():
    out = subprocess.run([sys.executable, "-m", "course_lib.cli", "eval", mp.NAME, "--episodes", "3"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    assert figures["episodes"] == 3 and 0 <= figures["maddpg_capture_rate"] <= 1


def test_load_actors_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="rlcourse train maddpg-pursuit"):
        mp.load_actors(tmp_path / "missing.pt")
    torch.save({"something": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a checkpoint"):
        mp.load_actors(tmp_path / "bad.pt")
