"""The shipped DQN agents (lecture 08) still reach their recorded scores; the recipes' records."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from course_lib.algos import dqn
from course_lib.pretrained import RECIPES
from course_lib.pretrained import dqn_recipes as R

LANDER_SHIPPED = R.shipped("dqn-lunar-lander")
not_shipped = pytest.mark.skipif(not LANDER_SHIPPED, reason="dqn-lunar-lander's checkpoint is not shipped")


@pytest.mark.parametrize("name, episodes", [("dqn-cartpole", 10),
                                            pytest.param("dqn-lunar-lander", 3, marks=not_shipped)])
def test_shipped_agents_reproduce_their_recorded_test_episodes(name, episodes):
    torch.set_num_threads(1)
    rec = R.record(name)
    spec = R.SPECS[name]
    assert rec["command"].startswith(f"rlcourse train {name}") and rec["eval_episodes"] == 100
    assert rec["config"] == R.config_dict(spec["config"])        # made by today's recipe
    # issue 21: CartPole >= 475, LunarLander >= 200 over the 100 test episodes
    assert rec["eval_mean_return"] >= spec["solved"] and len(rec["eval_returns"]) == 100
    assert rec["eval_seed"] == spec["eval_seed"] != spec["config"].eval_seed   # test seeds, not validation
    agent = R.load(name)
    got = dqn.evaluate(agent, spec["config"].env_id, episodes, rec["eval_seed"])
    np.testing.assert_allclose(got, rec["eval_returns"][:episodes], rtol=1e-9)
    assert R.paths(name)[0].stat().st_size < 400_000             # a few hundred kB at most


@not_shipped
def test_the_lunar_lander_record_cites_rl_zoo_and_its_training_time():
    rec = R.record("dqn-lunar-lander")
    assert rec["reference"]["mean_reward"] == pytest.approx(154.382) and "rl-baselines3-zoo" in \
        rec["reference"]["source"]
    assert rec["cpu_seconds"] <= 15 * 60                          # issue 21: trained in <= 15 minutes


def test_the_recipe_writes_what_the_lecture_and_the_tests_read(tmp_path):
    for name in R.SPECS:
        assert name in RECIPES
    assert not R.shipped("dqn-cartpole", tmp_path) and R.shipped("dqn-cartpole")
    assert R.train("dqn-cartpole", seed=0, out_dir=tmp_path, progress=False, test_episodes=3,
                   total_steps=800, learning_starts=200, eval_every=400, eval_episodes=2) == 0
    assert R.shipped("dqn-cartpole", tmp_path)
    rec = R.record("dqn-cartpole", tmp_path)
    assert set(rec) == set(R.record("dqn-cartpole"))
    # validations at the first step counts >= 400 and >= 800 (a vector step adds up to n_envs = 4 steps;
    # a step that only resets an env adds none)
    assert len(rec["eval_returns"]) == 3 and len(rec["validation"]["step"]) == 2
    assert all(k * 400 <= s < k * 400 + 4 for k, s in enumerate(rec["validation"]["step"], 1))
    assert rec["best_validation_return"] == max(rec["validation"]["mean_return"])
    agent = R.load("dqn-cartpole", R.paths("dqn-cartpole", tmp_path)[0])
    assert agent.config.total_steps == 800 and agent.n_actions == 2


def test_evaluate_takes_episodes_and_seed():
    a = R.evaluate("dqn-cartpole", episodes=2, seed=11)
    assert a["episodes"] == 2 and a["seed"] == 11 and {"mean_return", "std_return"} <= set(a)
    assert R.evaluate("dqn-cartpole", episodes=1)["seed"] == R.SPECS["dqn-cartpole"]["eval_seed"]
    with pytest.raises(ValueError, match="episodes"):
        R.evaluate("dqn-cartpole", episodes=0)
    with pytest.raises(ValueError, match="unknown DQN recipe"):
        R.paths("dqn-pong")


def test_rlcourse_eval_dqn_cartpole_prints_one_json_line():
    out = subprocess.run([sys.executable, "-m", "course_lib.cli", "eval", "dqn-cartpole", "--episodes", "3"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    assert figures["episodes"] == 3 and figures["mean_return"] >= 400 and "std_return" in figures


def test_the_study_record_was_made_by_todays_code_and_holds_the_lectures_findings():
    st = R.study_record()
    assert st["config"] == R.config_dict(R.CARTPOLE) and st["steps"] == R.STUDY_STEPS
    assert list(st["variants"]) == list(R.STUDY_VARIANTS) and st["seeds"] == list(R.STUDY_SEEDS)
    runs = {n: v["runs"] for n, v in st["variants"].items()}
    per_seed = {n: {k: np.array([r[k] for r in rs]) for k in ("area", "final", "predicted", "obtained")}
                for n, rs in runs.items()}
    dqn_, no_replay, no_target, double = (per_seed[n] for n in R.STUDY_VARIANTS)
    # the notebook's findings (section 5): no target network diverges on every seed ...
    assert (no_target["predicted"] > 1e8).all() and (no_target["final"] < 15).all()
    # ... with and without replay every seed reaches 475 at some evaluation, and neither is ahead on
    # every seed (the lecture says five seeds do not separate them) ...
    reached = {n: [max(r["curve"]["mean_return"]) >= 475 for r in rs] for n, rs in runs.items()}
    assert all(reached["DQN"]) and all(reached["no replay"])
    assert 0 < (dqn_["area"] > no_replay["area"]).sum() < len(dqn_["area"])
    # ... every DQN and Double DQN network predicts more than 1/(1 - gamma); Double DQN (target synced
    # every 32 updates) overestimates less on most seeds, and in the median ...
    q_max = 1 / (1 - R.CARTPOLE.gamma)
    assert (dqn_["predicted"] > q_max).all() and (double["predicted"] > q_max).all()
    bias = {n: v["predicted"] - v["obtained"] for n, v in per_seed.items()}
    assert np.median(bias["Double DQN"]) < np.median(bias["DQN"])
    assert (bias["Double DQN"] < bias["DQN"]).sum() > len(bias["DQN"]) / 2
    # ... and every run whose final policy failed overestimates more than every run that still balances
    for v, b in ((dqn_, bias["DQN"]), (double, bias["Double DQN"])):
        failed = v["final"] < 475
        assert failed.any() and (~failed).any() and b[failed].min() > b[~failed].max()


def test_shipped_needs_checkpoint_and_record(tmp_path):
    assert not R.shipped("dqn-lunar-lander", tmp_path)
    R.paths("dqn-lunar-lander", tmp_path)[0].write_bytes(b"")
    assert not R.shipped("dqn-lunar-lander", tmp_path)          # a checkpoint without its record
    R.paths("dqn-lunar-lander", tmp_path)[1].write_text("{}")
    assert R.shipped("dqn-lunar-lander", tmp_path)
    with pytest.raises(ValueError, match="unknown DQN recipe"):
        R.shipped("dqn-pong")
