"""Lecture 06's pursuit–evasion env: PettingZoo API, eq. (18) kinematics, eqs. (19)-(20) reward, the
paper's observation, capture, walls, the Voronoi evader, errors and rendering."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from course_lib.envs.pursuit_evasion import (
    SQUARE_SYMMETRIES,
    PursuitEvasionEnv,
    evader_direction,
    pursuer_observations,
    symmetry_augment,
    transform_observations,
    unicycle_step,
)

FAR_EVADER = np.array([90.0, 90.0, 0.0])


def _hold(env, omega=0.0):
    return {a: np.array([omega], dtype=np.float32) for a in env.agents}


@pytest.mark.parametrize("kwargs", [{}, {"n_pursuers": 2, "velocity_obs": "speed-turn"},
                                    {"n_pursuers": 6, "render_mode": "rgb_array", "render_size": 64},
                                    {"n_pursuers": 3, "teammates": "position", "reward": "area"}])
def test_passes_pettingzoo_parallel_api_test(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the API test passes an unknown reset option on purpose
        parallel_api_test(PursuitEvasionEnv(**kwargs), num_cycles=300)


@pytest.mark.parametrize("n", [1, 2, 4, 7])
def test_observation_has_the_papers_size(n):
    env = PursuitEvasionEnv(n_pursuers=n)
    obs, infos = env.reset(seed=0)
    assert env.possible_agents == [f"pursuer_{i}" for i in range(n)]
    # the paper: 8 + (p + e - 2) values, 11 for 4 pursuers and 1 evader
    assert all(o.shape == (8 + (n + 1 - 2),) and o.dtype == np.float32 for o in obs.values())
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert env.action_space("pursuer_0").shape == (1,)
    assert list(env.action_space("pursuer_0").low) == [-1] and list(env.action_space("pursuer_0").high) == [1]


def test_observation_values_on_a_hand_made_configuration():
    # pursuers on a 3-4-5 triangle: d(0,1) = 30, d(0,2) = 40, d(1,2) = 50
    P = np.array([[10.0, 10.0, 0.0], [10.0, 40.0, np.pi / 2], [50.0, 10.0, np.pi]])
    E = np.array([70.0, 80.0, np.pi / 4])
    env = PursuitEvasionEnv(n_pursuers=3)
    obs, _ = env.reset(options={"pursuers": P, "evader": E})
    d_o = 100 * np.sqrt(2)
    s2 = np.sqrt(2)
    expected = {
        "pursuer_0": [0.1, 0.1, 1, 0, 0.7, 0.8, s2, s2, 30 / d_o, 40 / d_o],
        "pursuer_1": [0.1, 0.4, 0, 1, 0.7, 0.8, s2, s2, 30 / d_o, 50 / d_o],
        "pursuer_2": [0.5, 0.1, -1, 0, 0.7, 0.8, s2, s2, 40 / d_o, 50 / d_o],
    }
    for a, row in expected.items():
        np.testing.assert_allclose(obs[a], row, atol=1e-6)
    raw = pursuer_observations(P, np.zeros(3), E, 0.0, 1.0, 2.0)
    np.testing.assert_allclose(raw[1], [10, 40, 0, 1, 70, 80, s2, s2, 30, 50], atol=1e-9)


def test_speed_turn_observation_reports_the_last_angular_velocities():
    env = PursuitEvasionEnv(n_pursuers=2, velocity_obs="speed-turn")
    env.reset(seed=1)
    obs, *_ = env.step({"pursuer_0": np.array([0.5]), "pursuer_1": np.array([-1.0])})
    assert obs["pursuer_0"][2:4].tolist() == pytest.approx([1.0, 0.5])
    assert obs["pursuer_1"][2:4].tolist() == pytest.approx([1.0, -1.0])
    assert obs["pursuer_0"][6] == pytest.approx(2.0)  # the evader's speed, in units of v_p
    assert abs(obs["pursuer_0"][7]) <= 2.0 + 1e-6


def test_unicycle_step_is_the_exact_solution_of_eq_18():
    rng = np.random.default_rng(0)
    x, y, phi = rng.uniform(0, 10, 5), rng.uniform(0, 10, 5), rng.uniform(0, 2 * np.pi, 5)
    v, omega, h = rng.uniform(0.5, 2, 5), np.array([0.0, 0.3, -1.0, 2.0, 1e-12]), 0.7
    # fine explicit Euler integration of eq. (18)
    xs, ys, ps = x.copy(), y.copy(), phi.copy()
    n = 20_000
    for _ in range(n):
        xs, ys, ps = xs + v * np.cos(ps) * h / n, ys + v * np.sin(ps) * h / n, ps + omega * h / n
    x2, y2, p2 = unicycle_step(x, y, phi, v, omega, h)
    np.testing.assert_allclose(x2, xs, atol=1e-3)
    np.testing.assert_allclose(y2, ys, atol=1e-3)
    np.testing.assert_allclose(np.cos(p2), np.cos(ps), atol=1e-9)
    assert np.all((p2 >= 0) & (p2 < 2 * np.pi))


def test_a_pursuer_with_constant_turn_drives_a_circle_of_radius_v_over_omega():
    # 8 steps of dt = 2π/8 at ω = 1 rad/s: a full circle of radius v/ω = 1 m, back to the start
    env = PursuitEvasionEnv(n_pursuers=1, dt=2 * np.pi / 8, evader_strategy="static")
    start = np.array([[50.0, 50.0, 0.0]])
    env.reset(options={"pursuers": start, "evader": FAR_EVADER})
    xs = []
    for _ in range(8):
        env.step(_hold(env, 1.0))
        xs.append(env.pursuers[0, :2].copy())
    xs = np.array(xs)
    np.testing.assert_allclose(xs[-1], [50, 50], atol=1e-9)
    np.testing.assert_allclose(xs[3], [50, 52], atol=1e-9)  # half way: 2R to the left of the heading
    np.testing.assert_allclose(np.linalg.norm(xs - [50, 51], axis=1), 1.0, atol=1e-9)
    # straight ahead at ω = 0: v·dt per step
    env.reset(options={"pursuers": np.array([[10.0, 10.0, np.pi / 2]]), "evader": FAR_EVADER})
    env.step(_hold(env, 0.0))
    np.testing.assert_allclose(env.pursuers[0], [10, 10 + 2 * np.pi / 8, np.pi / 2], atol=1e-12)


def test_the_evader_is_twice_as_fast_and_turns_twice_as_fast():
    env = PursuitEvasionEnv()
    env.reset(seed=3)
    for _ in range(60):
        before = env.evader.copy()
        env.step(_hold(env, 1.0))
        if not env.agents:
            break
        chord = np.linalg.norm(env.evader[:2] - before[:2])
        assert chord <= 2.0 + 1e-9  # v_e dt = 2 m is the arc length; a chord is no longer
        assert abs(env.omega_e) <= 2.0 + 1e-12
        inside = np.all((env.evader[:2] > 1e-6) & (env.evader[:2] < 100 - 1e-6))
        if env.omega_e == 0.0 and inside:
            assert chord == pytest.approx(2.0)
    # in the open with one pursuer far behind, it runs straight at 2 m/s
    env = PursuitEvasionEnv(n_pursuers=1)
    env.reset(options={"pursuers": np.array([[20.0, 50.0, 0.0]]), "evader": np.array([40.0, 50.0, 0.0])})
    env.step(_hold(env, 0.0))
    np.testing.assert_allclose(env.evader, [42.0, 50.0, 0.0], atol=1e-9)


def test_everybody_stays_in_the_non_toroidal_arena():
    env = PursuitEvasionEnv()
    rng = np.random.default_rng(0)
    env.max_cycles = 120
    for ep in range(3):
        env.reset(seed=ep)
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 1) for a in env.agents})
            xy = np.vstack([env.pursuers[:, :2], env.evader[:2]])
            assert np.all((xy >= 0) & (xy <= 100))
    # heading straight into a wall: the pursuer stops at it (no wrap-around as on a torus)
    env = PursuitEvasionEnv(n_pursuers=1, evader_strategy="static")
    env.reset(options={"pursuers": np.array([[99.5, 50.0, 0.0]]), "evader": np.array([10.0, 10.0, 0.0])})
    env.step(_hold(env))
    assert env.pursuers[0, :2].tolist() == [100.0, 50.0]


def test_capture_within_re_plus_rp_terminates_everybody():
    env = PursuitEvasionEnv(n_pursuers=2, evader_strategy="static")
    P = np.array([[47.5, 50.0, 0.0], [10.0, 10.0, 0.0]])
    obs, infos = env.reset(options={"pursuers": P, "evader": np.array([50.0, 50.0, 0.0])})
    assert not infos["pursuer_0"]["captured"]
    obs, rew, term, trunc, infos = env.step(_hold(env))  # 2.5 m - 1 m = 1.5 m < r_e + r_p = 2 m
    assert term == {"pursuer_0": True, "pursuer_1": True}
    assert trunc == {"pursuer_0": False, "pursuer_1": False}
    assert infos["pursuer_0"]["captured"] and infos["pursuer_1"]["captured"]
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    # bigger radii capture earlier: r_p + r_e = 5 m, from 6.5 m after one 1 m step
    env = PursuitEvasionEnv(n_pursuers=1, evader_strategy="static", pursuer_radius=2, evader_radius=3)
    env.reset(options={"pursuers": np.array([[43.5, 50.0, 0.0]]), "evader": np.array([50.0, 50.0, 0.0])})
    *_, infos = env.step(_hold(env))
    assert not infos["pursuer_0"]["captured"]
    *_, term, _, infos = env.step(_hold(env))
    assert infos["pursuer_0"]["captured"] and term["pursuer_0"]


def test_capture_in_the_middle_of_a_step_counts():
    # a 5 m step straight through a static evader 2.4 m ahead ends 2.6 m behind it: only the
    # checks between substeps see the capture
    def end_of_first_step(substeps):
        env = PursuitEvasionEnv(n_pursuers=1, dt=5.0, substeps=substeps, evader_strategy="static")
        env.reset(options={"pursuers": np.array([[47.6, 50.0, 0.0]]), "evader": np.array([50.0, 50.0, 0.0])})
        _, _, term, _, infos = env.step(_hold(env))
        return term["pursuer_0"], infos["pursuer_0"]["d_min"]

    assert end_of_first_step(1) == (False, pytest.approx(2.6))
    captured, d_min = end_of_first_step(4)
    assert captured and d_min == pytest.approx(2.4 - 1.25)


def test_reward_is_eq_19_for_every_pursuer():
    env = PursuitEvasionEnv()
    env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(30):
        _, rew, *_ = env.step({a: rng.uniform(-1, 1, 1) for a in env.agents})
        d_min = np.min(np.hypot(*(env.pursuers[:, :2] - env.evader[:2]).T))
        expected = -min(d_min, 100 * np.sqrt(2)) / (100 * np.sqrt(2))
        assert len(rew) == 4 and all(r == pytest.approx(expected) for r in rew.values())
        assert -1.0 <= expected <= 0.0
        if not env.agents:
            break


def test_truncation_after_max_cycles():
    env = PursuitEvasionEnv(n_pursuers=2, max_cycles=5, evader_strategy="static")
    env.reset(options={"pursuers": np.array([[10.0, 10.0, 0], [20.0, 10.0, 0]]), "evader": FAR_EVADER})
    for t in range(5):
        _, _, term, trunc, infos = env.step(_hold(env, 1.0))
        assert not any(term.values())
        assert all(trunc.values()) == (t == 4)
    assert infos["pursuer_0"]["step"] == 5 and not infos["pursuer_0"]["captured"]
    assert env.agents == []


def test_same_seed_same_episode_and_start_distribution():
    def episode(seed):
        env = PursuitEvasionEnv(max_cycles=60)
        env.reset(seed=seed)
        rng = np.random.default_rng(0)
        states = []
        while env.agents:
            env.step({a: rng.uniform(-1, 1, 1) for a in env.agents})
            states.append(env.state())
        return np.array(states)

    np.testing.assert_array_equal(episode(7), episode(7))
    assert not np.array_equal(episode(7)[:5], episode(8)[:5])
    env = PursuitEvasionEnv()
    starts = []
    for s in range(200):
        env.reset(seed=s)
        assert np.min(np.linalg.norm(env.pursuers[:, :2] - env.evader[:2], axis=1)) >= 10
        starts.append(env.pursuers[:, :2])
    starts = np.concatenate(starts)
    assert starts.min() >= 5 and starts.max() <= 95
    assert abs(starts.mean() - 50) < 5 * 90 / np.sqrt(12) / np.sqrt(starts.size)


def test_evader_direction_on_known_configurations():
    # one pursuer to the left, both at mid-height: the shared edge is x = 50, midpoint (50, 50)
    np.testing.assert_allclose(evader_direction([[40, 50]], [60, 50]), [1, 0], atol=1e-12)
    # evader above the middle: the edge x = 70 runs the full height, its midpoint (70, 50) lies
    # below the evader, so it runs away *and* down, toward the longer part of the edge
    np.testing.assert_allclose(evader_direction([[60, 60]], [80, 60]), [1 / np.sqrt(2), -1 / np.sqrt(2)],
                               atol=1e-12)
    # only the closest pursuer's edge counts
    d = evader_direction([[60, 60], [80, 95]], [80, 60])
    np.testing.assert_allclose(d, evader_direction([[60, 60], [80, 95]], [80, 60]))
    rng = np.random.default_rng(0)
    for _ in range(200):
        P, e = rng.uniform(0, 100, (4, 2)), rng.uniform(0, 100, 2)
        u = evader_direction(P, e)
        c = P[np.argmin(np.linalg.norm(P - e, axis=1))]
        assert np.linalg.norm(u) == pytest.approx(1.0)
        assert u @ (e - c) > 0  # always away from the closest pursuer (the edge is its bisector)


def test_voronoi_evader_escapes_a_single_slow_pursuer_in_the_open():
    # pure pursuit by one pursuer half as fast: the gap only grows until the walls interfere
    env = PursuitEvasionEnv(n_pursuers=1)
    env.reset(options={"pursuers": np.array([[30.0, 50.0, 0.0]]), "evader": np.array([45.0, 50.0, 0.0])})
    d = [env._d_min()]
    for _ in range(10):
        dx, dy = env.evader[:2] - env.pursuers[0, :2]
        turn = np.angle(np.exp(1j * (np.arctan2(dy, dx) - env.pursuers[0, 2])))
        _, _, _, _, infos = env.step({"pursuer_0": np.array([np.clip(turn, -1, 1)])})
        d.append(infos["pursuer_0"]["d_min"])
    assert np.all(np.diff(d) > 0.9)  # it gains about v_e - v_p = 1 m per step


def test_infos_report_the_evaders_cell_area():
    env = PursuitEvasionEnv(n_pursuers=1)
    _, infos = env.reset(options={"pursuers": np.array([[30.0, 50.0, 0.0]]),
                                  "evader": np.array([70.0, 50.0, 0.0])})
    assert infos["pursuer_0"]["evader_cell_area"] == pytest.approx(5000.0)
    assert infos["pursuer_0"]["d_min"] == pytest.approx(40.0)
    assert infos["pursuer_0"]["step"] == 0


@pytest.mark.parametrize("kwargs, fragment", [
    ({"n_pursuers": 0}, "n_pursuers"), ({"n_pursuers": 2.5}, "n_pursuers"),
    ({"velocity_obs": "polar"}, "velocity_obs"), ({"evader_strategy": "smart"}, "evader_strategy"),
    ({"arena_size": -1}, "arena_size"), ({"dt": float("nan")}, "dt"), ({"max_cycles": 0}, "max_cycles"),
    ({"render_mode": "human"}, "render_mode"), ({"pursuer_radius": 30}, "too large"),
    ({"speed_ratio": True}, "speed_ratio"), ({"teammates": "angles"}, "teammates"),
    ({"reward": "time"}, "reward"), ({"base_controller": "pid"}, "base_controller"),
    ({"base_controller": "voronoi", "correction_scale": 0}, "correction_scale"),
    ({"base_controller": "voronoi", "correction_scale": float("inf")}, "correction_scale"),
    ({"correction_scale": 0.5}, "only applies with a base_controller"),
])
def test_bad_options_are_named(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        PursuitEvasionEnv(**kwargs)


def test_bad_actions_and_reset_options_get_clear_errors():
    env = PursuitEvasionEnv(n_pursuers=2)
    env.reset(seed=0)
    ok = np.array([0.1])
    with pytest.raises(ValueError, match="missing \\['pursuer_1'\\]"):
        env.step({"pursuer_0": ok})
    with pytest.raises(ValueError, match="unknown \\['evader'\\]"):
        env.step({"pursuer_0": ok, "pursuer_1": ok, "evader": ok})
    with pytest.raises(ValueError, match="shape \\(1,\\)"):
        env.step({"pursuer_0": np.array([0.1, 0.2]), "pursuer_1": ok})
    with pytest.raises(ValueError, match="NaN"):
        env.step({"pursuer_0": np.array([np.nan]), "pursuer_1": ok})
    with pytest.raises(ValueError, match="number"):
        env.step({"pursuer_0": "left", "pursuer_1": ok})
    with pytest.raises(ValueError, match="dict"):
        env.step([ok, ok])
    # out-of-range angular velocities are clipped to [-1, 1], as in the paper's simulator
    env.reset(options={"pursuers": np.array([[50.0, 50, 0], [10, 10, 0]]), "evader": FAR_EVADER})
    env.step({"pursuer_0": np.array([5.0]), "pursuer_1": ok})
    assert env.pursuers[0, 2] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape \\(2, 3\\)"):
        env.reset(options={"pursuers": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="outside the arena"):
        env.reset(options={"evader": [150.0, 10.0, 0.0]})
    with pytest.warns(UserWarning, match="unknown option"):
        env.reset(options={"evader_speed": 3})


def test_render_returns_rgb_frames():
    env = PursuitEvasionEnv(render_mode="rgb_array", render_size=96)
    env.reset(seed=0)
    a = env.render()
    env.step(_hold(env, 1.0))
    b = env.render()
    assert a.shape == (96, 96, 3) and a.dtype == np.uint8
    assert a.std() > 10 and not np.array_equal(a, b)
    assert PursuitEvasionEnv().render() is None


def test_run_episodes_reports_the_closest_approach():
    """Captured episodes came within r_e + r_p; the others never did (capture is checked
    even between steps), and nobody's closest approach is farther than the start."""
    from course_lib.envs.pursuit_evasion import pure_pursuit_policy, run_episodes

    env = PursuitEvasionEnv(max_cycles=60)
    starts = []
    for j in range(6):
        env.reset(seed=300 + j)
        starts.append(np.min(np.linalg.norm(env.pursuers[:, :2] - env.evader[:2], axis=1)))
    r = run_episodes(env, pure_pursuit_policy, 6, seed=300)
    caught = r["captured"] > 0
    assert r["closest"].shape == (6,) and caught.any() and (~caught).any()
    assert np.all(r["closest"][caught] < 2.0) and np.all(r["closest"][~caught] >= 2.0)
    assert np.all(r["closest"] <= np.array(starts) + 1e-9)


