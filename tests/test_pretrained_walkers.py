"""The shipped walker checkpoints still reach their recorded scores."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from course_lib.algos import ppo
from course_lib.pretrained import ppo_walker


def test_ppo_walker_checkpoint_walks():
    torch.set_num_threads(1)
    rec = ppo_walker.record()
    agent = ppo_walker.load()
    returns = ppo.evaluate(agent, episodes=3, seed=rec["eval_seed"], n_envs=3)
    assert returns.min() >= 290, returns  # the record's first three evaluation episodes: full walks
    for key in ("command", "seed", "steps", "eval_mean_return", "eval_std_return",
                "max_average_reward", "max_episode_reward", "training_episodes"):
        assert key in rec
    # the shipped record predates ppo_walker.train's minutes (and steps/s); a retrained one has them
    assert "wall_time_minutes" in rec or "wall_time_hours" in rec
    assert rec["command"].startswith("rlcourse train ppo-walker") and rec["eval_episodes"] == 100
    assert rec["eval_seed"] == ppo_walker.EVAL_SEED
    # issue 5: >= 300 over the 100 evaluation episodes (the env's "solved"). On the paper's own
    # metric (best average of 100 consecutive training episodes) the shipped run stays below
    # Boosted PPO's 252 (issue 23's target, not met by this checkpoint): lecture 04 says so.
    assert rec["eval_mean_return"] >= 300 and rec["eval_std_return"] > 0
    assert 0 < rec["max_average_reward"] < rec["eval_mean_return"]
    cfg = {**ppo_walker.CONFIG, "hidden": list(ppo_walker.CONFIG["hidden"]),
           "log_std_bounds": list(ppo_walker.CONFIG["log_std_bounds"])}
    assert rec["config"] == cfg  # the record was made by today's recipe
    assert rec["steps"] == ppo_walker.CONFIG["total_steps"]  # the recipe's full budget
    assert len(rec["curve"]["steps"]) == rec["steps"] // (cfg["n_envs"] * cfg["n_steps"])


def test_ppo_walker_checkpoint_on_all_100_record_episodes():
    # Lecture 04's full-mode check, in CI: the same weights walk a little differently where the
    # last bit of a product rounds differently (309.7 with no fall on the recording machine,
    # 302.4 with one fall here; benchmarks/walker_rounding.py), so the check is what held under
    # every rounding measured, not the record's exact score.
    torch.set_num_threads(1)
    returns = ppo.evaluate(ppo_walker.load(), episodes=ppo_walker.EVAL_EPISODES, seed=ppo_walker.EVAL_SEED)
    assert returns.mean() >= 295 and (returns < 0).sum() <= 2, (returns.mean(), np.sort(returns)[:5])


def test_ppo_walker_evaluate_takes_episodes_and_seed():
    torch.set_num_threads(1)
    a = ppo_walker.evaluate(episodes=2, seed=123)
    assert a["episodes"] == 2 and a["seed"] == 123 and a["name"] == "ppo-walker"
    direct = ppo.evaluate(ppo_walker.load(), episodes=2, seed=123)
    assert a["mean_return"] == float(direct.mean()) and a["min_return"] == float(direct.min())
    b = ppo_walker.evaluate(episodes=1, seed=124)
    assert b["mean_return"] == float(direct[1])  # the seed picks the starts: episode i starts from seed + i
    for bad in ({"episodes": 0}, {"episodes": 1.5}, {"seed": -1}, {"seed": "1"}):
        with pytest.raises(ValueError, match="episodes|seed"):
            ppo_walker.evaluate(**bad)


def test_walk_takes_the_return_apart_and_says_how_it_ended():
    agent = ppo_walker.load()
    walk = ppo_walker.walk(agent, seed=ppo_walker.EVAL_SEED)
    assert walk["end"] == "arriving" and walk["steps"] < 1600 and walk["fall"] == 0
    assert walk["return"] == pytest.approx(walk["forward"] + walk["hull"] + walk["torque"], abs=1e-6)
    assert walk["return"] == float(ppo.evaluate(agent, episodes=1, seed=ppo_walker.EVAL_SEED)[0])
    assert walk["forward"] > 300  # the env pays about 300 for the whole terrain (130 / SCALE per unit)

    class Fixed:  # the same torques at every step: the walker sits down and stays, no fall
        def act(self, obs):
            return np.tile([0.5, 0.5, -0.5, 0.5], (len(obs), 1))

    sits = ppo_walker.walk(Fixed(), seed=3)
    assert sits["end"] == "time limit" and sits["steps"] == 1600 and sits["fall"] == 0
    assert sits["torque"] == pytest.approx(-1600 * 0.00035 * 80 * 2.0)  # the env's torque cost

    class Flail:  # full torque forward on every joint: falls
        def act(self, obs):
            return np.ones((len(obs), 4))

    flail = ppo_walker.walk(Flail(), seed=3)
    assert flail["end"] == "falling" and flail["fall"] == -100
    parts = flail["forward"] + flail["hull"] + flail["torque"] + flail["fall"]
    assert flail["return"] == pytest.approx(parts, abs=1e-6)


def test_rlcourse_eval_ppo_walker_prints_one_json_line():
    out = subprocess.run([sys.executable, "-m", "course_lib.cli", "eval", "ppo-walker", "--episodes", "2"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    assert figures["episodes"] == 2 and figures["mean_return"] >= 290 and "std_return" in figures
    assert figures["seed"] == ppo_walker.EVAL_SEED


def test_ddpg_walker_record_and_checkpoint():
    from course_lib.pretrained import ddpg_walker

    rec = json.loads(ddpg_walker.RECORD.read_text())
    assert rec["command"].startswith("rlcourse train ddpg-walker") and rec["steps"] == ddpg_walker.STEPS
    figures = ddpg_walker.evaluate(episodes=1)
    assert figures["episodes"] == 1 and np.isfinite(figures["mean_return"])
