"""The shipped MADDPG pursuers (lecture 06) still capture as recorded, and their record compares them
with the hand-made pursuers on the reserved evaluation starts; the recipe's pieces."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from course_lib.envs.pursuit_evasion import PursuitEvasionEnv, pure_pursuit_policy, run_episodes
from course_lib.pretrained import RECIPES
from course_lib.pretrained import maddpg_pursuit as mp
from course_lib.pretrained import maddpg_pursuit_residual as mpr

# the two shipped swarms: (module, its checkpoint's recipe config, its env options)
SHIPPED = {"from scratch": (mp, mp.course_config, mp.COURSE_ENV),
           "residual": (mpr, mpr.residual_config, mpr.RESIDUAL_ENV)}


def test_recipe_is_registered_and_the_default_config_is_table_1():
    assert mp.NAME in RECIPES
    cfg = mp.paper_config()
    assert (cfg.gamma, cfg.tau, cfg.hidden, cfg.actor_lr, cfg.critic_lr, cfg.batch_size) == \
        (0.99, 0.1, (256, 128), 1e-4, 1e-4, 256)
    assert cfg.total_steps == 350 * 256 and cfg.buffer_size >= cfg.total_steps
    assert mp.paper_config(10, actor_lr=1e-3).actor_lr == 1e-3
    assert mp.PAPER_ENV == {} and PursuitEvasionEnv(**mp.PAPER_ENV).reward == "distance"


def test_tuning_and_evaluation_starts_do_not_overlap():
    assert mp.TUNE_SEED + 10_000 < mp.EVAL_SEED  # tuning used at most the first few hundred tuning starts
    assert mp.EVAL_SEED + 10_000 < mpr.FRESH_SEED  # the residual swarm's fresh starts are new


def test_capture_curve_and_first_episode():
    h = {"captured": np.r_[np.zeros(50), np.ones(50)]}
    curve = mp.capture_curve(h, window=50)
    assert curve[49] == 0 and curve[-1] == 1 and curve[74] == pytest.approx(25 / 50)
    assert mp.first_episode_reaching(h, 0.9, 50) == 95  # episodes 51..95 are 45 of the last 50
    assert mp.first_episode_reaching({"captured": np.zeros(80)}, 0.9, 50) is None


@pytest.mark.parametrize("swarm", SHIPPED)
def test_shipped_actors_reproduce_their_recorded_episodes(swarm):
    module, _, _ = SHIPPED[swarm]
    torch.set_num_threads(1)
    rec = json.loads(module.RECORD.read_text())
    for key in ("command", "seed", "config", "env", "training_minutes", "training_episodes", "transitions",
                "first_episode_capture_rate_90", "eval_seed", "eval_episodes"):
        assert key in rec
    agents = module.load_actors()
    assert agents.env_kwargs == rec["env"]
    n = 8
    got = run_episodes(mp.make_env(agents.env_kwargs), mp.policy_of(agents), n, rec["eval_seed"])
    assert got["captured"].tolist() == rec["maddpg_captured"][:n]
    assert got["steps"].tolist() == rec["maddpg_steps"][:n]
    pp = run_episodes(mp.make_env(), pure_pursuit_policy, n, rec["eval_seed"])
    assert pp["steps"].tolist() == rec["pure_pursuit_steps"][:n]  # the baseline really ran on these starts


@pytest.mark.parametrize("swarm", SHIPPED)
def test_the_record_compares_every_team_on_the_reserved_evaluation_starts(swarm):
    """The record's comparison (what lecture 06 reports against pure pursuit) is on the reserved
    evaluation starts, never used to choose anything, and its summary figures are those of its
    per-episode lists."""
    rec = json.loads(SHIPPED[swarm][0].RECORD.read_text())
    assert rec["eval_seed"] == mp.EVAL_SEED and rec["eval_episodes"] >= 200
    for team in ("maddpg", "maddpg_frozen", *mp.BASELINES):
        steps, caught = np.array(rec[f"{team}_steps"]), np.array(rec[f"{team}_captured"]) > 0
        assert len(steps) == len(caught) == rec["eval_episodes"]
        assert np.all(steps[~caught] == mp.EPISODE_LENGTH)
        assert np.all(steps[caught] <= mp.EPISODE_LENGTH)  # a capture in the last step counts 256
        assert rec[f"{team}_capture_rate"] == pytest.approx(caught.mean())
        assert rec[f"{team}_mean_steps"] == pytest.approx(steps.mean())
        if caught.any():
            assert rec[f"{team}_mean_capture_steps"] == pytest.approx(steps[caught].mean())
    assert rec["random_capture_rate"] < rec["pure_pursuit_capture_rate"]


@pytest.mark.parametrize("swarm", SHIPPED)
def test_the_shipped_record_was_made_by_todays_recipe(swarm):
    """The record's configuration and env are the recipe's (course_config() and COURSE_ENV, or
    residual_config() and RESIDUAL_ENV) with the symmetries: a change to the recipe without
    retraining the shipped actors fails here."""
    module, make_config, env = SHIPPED[swarm]
    rec = json.loads(module.RECORD.read_text())
    cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in make_config().__dict__.items()}
    assert rec["config"] == cfg and rec["env"] == env
    assert rec["augment"] is mp.COURSE_AUGMENT and rec["seed"] == 0
    assert module.load_actors().config.shared_actor == cfg["shared_actor"]


@pytest.mark.parametrize("swarm", SHIPPED)
def test_the_recipe_and_the_benchmark_write_the_record_the_lecture_reads(tmp_path, swarm):
    """`rlcourse train maddpg-pursuit[-residual]` (here 4 episodes, 3 evaluation starts) writes
    actors that load and a record with every field lecture 06 and the tests above read, like the
    shipped one."""
    module, make_config, env = SHIPPED[swarm]
    torch.set_num_threads(1)
    assert module.train(seed=0, out_dir=tmp_path, progress=False, episodes=4, eval_episodes=3) == 0
    rec = json.loads((tmp_path / module.RECORD.name).read_text())
    shipped = json.loads(module.RECORD.read_text())
    needed = {"command", "seed", "config", "env", "augment", "training_minutes", "training_episodes",
              "transitions", "capture_rate_at_episode_350", "capture_steps_at_episode_350",
              "first_episode_capture_rate_90", "date", "machine", "eval_episodes", "eval_seed"}
    for team in ("maddpg", "maddpg_frozen", *mp.BASELINES):
        needed |= {f"{team}_{k}" for k in ("capture_rate", "captured", "steps", "mean_capture_steps",
                                           "mean_steps", "mean_area", "median_gap_deg", "surrounded")}
    assert needed <= set(rec) and needed <= set(shipped)
    assert 0 < rec["transitions"] <= 4 * 256 and rec["training_episodes"] >= 1
    assert len(rec["maddpg_captured"]) == 3 and rec["augment"] is True and rec["env"] == env
    assert rec["command"] == f"rlcourse train {module.NAME} --seed 0"
    assert rec["config"]["gamma"] == make_config().gamma
    if module is mpr:  # the residual recipe's record evaluates on fresh starts too, like the shipped one
        for r in (rec, shipped):
            fresh = r["fresh_starts"]
            assert fresh["seed"] == mpr.FRESH_SEED and len(fresh["maddpg_captured"]) == fresh["episodes"]
            assert {k.removeprefix("maddpg_") for k in needed if k.startswith("maddpg_")} <= \
                {k.removeprefix("maddpg_") for k in fresh if k.startswith("maddpg_")}
        assert rec["fresh_starts"]["episodes"] == 3
    agents = module.load_actors(tmp_path / module.CHECKPOINT.name)
    assert agents.config.shared_actor and agents.n_agents == 4 and agents.env_kwargs == env


@pytest.mark.parametrize("swarm", SHIPPED)
def test_rlcourse_eval_maddpg_pursuit_prints_one_json_line(swarm):
    name = SHIPPED[swarm][0].NAME
    out = subprocess.run([sys.executable, "-m", "course_lib.cli", "eval", name, "--episodes", "2"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    assert figures["episodes"] == 2 and figures["name"] == name and 0 <= figures["maddpg_capture_rate"] <= 1
    assert "pure_pursuit_mean_capture_steps" in figures and "random_capture_rate" in figures


def test_load_actors_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="rlcourse train maddpg-pursuit`"):
        mp.load_actors(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError, match="rlcourse train maddpg-pursuit-residual`"):
        mpr.load_actors(tmp_path / "missing.pt")
    torch.save({"something": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a checkpoint"):
        mp.load_actors(tmp_path / "bad.pt")


def test_capture_time_curve_averages_the_captured_episodes_of_the_window():
    h = {"captured": np.array([1, 0, 1, 1, 0, 0]), "step": np.array([10, 256, 30, 50, 256, 256])}
    t = mp.capture_time_curve(h, window=3)
    np.testing.assert_allclose(t, [10, 10, 20, 40, 40, 50])
    assert np.isnan(mp.capture_time_curve({"captured": np.zeros(3), "step": np.full(3, 256)}, 2)).all()


def test_initial_actors_are_the_weights_training_starts_from():
    """train_swarm with no update (the warm-up covers the whole run) keeps the initial actors:
    initial_actors must be exactly those, the lecture's "untrained swarm"."""
    torch.set_num_threads(1)
    cfg = mp.course_config(1, learning_starts=10_000)
    trained, _ = mp.train_swarm(cfg, seed=3, progress=False)
    start = mp.initial_actors(cfg, seed=3)
    for p, q in zip(trained.actors.parameters(), start.actors.parameters()):
        assert torch.equal(p, q)
    other = mp.initial_actors(cfg, seed=4)
    assert not torch.equal(next(other.actors.parameters()), next(start.actors.parameters()))
    assert start.env_kwargs == mp.COURSE_ENV