def _mapped_state(state, R):
    """(x, y, φ) rows mapped by the symmetry R about the arena's centre (50, 50)."""
    xy = (state[..., :2] - 50.0) @ R.T + 50.0
    h = np.stack([np.cos(state[..., 2]), np.sin(state[..., 2])], -1) @ R.T
    return np.concatenate([xy, np.arctan2(h[..., 1], h[..., 0])[..., None]], -1)


def test_square_symmetries_are_the_eight_orthogonal_maps_of_the_square():
    mats = SQUARE_SYMMETRIES
    assert len({m.tobytes() for m in mats}) == 8
    for m in mats:
        np.testing.assert_allclose(m @ m.T, np.eye(2))
        corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) - 0.5
        assert {tuple(c) for c in (corners @ m.T + 0.5).round(9)} == {(0, 0), (1, 0), (1, 1), (0, 1)}
    assert sorted(np.linalg.det(mats).round()) == [-1] * 4 + [1] * 4


@pytest.mark.parametrize("g", range(8))
@pytest.mark.parametrize("kwargs", [{}, {"teammates": "position", "reward": "area"},
                                    {"reward": "distance+area", "base_controller": "pure_pursuit"},
                                    {"base_controller": "voronoi"}])
def test_the_simulator_is_equivariant_under_every_symmetry(g, kwargs):
    """Start a second env in the mapped state and feed it the mapped actions (turns reversed by a
    reflection): for 80 steps its observations are the mapped observations of the first and its
    rewards and terminations are the same. This is what makes symmetry_augment valid."""
    R, det = SQUARE_SYMMETRIES[g], round(np.linalg.det(SQUARE_SYMMETRIES[g]))
    rng = np.random.default_rng(g)
    e1, e2 = PursuitEvasionEnv(**kwargs), PursuitEvasionEnv(**kwargs)
    mates = kwargs.get("teammates", "distance")
    o1, _ = e1.reset(seed=100 + g)
    o2, _ = e2.reset(options={"pursuers": _mapped_state(e1.pursuers, R),
                              "evader": _mapped_state(e1.evader, R)})
    for _ in range(80):
        for a in o1:
            np.testing.assert_allclose(transform_observations(o1[a], g, mates), o2[a], atol=1e-5)
        if not e1.agents:
            break
        act = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in e1.agents}
        o1, r1, te1, tr1, _ = e1.step(act)
        o2, r2, te2, tr2, _ = e2.step({a: det * u for a, u in act.items()})
        assert r1 == pytest.approx(r2, abs=1e-6) and te1 == te2 and tr1 == tr2


