"""Distributed consensus TD(λ) (lecture 07): fixed points, consensus, bad input.

The analytic fixed points are computed by linear algebra from the MDP (eq. 7.11); the
learners are stochastic simulations. Agreement between the two is the independent check.
"""

import numpy as np
import pytest

from course_lib.algos import distributed_td as D
from course_lib.envs.tabular import TabularModel


def tiny_problem(n_agents=1, lam=0.5, gamma=0.6, behaviour_seed=0):
    """A 3-state continuing MDP, 2 features, a strongly off-policy uniform behaviour.

    γ = 0.6 keeps the variance of ETD's follow-on trace finite (E[(γρ)²] < 1).
    """
    rng = np.random.default_rng(197)  # a draw for which TD's and ETD's fixed points differ clearly
    S, A = 3, 2
    P = rng.random((S, A, S)) + 0.1
    P /= P.sum(2, keepdims=True)
    R = rng.normal(size=(S, A, S)).round(2)
    model = TabularModel(P, R, np.zeros(S, bool), np.ones(S) / S)
    target = np.array([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])
    brng = np.random.default_rng(behaviour_seed)
    mus = [np.full((S, A), 0.5)]
    for _ in range(n_agents - 1):
        q = brng.uniform(0.15, 0.85, size=S)
        mus.append(np.column_stack([q, 1 - q]))
    Phi = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    return D.OffPolicyProblem(model, target, np.stack(mus), Phi, gamma, lam)