def test_evaluate_plays_every_team_on_the_same_starts_from_the_seed():
    """evaluate(episodes=K, seed=S): the swarm and the baselines on starts S … S + K − 1; the pure
    pursuit figures equal a direct run_episodes on those starts."""
    figs = mp.evaluate(episodes=2, seed=123)
    direct = run_episodes(mp.make_env(), pure_pursuit_policy, 2, 123)
    assert figs["episodes"] == 2 and figs["seed"] == 123
    assert figs["pure_pursuit_capture_rate"] == direct["capture_rate"]
    assert figs["pure_pursuit_mean_steps"] == pytest.approx(direct["mean_steps"])
    for name in ("maddpg", "maddpg_frozen", *mp.BASELINES):
        assert 0 <= figs[f"{name}_capture_rate"] <= 1 and f"{name}_mean_capture_steps" in figs
    assert not any(k.endswith("_captured") for k in figs)  # one readable line, no per-episode lists
    assert mp.evaluate(episodes=1)["seed"] == mp.EVAL_SEED == mp.evaluate(episodes=1, seed=None)["seed"]
    with pytest.raises(ValueError, match="episodes"):
        mp.evaluate(episodes=0)
    with pytest.raises(ValueError, match="seed"):
        mp.evaluate(episodes=1, seed=-1)
    with pytest.raises(ValueError, match="unknown baseline"):
        mp.baseline_policy("greedy")