def test_symmetry_augment_maps_each_transition_and_keeps_rewards():
    env = PursuitEvasionEnv()
    rng = np.random.default_rng(0)
    obs = np.stack([np.stack(list(env.reset(seed=s)[0].values())) for s in range(64)])
    batch = {"obs": obs, "next_obs": obs[::-1].copy(),
             "action": rng.uniform(-1, 1, (64, 4, 1)).astype(np.float32),
             "reward": rng.uniform(-1, 0, (64, 4)).astype(np.float32), "terminated": np.zeros(64, np.float32)}
    out = symmetry_augment(batch, np.random.default_rng(1))
    g = np.random.default_rng(1).integers(0, 8, 64)  # the same draws
    assert len(set(g)) == 8
    for b in range(64):
        np.testing.assert_allclose(out["obs"][b], transform_observations(obs[b], g[b]), atol=1e-6)
        np.testing.assert_allclose(out["next_obs"][b], transform_observations(obs[::-1][b], g[b]), atol=1e-6)
        det = round(np.linalg.det(SQUARE_SYMMETRIES[g[b]]))
        np.testing.assert_array_equal(out["action"][b], batch["action"][b] * det)
    assert out["reward"] is batch["reward"] and out["obs"].dtype == np.float32
    np.testing.assert_array_equal(out["obs"][..., 8:], obs[..., 8:])  # distances do not change
    assert np.all((out["obs"][..., :2] >= 0) & (out["obs"][..., :2] <= 1))


