"""Multi-agent position control (lecture 05): API, dynamics, eq. (21), penalty, batched twin."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from course_lib.envs.position_control import BatchedPositionControl, PositionControlEnv


def goal_seeking(p, g):
    """The naive controller: head straight for the goal at full speed (per axis, clipped)."""
    return np.clip((g - p) / 0.1, -1, 1)


@pytest.mark.parametrize("observation", ["partial", "full"])
@pytest.mark.parametrize("n_agents", [1, 2, 3])
def test_parallel_api(observation, n_agents):
    parallel_api_test(PositionControlEnv(n_agents=n_agents, observation=observation), num_cycles=200)


def test_agents_spaces_and_observations():
    env = PositionControlEnv(n_agents=3, observation="full")
    obs, infos = env.reset(seed=1)
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2"] == env.agents
    p = [env.p[i].copy() for i in range(3)]
    # own position first, then the others in increasing index
    np.testing.assert_allclose(obs["agent_1"], np.concatenate([p[1], p[0], p[2]]), atol=1e-6)
    np.testing.assert_allclose(obs["agent_2"], np.concatenate([p[2], p[0], p[1]]), atol=1e-6)
    np.testing.assert_allclose(env.state(), np.concatenate(p), atol=1e-6)
    assert env.observation_space("agent_0").shape == (6,) and env.state_space.shape == (6,)
    part = PositionControlEnv(n_agents=3)
    obs, _ = part.reset(seed=1)
    np.testing.assert_allclose(obs["agent_1"], p[1], atol=1e-6)    # eq. (19): s_i = p_i
    assert part.observation_space("agent_1").shape == (2,)
    assert set(infos["agent_0"]) >= {"success", "collision", "min_distance"}


def test_layout_paths_cross_and_goals_are_opposite():
    env = PositionControlEnv(n_agents=2, jitter=0.0)
    env.reset(seed=0)
    np.testing.assert_allclose(env.p[0], [-0.75, 0.0], atol=1e-12)     # left → right
    np.testing.assert_allclose(env.goals[0], [0.75, 0.0], atol=1e-12)
    np.testing.assert_allclose(env.p[1], [0.0, -0.75], atol=1e-12)     # bottom → top
    np.testing.assert_allclose(env.goals[1], [0.0, 0.75], atol=1e-12)


def test_reward_is_eq21_without_contact():
    env = PositionControlEnv(collision_penalty=3.0)
    env.reset(seed=2)
    u = {"agent_0": np.array([0.5, -1.0]), "agent_1": np.array([1.0, 0.25])}
    p0 = [env.p[0].copy(), env.p[1].copy()]
    _, r, *_ = env.step(u)
    for i, a in enumerate(env.possible_agents):
        p_new = p0[i] + 0.1 * u[a]                                      # eq. (20), dt = 0.1
        assert r[a] == pytest.approx(-np.hypot(*(env.goals[i] - p_new)))   # eq. (21)


@pytest.mark.parametrize("gap, touching", [(0.19, True), (0.21, False), (0.1999, True), (0.2001, False)])
def test_collision_penalty_applies_below_2r(gap, touching):
    env = PositionControlEnv(collision_penalty=2.5, radius=0.1)
    env.reset(seed=0)
    env.p = [np.array([0.0, 0.0]), np.array([gap, 0.0])]
    _, r, _, _, infos = env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    for i, a in enumerate(env.possible_agents):
        expected = -np.hypot(*(env.goals[i] - env.p[i])) - (2.5 if touching else 0.0)
        assert r[a] == pytest.approx(expected)
    assert infos["agent_0"]["collision"] is touching
    assert infos["agent_0"]["min_distance"] == pytest.approx(gap)


def test_penalty_only_for_the_agents_that_touch():
    env = PositionControlEnv(n_agents=3, collision_penalty=1.0, radius=0.1)
    env.reset(seed=0)
    env.p = [np.array([0.0, 0.0]), np.array([0.15, 0.0]), np.array([-0.6, -0.6])]
    _, r, *_ = env.step(dict.fromkeys(env.possible_agents, np.zeros(2)))
    dist = [np.hypot(*(env.goals[i] - env.p[i])) for i in range(3)]
    assert r["agent_0"] == pytest.approx(-dist[0] - 1.0)
    assert r["agent_1"] == pytest.approx(-dist[1] - 1.0)
    assert r["agent_2"] == pytest.approx(-dist[2])


def test_fixed_length_clipping_and_success():
    env = PositionControlEnv(max_steps=7)
    env.reset(seed=0)
    for t in range(7):
        _, _, term, trunc, _ = env.step({"agent_0": np.array([5.0, 0.0]), "agent_1": np.zeros(2)})
        assert not any(term.values()) and all(trunc.values()) == (t == 6)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    x0 = env.p[0][0]
    env.step({"agent_0": np.array([5.0, -0.0]), "agent_1": np.zeros(2)})
    assert env.p[0][0] == pytest.approx(x0 + 0.1)            # clipped to u = 1: moves dt
    env.p = [env.goals[0] + 0.05, env.goals[1].copy()]
    *_, infos = env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    assert infos["agent_1"]["success"] is True                 # both within the 0.1 tolerance
    env.p = [env.goals[0] + 0.2, env.goals[1].copy()]
    *_, infos = env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    assert infos["agent_1"]["success"] is False


def test_straight_paths_collide_and_reach_the_goals():
    """The layout makes collisions a real risk: the naive controller reaches the goals but collides."""
    env = BatchedPositionControl(200, collision_penalty=1.0)
    env.reset(seed=0)
    for _ in range(env.max_steps):
        _, _, _, trunc, infos = env.step(goal_seeking(env.positions, env.goals))
    assert trunc.all()
    assert infos["success"].mean() == 1.0
    assert 0.4 < infos["collision"].mean() < 1.0


@pytest.mark.parametrize("observation", ["partial", "full"])
def test_batched_agrees_with_single_step_by_step(observation):
    n_envs, kw = 3, dict(n_agents=3, observation=observation, collision_penalty=0.7, max_steps=20)
    batched = BatchedPositionControl(n_envs, **kw)
    singles = [PositionControlEnv(**kw) for _ in range(n_envs)]
    obs_b = batched.reset(seed=11)
    obs_s = [env.reset(seed=11 + k)[0] for k, env in enumerate(singles)]
    rng = np.random.default_rng(0)
    for _ in range(50):                        # 2.5 episodes: crosses the auto-reset twice
        for k, env in enumerate(singles):
            np.testing.assert_allclose(obs_b[k], np.stack([obs_s[k][a] for a in env.possible_agents]),
                                       atol=1e-6)
        np.testing.assert_allclose(batched.state(), np.stack([e.state() for e in singles]), atol=1e-6)
        a = rng.uniform(-1.3, 1.3, (n_envs, 3, 2))
        obs_b, r_b, term_b, trunc_b, info_b = batched.step(a)
        for k, env in enumerate(singles):
            o, r, term, trunc, info = env.step({ag: a[k, i] for i, ag in enumerate(env.possible_agents)})
            np.testing.assert_allclose(r_b[k], [r[ag] for ag in env.possible_agents], atol=1e-5)
            np.testing.assert_allclose(info_b["final_obs"][k], np.stack([o[ag] for ag in o]), atol=1e-6)
            assert term_b[k] == term["agent_0"] and trunc_b[k] == trunc["agent_0"]
            for key in ("success", "collision", "n_collision_steps"):
                assert info_b[key][k] == info["agent_0"][key], key
            assert info_b["min_distance"][k] == pytest.approx(info["agent_0"]["min_distance"])
            assert info_b["goal_distance"][k] == pytest.approx(info["agent_0"]["goal_distance"])
            if trunc["agent_0"]:
                o, _ = env.reset()
            obs_s[k] = o


def test_render_and_read_only_views():
    env = PositionControlEnv(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (240, 240, 3) and img.dtype == np.uint8 and (img != 250).any()
    b = BatchedPositionControl(2)
    b.reset(seed=0)
    with pytest.raises(ValueError):
        b.positions[0, 0, 0] = 1.0


@pytest.mark.parametrize("kwargs, match", [
    ({"observation": "global"}, "observation"),
    ({"collision_penalty": -1.0}, "collision_penalty"),
    ({"collision_penalty": "big"}, "collision_penalty"),
    ({"n_agents": 0}, "n_agents"),
    ({"n_agents": 2.5}, "n_agents"),
    ({"radius": 0.0}, "radius"),
    ({"max_steps": 0}, "max_steps"),
    ({"n_agents": 12}, "do not fit"),
    ({"render_mode": "human"}, "render_mode"),
])
def test_bad_options_are_named(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        PositionControlEnv(**kwargs)
    if "render_mode" not in kwargs:
        with pytest.raises((ValueError, TypeError), match=match):
            BatchedPositionControl(2, **kwargs)


def test_bad_actions_are_named():
    env = PositionControlEnv()
    env.reset(seed=0)
    ok = np.zeros(2)
    with pytest.raises(ValueError, match="agent_1.*shape"):
        env.step({"agent_0": ok, "agent_1": np.zeros(3)})
    with pytest.raises(ValueError, match="agent_0.*NaN"):
        env.step({"agent_0": np.array([np.nan, 0.0]), "agent_1": ok})
    with pytest.raises(ValueError, match="missing \\['agent_1'\\]"):
        env.step({"agent_0": ok})
    with pytest.raises(TypeError, match="dict"):
        env.step([ok, ok])
    b = BatchedPositionControl(4)
    with pytest.raises(RuntimeError, match="reset"):
        b.step(np.zeros((4, 2, 2)))
    b.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(n_envs, n_agents, 2\) = \(4, 2, 2\)"):
        b.step(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        b.step(np.full((4, 2, 2), np.nan))
    with pytest.raises(ValueError, match="n_envs"):
        BatchedPositionControl(0)


def test_student_functions_plug_in_and_both_envs_agree():
    """Exercise 5-2: penalty_fn / observation_fn replace the built-ins in both envs."""
    def soft_penalty(d, r, c):                      # a graded penalty, stronger the deeper the overlap
        return c * max(0.0, 2 * r - d) / (2 * r)

    def relative_obs(P, i):
        return np.concatenate([P[i], *[P[j] - P[i] for j in range(len(P)) if j != i]])

    kw = dict(n_agents=3, observation="full", collision_penalty=4.0, max_steps=30,
              penalty_fn=soft_penalty, observation_fn=relative_obs)
    single, batched = PositionControlEnv(**kw), BatchedPositionControl(1, **kw)
    obs, _ = single.reset(seed=3)
    obs_b = batched.reset(seed=3)
    P0 = np.array(single.p)
    np.testing.assert_allclose(obs["agent_2"], relative_obs(P0, 2), atol=1e-6)
    saw_partial_penalty = False
    for _ in range(30):
        P = np.array(single.p)
        a = np.clip((np.array(single.goals) - P) / 0.1, -1, 1)   # straight at the goals: they meet
        o, r, *_ = single.step({ag: a[i] for i, ag in enumerate(single.possible_agents)})
        obs_b, r_b, *_ = batched.step(a[None])
        P = np.array(single.p)
        for i, ag in enumerate(single.possible_agents):
            d = [np.hypot(*(P[i] - P[j])) for j in range(3) if j != i]
            col = max(soft_penalty(x, 0.1, 4.0) for x in d)
            assert r[ag] == pytest.approx(-np.hypot(*(single.goals[i] - P[i])) - col)
            saw_partial_penalty |= 0 < col < 4.0
        np.testing.assert_allclose(r_b[0], [r[ag] for ag in single.possible_agents], atol=1e-5)
    assert saw_partial_penalty


def test_bad_student_functions_are_named():
    with pytest.raises(TypeError, match="penalty_fn.*returned 'big'"):
        PositionControlEnv(penalty_fn=lambda d, r, c: "big").reset(seed=0)
    b = BatchedPositionControl(2, penalty_fn=lambda d, r, c: None)
    b.reset(seed=0)
    with pytest.raises(TypeError, match="penalty_fn.*returned None"):
        b.step(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="observation_fn.*shape"):
        PositionControlEnv(observation="full", observation_fn=lambda P, i: P[i]).reset(seed=0)
    with pytest.raises(ValueError, match="observation_fn.*shape"):
        BatchedPositionControl(2, observation="full", observation_fn=lambda P, i: P[i]).reset(seed=0)
    with pytest.raises(TypeError, match="penalty_fn"):
        PositionControlEnv(penalty_fn=3.0)