def polyak(history):
    """Iterate averaging over the second half of a run: the SA estimate with the noise averaged out."""
    theta = history["theta"]
    return theta[len(theta) // 2:].mean(axis=0)


# -- analytic facts --------------------------------------------------------------------------


def test_tabular_features_make_every_fixed_point_the_dp_value():
    """With one feature per state there is no projection: TD's and ETD's solution is V^π."""
    hw = D.highway_problem()
    live = ~hw.model.terminal
    Phi = np.eye(hw.model.n_states)[:, live]
    tab = D.OffPolicyProblem(hw.model, hw.target, hw.behaviours, Phi, 1.0, 0.4)
    V = tab.true_values()
    for alg in ("td", "etd"):
        for i in (0, 6):
            assert np.allclose(Phi @ D.fixed_point(tab, alg, i), V, atol=1e-8)
    for alg in D.ALGORITHMS:
        fps = D.consensus_fixed_points(tab, alg, "ring")
        assert np.allclose(fps @ Phi.T, V, atol=1e-8)


def test_highway_setting_is_the_talks():
    hw = D.highway_problem()
    assert hw.n_agents == 10 and hw.n_features == 7 and hw.lam == 0.4
    assert np.allclose(hw.behaviours[:, 0, 1], D.TALK_BEHAVIOUR_P_EXIT)
    assert np.allclose(hw.target[:, 1], 0.8)
    # RBF centred on positions 1, 3, ..., 13: feature k peaks at position 2k + 1
    assert np.array_equal(hw.Phi[:13].argmax(axis=0), np.arange(0, 13, 2))
    # with λ = 1 the projected fixed point is the d-weighted least-squares fit of V^π
    one = D.highway_problem(lam=1.0)
    V = one.true_values()
    d = one.stationary(0)
    ls = np.linalg.lstsq(np.sqrt(d)[:, None] * one.Phi, np.sqrt(d) * V, rcond=None)[0]
    assert np.allclose(D.fixed_point(one, "td", 0), ls, atol=1e-6)


def test_stationary_distribution_matches_simulated_visits():
    hw = D.highway_problem()
    rng = np.random.default_rng(0)
    m, mu = hw.model, hw.behaviours[6]
    s, counts = 0, np.zeros(m.n_states)
    for _ in range(60_000):
        counts[s] += 1
        a = int(rng.random() < mu[s, 1])
        s = int(rng.choice(m.n_states, p=m.P[s, a]))
        if m.terminal[s]:
            s = 0
    assert np.allclose(counts / counts.sum(), hw.stationary(6), atol=0.01)


def test_expected_emphasis_matches_simulated_follow_on_trace():
    """m_i(s) = d_i(s) E[μ_i(n) | S_i(n) = s], with f and μ from (7.5)-(7.6) along a trajectory."""
    prob = tiny_problem(lam=0.3)
    m, mu_b, pi = prob.model, prob.behaviours[0], prob.target
    rng = np.random.default_rng(0)
    R, T = 400, 3000
    s = rng.integers(3, size=R)
    f, rho_prev = np.zeros(R), np.zeros(R)
    gamma_n = np.zeros(R)
    acc = np.zeros(3)
    cdf = np.cumsum(m.P, axis=2)
    for n in range(T):
        f = gamma_n * rho_prev * f + 1.0  # (7.5), interest 1
        emphasis = prob.lam + (1 - prob.lam) * f  # (7.6)
        if n >= 200:
            np.add.at(acc, s, emphasis)
        a = (rng.random(R) >= mu_b[s, 0]).astype(int)
        rho_prev = pi[s, a] / mu_b[s, a]
        s = (cdf[s, a] <= rng.random(R)[:, None]).sum(axis=1)
        gamma_n = np.full(R, prob.gamma)
    assert np.allclose(acc / acc.sum() * prob.emphasis(0).sum(), prob.emphasis(0), rtol=0.03)
    assert np.isclose(acc.sum() / (R * (T - 200)), prob.emphasis(0).sum(), rtol=0.03)


@pytest.mark.parametrize("algorithm", D.ALGORITHMS)
def test_single_agent_converges_to_analytic_fixed_point(algorithm):
    prob = tiny_problem()
    fp = D.fixed_point(prob, algorithm)
    other = D.fixed_point(prob, "td" if algorithm == "etd" else "etd")
    assert np.abs(fp - other).max() > 0.06  # the check below can tell TD's from ETD's solution
    h = D.run_distributed(prob, algorithm, n_steps=20_000, n_runs=30, topology="none",
                          alpha=0.05, beta=0.1, n0=2000, seed=1)
    theta = polyak(h)[:, 0].mean(axis=0)
    assert np.abs(theta - fp).max() < 0.03, (theta, fp)


def test_consensus_on_a_connected_graph_reaches_the_weighted_fixed_point():
    prob = tiny_problem(n_agents=5, behaviour_seed=2)
    adj = np.array([[0, 1, 1, 1, 1], [1, 0, 0, 0, 0], [1, 0, 0, 1, 0], [1, 0, 1, 0, 0],
                    [1, 0, 0, 0, 0]])  # a star plus one triangle: unequal degrees, π not uniform
    Abar = D.expected_consensus_matrix(adj, p_link=0.7)
    pi = D.perron_weights(Abar)
    assert np.allclose(pi @ Abar, pi) and not np.allclose(pi, 0.2, atol=0.02)
    fps = D.consensus_fixed_points(prob, "td", adj, p_link=0.7)
    assert np.allclose(fps, fps[0])
    local = np.array([D.fixed_point(prob, "td", i) for i in range(5)])
    assert np.ptp(local, axis=0).max() > 0.1  # the agents alone would disagree
    h = D.run_distributed(prob, "td", n_steps=15_000, n_runs=20, topology=adj, p_link=0.7,
                          alpha=0.05, n0=2000, seed=3)
    theta = h["theta"][-1]
    spread = np.abs(theta - theta.mean(axis=1, keepdims=True)).max(axis=(1, 2))
    assert np.median(spread) < 0.1 * np.ptp(local, axis=0).max()  # consensus
    assert np.abs(polyak(h).mean(axis=(0, 1)) - fps[0]).max() < 0.03


def test_disconnected_graph_keeps_two_groups_apart():
    prob = tiny_problem(n_agents=4, behaviour_seed=5)
    adj = D.make_topology("disconnected", 4)
    assert len(D.components(adj)) == 2
    fps = D.consensus_fixed_points(prob, "td", adj)
    assert np.allclose(fps[0], fps[1]) and np.allclose(fps[2], fps[3])
    assert np.abs(fps[0] - fps[2]).max() > 0.1
    h = D.run_distributed(prob, "td", n_steps=15_000, n_runs=20, topology=adj, alpha=0.05,
                          n0=2000, seed=4)
    theta = polyak(h).mean(axis=0)
    assert np.abs(theta - fps).max() < 0.03
    assert np.abs(theta[0] - theta[2]).max() > 0.08  # no consensus across the cut


def test_d1_and_d2_gtd2_have_different_limits():
    prob = tiny_problem(n_agents=3, behaviour_seed=7)
    d1 = D.consensus_fixed_points(prob, "gtd2", "complete")
    d2 = D.consensus_fixed_points(prob, "gtd2", "complete", share_w=True)
    assert np.allclose(d2, D.consensus_fixed_points(prob, "td", "complete"))
    assert np.allclose(d1, D.consensus_fixed_points(prob, "tdc", "complete"))
    assert np.abs(d1 - d2).max() > 1e-3  # slightly, on this problem


def test_random_matrices_are_row_stochastic_with_the_predicted_mean():
    adj = D.make_topology("random", 6, p_edge=0.4, seed=1)
    assert D.is_connected(adj)
    rng = np.random.default_rng(0)
    A = D.consensus_matrices(adj, 40_000, rng, p_link=0.6)
    assert np.allclose(A.sum(axis=2), 1.0) and (A >= 0).all()
    assert np.all(A[:, ~(adj | np.eye(6, dtype=bool))] == 0)
    assert np.allclose(A.mean(axis=0), D.expected_consensus_matrix(adj, 0.6), atol=0.006)
    eq = D.consensus_matrices(adj, 5, rng, weights="equal")
    assert np.allclose(eq[0], D.expected_consensus_matrix(adj, 1.0))


def test_consensus_step_is_row_averaging():
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(2, 3, 4))
    A = D.consensus_matrices(D.make_topology("complete", 3), 2, rng)
    out = D.consensus_step(theta, A)
    assert np.allclose(out[1, 2], sum(A[1, 2, j] * theta[1, j] for j in range(3)))