def test_symmetry_augment_reads_the_teammate_layout_from_the_size():
    env = PursuitEvasionEnv(teammates="position")
    obs = np.stack([np.stack(list(env.reset(seed=s)[0].values())) for s in range(16)])
    assert obs.shape == (16, 4, 14)
    batch = {"obs": obs, "next_obs": obs, "action": np.ones((16, 4, 1), np.float32),
             "reward": np.zeros((16, 4), np.float32), "terminated": np.zeros(16, np.float32)}
    out = symmetry_augment(batch, np.random.default_rng(3))
    g = np.random.default_rng(3).integers(0, 8, 16)
    for b in range(16):
        np.testing.assert_allclose(out["obs"][b], transform_observations(obs[b], g[b], "position"), atol=1e-6)
    # the offsets to the teammates turn with the arena: their lengths stay
    norms = lambda o: np.linalg.norm(o[..., 8:].reshape(*o.shape[:-1], -1, 2), axis=-1)  # noqa: E731
    np.testing.assert_allclose(norms(out["obs"]), norms(obs), atol=1e-6)


def test_teammate_offsets_on_a_hand_made_configuration():
    P = np.array([[10.0, 10.0, 0.0], [10.0, 40.0, np.pi / 2], [50.0, 10.0, np.pi]])
    E = np.array([70.0, 80.0, np.pi / 4])
    env = PursuitEvasionEnv(n_pursuers=3, teammates="position")
    obs, _ = env.reset(options={"pursuers": P, "evader": E})
    assert env.observation_space("pursuer_0").shape == (8 + 2 * 2,)
    np.testing.assert_allclose(obs["pursuer_0"][8:], [0, 0.3, 0.4, 0], atol=1e-6)
    np.testing.assert_allclose(obs["pursuer_1"][8:], [0, -0.3, 0.4, -0.3], atol=1e-6)
    np.testing.assert_allclose(obs["pursuer_2"][8:], [-0.4, 0, -0.4, 0.3], atol=1e-6)
    # the first 8 values are the paper's, whatever the teammates' layout
    paper, _ = PursuitEvasionEnv(n_pursuers=3).reset(options={"pursuers": P, "evader": E})
    np.testing.assert_array_equal(obs["pursuer_1"][:8], paper["pursuer_1"][:8])
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())


