"""The shipped walker checkpoints still reach their recorded scores."""

import json
import subprocess
import sys

import numpy as np
import torch

from course_lib.algos import ppo
from course_lib.pretrained import ppo_walker


def test_ppo_walker_checkpoint_walks():
    torch.set_num_threads(1)
    agent = ppo_walker.load()
    returns = ppo.evaluate(agent, episodes=3, seed=ppo_walker.EVAL_SEED, n_envs=3)
    assert returns.mean() >= 290, returns
    rec = ppo_walker.record()
    for key in ("command", "seed", "steps", "wall_time_hours", "eval_mean_return", "eval_std_return",
                "max_average_reward", "max_episode_reward"):
        assert key in rec
    assert rec["command"].startswith("rlcourse train ppo-walker") and rec["eval_episodes"] == 100
    # issue 5: >= 300 over the 100 evaluation episodes (the env's "solved"); recorded: 309.7
    assert rec["eval_mean_return"] >= 300 and rec["eval_std_return"] > 0
    cfg = {**ppo_walker.CONFIG, "hidden": list(ppo_walker.CONFIG["hidden"]),
           "log_std_bounds": list(ppo_walker.CONFIG["log_std_bounds"])}
    assert rec["config"] == cfg  # the record was made by today's recipe
    assert rec["steps"] >= ppo_walker.CONFIG["total_steps"] - ppo_walker.CONFIG["n_envs"] * \
        ppo_walker.CONFIG["n_steps"]  # the recorded run is the recipe's full budget


def test_rlcourse_eval_ppo_walker_prints_one_json_line():
    out = subprocess.run([sys.executable, "-m", "course_lib.cli", "eval", "ppo-walker", "--episodes", "2"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    assert figures["episodes"] == 2 and figures["mean_return"] >= 290 and "std_return" in figures


def test_ddpg_walker_record_and_checkpoint():
    from course_lib.pretrained import ddpg_walker

    rec = json.loads(ddpg_walker.RECORD.read_text())
    assert rec["command"].startswith("rlcourse train ddpg-walker") and rec["steps"] == ddpg_walker.STEPS
    figures = ddpg_walker.evaluate(episodes=1)
    assert figures["episodes"] == 1 and np.isfinite(figures["mean_return"])