def test_same_seed_same_history():
    prob = tiny_problem(n_agents=3)
    a = D.run_distributed(prob, "etd", n_steps=300, n_runs=2, seed=9)
    b = D.run_distributed(prob, "etd", n_steps=300, n_runs=2, seed=9)
    assert np.array_equal(a["theta"], b["theta"])


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, match", [
    ({"algorithm": "sarsa"}, "unknown algorithm"),
    ({"topology": "star"}, "unknown topology"),
    ({"topology": np.ones((2, 2))}, "shape"),
    ({"n_steps": 0}, "n_steps"),
    ({"alpha": -1.0}, "alpha"),
    ({"p_link": 1.5}, "p_link"),
    ({"weights": "metropolis"}, "weights"),
    ({"reward_noise": -0.1}, "reward_noise"),
])
def test_run_rejects_bad_arguments(kwargs, match):
    prob = tiny_problem(n_agents=3)
    kw = {"n_steps": 5, "n_runs": 1, "topology": "ring"} | kwargs
    with pytest.raises(ValueError, match=match):
        D.run_distributed(prob, **kw)


def test_problem_rejects_bad_input():
    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        D.highway_problem(behaviour_p_exit=(0.5, 1.0))
    with pytest.raises(ValueError, match="p_exit"):
        D.highway_problem(target_p_exit=1.2)
    with pytest.raises(ValueError, match="lam"):
        D.highway_problem(lam=2.0)
    prob = tiny_problem()
    mu = prob.behaviours.copy()
    mu[0, 1] = [1.0, 0.0]  # never takes action 1 in state 1, which the target takes
    with pytest.raises(ValueError, match="importance ratio"):
        D.OffPolicyProblem(prob.model, prob.target, mu, prob.Phi)
    with pytest.raises(ValueError, match="linearly independent"):
        D.OffPolicyProblem(prob.model, prob.target, prob.behaviours, np.ones((3, 2)))
    with pytest.raises(ValueError, match="symmetric"):
        D.make_topology(np.triu(np.ones((3, 3)), 1), 3)


# -- Exercise 7 self-checks -----------------------------------------------------------------


def test_exercise_checks_pass_the_reference_and_name_typical_mistakes():
    from course_lib.grading import NOT_ATTEMPTED, PASSED, get_exercise
    from course_lib.grading import ex07_distributed_td as ex
    from course_lib.grading.core import run_exercise

    for salt in ("public", "grader-1", "grader-2"):  # the grader draws its own inputs
        assert run_exercise(get_exercise("7-1"), D.etd_local_update, salt=salt).status == PASSED
        assert run_exercise(get_exercise("7-2"), D.consensus_step, salt=salt).status == PASSED

    def placeholder(*args):
        raise NotImplementedError("7-1")

    assert run_exercise(get_exercise("7-1"), placeholder).status == NOT_ATTEMPTED
    for mistake, text in ex.ETD_MISTAKES.items():
        def wrong(*args, mistake=mistake):
            return ex._etd_variant(dict(zip(ex.ETD_ARGS, args)), mistake)
        report = run_exercise(get_exercise("7-1"), wrong)
        assert report.status != PASSED, mistake
        assert any(text in c.message for c in report.cases), (mistake, report.text())

    wrong_consensus = {
        "a_ji": lambda th, A: np.swapaxes(A, 1, 2) @ th,
        "unchanged": lambda th, A: th,
        "all agents equally": lambda th, A: np.broadcast_to(th.mean(1, keepdims=True), th.shape),
    }
    for what, fn in wrong_consensus.items():
        report = run_exercise(get_exercise("7-2"), fn)
        assert report.status != PASSED
        assert "typical mistake" in report.text() and what in report.text(), report.text()