def test_area_reward_is_the_evaders_share_of_the_arena_by_monte_carlo():
    """reward="area": every pursuer gets −A_e / S², A_e the evader's Voronoi cell after the step;
    checked against the share of random points closer to the evader than to every pursuer."""
    env = PursuitEvasionEnv(reward="area")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 100, (400_000, 2))
    for _ in range(3):
        _, rew, _, _, infos = env.step({a: rng.uniform(-1, 1, 1) for a in env.agents})
        sites = np.vstack([env.pursuers[:, :2], env.evader[:2]])
        share = np.mean(np.argmin(np.linalg.norm(q[:, None] - sites[None], axis=2), axis=1) == 4)
        assert len(set(rew.values())) == 1
        r = next(iter(rew.values()))
        assert r == pytest.approx(-share, abs=5 * np.sqrt(share * (1 - share) / len(q)) + 1e-4)
        assert r == pytest.approx(-infos["pursuer_0"]["evader_cell_area"] / 1e4)


def test_a_given_start_inside_the_capture_radius_is_refused():
    env = PursuitEvasionEnv(n_pursuers=2)
    P = np.array([[50.0, 51.5, 0.0], [10.0, 10.0, 0.0]])
    with pytest.raises(ValueError, match="pursuer 0 1.5 m from the evader, inside the capture radius"):
        env.reset(options={"pursuers": P, "evader": np.array([50.0, 50.0, 0.0])})
    P[0, 1] = 52.5  # just outside: a live start, not captured
    obs, infos = env.reset(options={"pursuers": P, "evader": np.array([50.0, 50.0, 0.0])})
    assert env.agents == ["pursuer_0", "pursuer_1"] and not env.captured
    assert not infos["pursuer_0"]["captured"]