def test_frozen_teammates_show_the_start_and_change_nothing_for_a_policy_that_ignores_them():
    torch.set_num_threads(1)
    agents = mp.initial_actors(mp.course_config(1), seed=0)
    shown = []
    act = agents.act
    agents.act = lambda obs, **kw: (shown.append({a: o.copy() for a, o in obs.items()}), act(obs, **kw))[1]
    env = mp.make_env()
    obs, _ = env.reset(seed=7)
    first = {a: o.copy() for a, o in obs.items()}
    pol = mp.policy_of(agents, teammates="frozen")
    for _ in range(5):
        true = obs
        obs, *_ = env.step(pol(env, obs))
        for a, o in shown[-1].items():
            np.testing.assert_array_equal(o[8:], first[a][8:])   # the teammates as at the start
            np.testing.assert_array_equal(o[:8], true[a][:8])    # itself and the evader as they are
    agents.act = act
    with torch.no_grad():                 # an actor blind to its teammates' entries
        agents.actors.weights[0][:, 8:, :] = 0.0
    seen = run_episodes(mp.make_env(max_cycles=60), mp.policy_of(agents), 2, 40)
    frozen = run_episodes(mp.make_env(max_cycles=60), mp.policy_of(agents, "frozen"), 2, 40)
    np.testing.assert_array_equal(seen["steps"], frozen["steps"])
    np.testing.assert_array_equal(seen["closest"], frozen["closest"])
    with pytest.raises(ValueError, match="seen"):
        mp.policy_of(agents, teammates="hidden")


