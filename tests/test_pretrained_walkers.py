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
    assert rec["command"].startswith("rlcourse train ppo-walker") and rec["eval_episodes"] == 100
    assert rec["eval_seed"] == ppo_walker.EVAL_SEED
    # issue 23: solved (>= 300 over the 100 evaluation episodes, the env's threshold) from scratch
    # in at most 10 minutes of training on two cores, and ahead of the paper's Boosted PPO (252)
    # on its own metric, the best average of 100 consecutive training episodes
    assert rec["eval_mean_return"] >= 300 and rec["eval_std_return"] > 0
    assert 0 < rec["wall_time_minutes"] <= 10
    assert rec["steps_per_second"] == pytest.approx(rec["steps"] / (60 * rec["wall_time_minutes"]), rel=0.01)
    assert 252 < rec["max_average_reward"] <= rec["max_episode_reward"]
    assert 0 <= rec["eval_falls"] <= 2 and (rec["eval_falls"] == 0) == (rec["eval_min_return"] >= 0)
    cfg = {**ppo_walker.CONFIG, "hidden": list(ppo_walker.CONFIG["hidden"])}
    assert rec["config"] == cfg  # the record was made by today's recipe
    assert rec["steps"] == ppo_walker.CONFIG["total_steps"]  # the recipe's full budget
    assert len(rec["curve"]["steps"]) == rec["steps"] // (cfg["n_envs"] * cfg["n_steps"])


def test_the_recipe_reproduces_the_start_of_the_shipped_run():
    """``rlcourse train ppo-walker``'s first updates, run again: the record's curve, step for step."""
    torch.set_num_threads(1)
    rec = ppo_walker.record()
    k = 6
    cfg = ppo.PPOConfig(**{**ppo_walker.CONFIG, "seed": rec["seed"],
                           "total_steps": k * ppo_walker.ROLLOUT})
    _, h = ppo.train(cfg, progress=False)
    assert h["steps"] == rec["curve"]["steps"][:k]
    np.testing.assert_allclose(h["episode_return"], rec["curve"]["episode_return"][:k], rtol=1e-6)


def test_ppo_walker_checkpoint_on_all_100_record_episodes():
    # Lecture 04's full-mode check, in CI: the same weights walk a little differently where the
    # last bit of a product rounds differently (the previous checkpoint: 309.7 with no fall where
    # it was recorded, 302.4 with one fall here; this one 306.9-312.5 with no fall under 8 draws
    # of benchmarks/walker_rounding.py), so the check is what held under every rounding measured
    # (solved, at most 2 falls), not the record's exact score.
    torch.set_num_threads(1)
    returns = ppo.evaluate(ppo_walker.load(), episodes=ppo_walker.EVAL_EPISODES, seed=ppo_walker.EVAL_SEED)
    assert returns.mean() >= 300 and (returns < 0).sum() <= 2, (returns.mean(), np.sort(returns)[:5])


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
    assert sits["full_torque"] == 0.0

    class Flail:  # full torque forward on every joint: falls
        def act(self, obs):
            return np.ones((len(obs), 4))

    flail = ppo_walker.walk(Flail(), seed=3)
    assert flail["end"] == "falling" and flail["fall"] == -100 and flail["full_torque"] == 1.0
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