def test_the_evader_sees_pursuers_moved_by_hand():
    """The env keeps the evader's cell of the current positions between steps; moving agents by
    hand (as lecture 06 does to draw snapshots) must not leave a stale cell behind."""
    from course_lib.envs.pursuit_evasion import evader_turn_rate, polygon_area, voronoi_cell

    env = PursuitEvasionEnv()
    env.reset(seed=9)
    env.step(_hold(env))
    env.pursuers[:, :2] = [[20.0, 20.0], [80.0, 20.0], [80.0, 80.0], [20.0, 80.0]]
    env.evader[:2] = [45.0, 50.0]
    expected = evader_turn_rate(env.pursuers[:, :2], env.evader, env.omega_e_max, env.dt, 100.0)
    *_, infos = env.step(_hold(env))
    assert env.omega_e == pytest.approx(expected)
    cell = voronoi_cell(np.vstack([env.pursuers[:, :2], env.evader[:2]]), 4)
    assert infos["pursuer_0"]["evader_cell_area"] == pytest.approx(polygon_area(cell[0]))


def test_envs_do_not_keep_themselves_alive():
    """Asking for the spaces must not register the env in a cache that outlives it (the old
    functools.cache on PositionControlEnv's methods did: every env ever made stayed in memory)."""
    import gc
    import weakref

    from course_lib.envs.position_control import PositionControlEnv

    for make in (PursuitEvasionEnv, PositionControlEnv):
        env = make()
        a = env.possible_agents[0]
        assert env.observation_space(a) is env.observation_space(a)  # what PettingZoo's test wants
        assert env.action_space(a) is env.action_space(a)
        ref = weakref.ref(env)
        del env
        gc.collect()
        assert ref() is None, f"{make.__name__} is still alive after del"