def test_compare_runs_the_hand_made_teams_without_the_swarms_base_controller_options():
    """A residual swarm's env options (base controller, correction scale) are the swarm's; the
    hand-made teams command the turn themselves, on the same starts as in an env without them."""
    residual = mp.initial_actors(mp.course_config(1), seed=0,
                                 env={"base_controller": "voronoi", "correction_scale": 0.5})
    plain = mp.initial_actors(mp.course_config(1), seed=0, env={})
    got = mp.compare(residual, 2, 123, baselines=("pure_pursuit",), frozen=False)
    ref = mp.compare(plain, 2, 123, baselines=("pure_pursuit",), frozen=False)
    assert got["pure_pursuit_steps"] == ref["pure_pursuit_steps"]
    assert got["pure_pursuit_capture_rate"] == ref["pure_pursuit_capture_rate"]


def test_the_residual_recipe_is_the_course_recipe_with_its_changes():
    """residual_config() is course_config() with γ 0.99, σ 0.15 → 0.05 over the same share of its
    budget and a penalty of 0.1 on the corrections, in the env where actions correct the Voronoi
    heuristic and the reward is the area."""
    assert mpr.NAME in RECIPES and mpr.NAME != mp.NAME
    base, res = mp.course_config(mpr.EPISODES).__dict__, mpr.residual_config().__dict__
    changed = {k for k in base if base[k] != res[k]}
    assert changed == {"gamma", "action_noise", "noise_final", "action_reg"}
    assert (res["gamma"], res["action_noise"], res["noise_final"]) == (0.99, 0.15, 0.05)
    assert res["action_reg"] == 0.1
    assert res["total_steps"] == mpr.EPISODES * mp.EPISODE_LENGTH
    env = mp.make_env(mpr.RESIDUAL_ENV)
    assert env.base_controller == "voronoi" and env.reward == "area" and env.correction_scale == 2.0
    assert mpr.residual_config(10, gamma=0.9).gamma == 0.9


def test_the_residual_record_on_fresh_starts_is_what_its_actors_do():
    """The residual swarm's second evaluation, on starts from FRESH_SEED that no choice looked at:
    its first episodes replay exactly, and its summary figures are those of its per-episode lists."""
    torch.set_num_threads(1)
    fresh = json.loads(mpr.RECORD.read_text())["fresh_starts"]
    assert fresh["seed"] == mpr.FRESH_SEED and fresh["episodes"] >= 200
    agents = mpr.load_actors()
    n = 6
    got = run_episodes(mp.make_env(agents.env_kwargs), mp.policy_of(agents), n, mpr.FRESH_SEED)
    assert got["steps"].tolist() == fresh["maddpg_steps"][:n]
    assert got["captured"].tolist() == fresh["maddpg_captured"][:n]
    pp = run_episodes(mp.make_env(), pure_pursuit_policy, n, mpr.FRESH_SEED)
    assert pp["steps"].tolist() == fresh["pure_pursuit_steps"][:n]
    for team in ("maddpg", "maddpg_frozen", *mp.BASELINES):
        steps, caught = np.array(fresh[f"{team}_steps"]), np.array(fresh[f"{team}_captured"]) > 0
        assert len(steps) == fresh["episodes"]
        assert fresh[f"{team}_capture_rate"] == pytest.approx(caught.mean())
        if caught.any():
            assert fresh[f"{team}_mean_capture_steps"] == pytest.approx(steps[caught].mean())


@pytest.mark.parametrize("seed", mpr.OTHER_SEEDS)
def test_the_residual_recipes_other_seeds_ship_with_their_actors_and_records(seed):
    """The same recipe from another training seed (lecture 06 reports it next to seed 0): its
    record was made by today's recipe from that seed, and its actors replay its first episodes."""
    torch.set_num_threads(1)
    pt, js = mpr.seed_files(seed)
    rec = json.loads(js.read_text())
    cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in mpr.residual_config().__dict__.items()}
    assert rec["seed"] == seed and rec["config"] == cfg and rec["env"] == mpr.RESIDUAL_ENV
    assert rec["command"] == f"rlcourse train {mpr.NAME} --seed {seed}"
    agents = mp.load_actors(pt, mpr.NAME)
    for figs, start in ((rec, rec["eval_seed"]), (rec["fresh_starts"], mpr.FRESH_SEED)):
        got = run_episodes(mp.make_env(agents.env_kwargs), mp.policy_of(agents), 4, start)
        assert got["steps"].tolist() == figs["maddpg_steps"][:4]
    assert mpr.seed_files(0) == (mpr.CHECKPOINT, mpr.RECORD)
    with pytest.raises(ValueError, match="no shipped run"):
        mpr.seed_files(7)