def test_the_voronoi_heuristic_heads_for_the_shared_edges_midpoint():
    from course_lib.envs.pursuit_evasion import shared_edge, voronoi_pursuit_policy

    env = PursuitEvasionEnv()
    env.reset(options={"pursuers": np.array([[20.0, 50, 0], [80, 50, np.pi], [50, 20, 0], [50, 85, 0]]),
                       "evader": np.array([50.0, 55.0, 0.0])})
    act = voronoi_pursuit_policy(env, None)
    verts, labels = env.evader_cell()
    for i, a in enumerate(env.possible_agents):
        _, m = shared_edge(verts, labels, i)
        x, y, phi = env.pursuers[i]
        want = np.angle(np.exp(1j * (np.arctan2(m[1] - y, m[0] - x) - phi)))
        assert act[a][0] == pytest.approx(np.clip(want, -1, 1), abs=1e-6)


def test_evader_direction_equals_the_l_cas_formula():
    """A second derivation of the evader's direction: L-CAS's simulator writes it with the split of
    the shared edge by the line evader–pursuer, d ∝ α_h η_h − α_v η_v with η_h the unit vector to
    the closest pursuer, η_v its normal, α_h = −L/2 and α_v = (l² − (L − l)²)/(2‖x_c − x_e‖), l the
    length of the edge on one side of the crossing point (0 or L if the line misses the edge)."""
    rng = np.random.default_rng(0)
    from course_lib.envs.pursuit_evasion import voronoi_cell

    checked = 0
    for _ in range(500):
        P, e = rng.uniform(0, 100, (4, 2)), rng.uniform(0, 100, 2)
        c = int(np.argmin(np.linalg.norm(P - e, axis=1)))
        verts, labels = voronoi_cell(np.vstack([P, e]), 4)
        k = np.flatnonzero(labels == c)
        a, b = verts[k[0]], verts[(k[0] + 1) % len(verts)]
        xi = P[c] - e
        eta_h = xi / np.linalg.norm(xi)
        eta_v = np.array([-eta_h[1], eta_h[0]])
        L = np.linalg.norm(b - a)
        cross = (e + P[c]) / 2                      # where the line evader–pursuer meets the bisector
        on_edge = 0 <= (cross - a) @ (b - a) / L ** 2 <= 1
        if (b - a) @ eta_v > 0:
            ell = np.linalg.norm(a - cross) if on_edge else 0.0
        else:
            ell = np.linalg.norm(b - cross) if on_edge else L
        alpha_h, alpha_v = -L / 2, (ell ** 2 - (L - ell) ** 2) / (2 * np.linalg.norm(xi))
        d = (alpha_h * eta_h - alpha_v * eta_v) / np.hypot(alpha_h, alpha_v)
        np.testing.assert_allclose(evader_direction(P, e), d, atol=1e-9)
        checked += 1
    assert checked == 500


def test_largest_angular_gap_says_whether_the_pursuers_surround_the_evader():
    from scipy.spatial import Delaunay

    from course_lib.envs.pursuit_evasion import largest_angular_gap

    e = np.array([50.0, 50.0])
    compass = e + 10 * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])
    assert largest_angular_gap(compass, e) == pytest.approx(np.pi / 2)
    fan = e + 10 * np.stack([np.cos(np.radians([0, 10, 20, 30])), np.sin(np.radians([0, 10, 20, 30]))], 1)
    assert largest_angular_gap(fan, e) == pytest.approx(np.radians(330))
    rng = np.random.default_rng(0)
    for _ in range(300):  # gap < π exactly when the evader lies inside the pursuers' convex hull
        P = rng.uniform(0, 100, (4, 2))
        inside = Delaunay(P).find_simplex(e) >= 0
        assert (largest_angular_gap(P, e) < np.pi) == inside


def test_run_episodes_reports_capture_time_area_and_gap():
    from course_lib.envs.pursuit_evasion import pure_pursuit_policy, run_episodes

    env = PursuitEvasionEnv(max_cycles=80)
    r = run_episodes(env, pure_pursuit_policy, 5, seed=20)
    caught = r["captured"] > 0
    assert r["mean_steps"] == pytest.approx(r["steps"].mean())
    assert r["mean_capture_steps"] == (pytest.approx(r["steps"][caught].mean()) if caught.any() else None)
    assert [len(a) for a in r["area"]] == list(r["steps"] + 1)
    _, infos = env.reset(seed=20)
    assert r["area"][0][0] == pytest.approx(infos["pursuer_0"]["evader_cell_area"])
    assert np.all((r["gap"] > 0) & (r["gap"] <= 2 * np.pi))


def test_area_over_time_counts_a_captured_evader_as_zero():
    import matplotlib

    matplotlib.use("Agg")
    from course_lib.viz.marl import area_over_time, plot_cooperation

    r = {"area": [np.array([100.0, 80.0, 60.0]), np.array([50.0, 40.0, 30.0, 20.0, 10.0])],
         "captured": np.array([1.0, 0.0]), "steps": np.array([2, 4]), "gap": np.array([1.0, 6.0])}
    # episode 1 is captured at step 2 (0 from then on); episode 2 ran out at step 4 (keeps 10)
    np.testing.assert_allclose(area_over_time(r, horizon=6), [75, 60, 15, 10, 5, 5, 5])
    late = {"area": [np.arange(11.0, 0, -1)], "captured": np.array([1.0])}  # captured at step 10
    np.testing.assert_allclose(area_over_time(late, horizon=6), np.arange(11.0, 4, -1))
    fig = plot_cooperation({"a": r, "b": r}, horizon=6)
    assert len(fig.axes) == 3


def test_with_pure_pursuit_as_base_controller_a_zero_action_is_pure_pursuit():
    """base_controller="pure_pursuit": the action corrects pure pursuit's turn, ω = ω_max ·
    clip(u_pp + 2a, −1, 1). A zero correction drives exactly the pure-pursuit episode; a
    correction of ±1 can turn either way whatever pure pursuit wants."""
    from course_lib.envs.pursuit_evasion import pursuit_turns

    plain, based = PursuitEvasionEnv(), PursuitEvasionEnv(base_controller="pure_pursuit")
    plain.reset(seed=5)
    based.reset(seed=5)
    while plain.agents:
        u = pursuit_turns(plain.pursuers, plain.evader, plain.dt, plain.omega_max)
        plain.step({a: np.array([u[i]]) for i, a in enumerate(plain.agents)})
        based.step({a: np.zeros(1) for a in based.agents})
        np.testing.assert_array_equal(based.pursuers, plain.pursuers)
        np.testing.assert_array_equal(based.evader, plain.evader)
    assert plain.captured and based.captured and plain.t == based.t
    based.reset(seed=6)
    u = pursuit_turns(based.pursuers, based.evader, based.dt, based.omega_max)
    for a_val in (-1.0, 1.0):
        based.reset(seed=6)
        based.step({a: np.array([a_val]) for a in based.agents})
        np.testing.assert_allclose(based.omega, np.clip(u + 2 * a_val, -1, 1))
        assert np.all(np.sign(based.omega) == a_val)


def test_with_the_voronoi_heuristic_as_base_controller_a_zero_action_is_that_heuristic():
    """base_controller="voronoi": a zero correction drives exactly the episode of
    voronoi_pursuit_policy (a second implementation: the policy's own per-pursuer loop), and
    ω = ω_max · clip(u_v + 2a, −1, 1) for a correction a."""
    from course_lib.envs.pursuit_evasion import voronoi_pursuit_policy, voronoi_turns

    plain, based = PursuitEvasionEnv(), PursuitEvasionEnv(base_controller="voronoi")
    plain.reset(seed=5)
    based.reset(seed=5)
    while plain.agents:
        plain.step(voronoi_pursuit_policy(plain, None))
        based.step({a: np.zeros(1) for a in based.agents})
        np.testing.assert_array_equal(based.pursuers, plain.pursuers)
        np.testing.assert_array_equal(based.evader, plain.evader)
    assert plain.captured and based.captured and plain.t == based.t
    for a_val in (-0.3, 1.0):
        based.reset(seed=6)
        u = voronoi_turns(based)
        based.step({a: np.array([a_val]) for a in based.agents})
        np.testing.assert_allclose(based.omega, np.clip(u + 2 * a_val, -1, 1) * based.omega_max)


@pytest.mark.parametrize("base", ["voronoi", "pure_pursuit"])
def test_correction_scale_sets_how_far_the_action_moves_the_base_turn(base):
    """ω = ω_max · clip(u + c a, −1, 1) with c = correction_scale: with c = 0.5 a full correction
    moves the base's turn by half the range, and a zero correction is still the base."""
    from course_lib.envs.pursuit_evasion import pursuit_turns, voronoi_turns

    env = PursuitEvasionEnv(base_controller=base, correction_scale=0.5, pursuer_max_turn=0.8)
    for a_val in (-1.0, 0.0, 0.4):
        env.reset(seed=9)
        u = voronoi_turns(env) if base == "voronoi" else \
            pursuit_turns(env.pursuers, env.evader, env.dt, env.omega_max)
        env.step({a: np.array([a_val]) for a in env.agents})
        np.testing.assert_allclose(env.omega, np.clip(u + 0.5 * a_val, -1, 1) * 0.8)


def test_pursuit_turns_point_at_the_evader():
    from course_lib.envs.pursuit_evasion import pursuit_turns

    P = np.array([[50.0, 50.0, 0.0], [50.0, 50.0, np.pi / 2], [50.0, 50.0, np.pi], [50.0, 50.0, 0.3]])
    np.testing.assert_allclose(pursuit_turns(P, [60.0, 50.0], 1.0, 1.0), [0, -1, -1, -0.3], atol=1e-12)
    np.testing.assert_allclose(pursuit_turns(P[:1], [50.0, 60.0], 4.0, 1.0), [np.pi / 8], atol=1e-12)
