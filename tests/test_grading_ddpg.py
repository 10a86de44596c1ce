"""Exercise 3's checks: the reference passes, each typical DDPG/HER mistake gets its message, and
inputs and results are plain data that can cross the grader's sandbox boundary."""

import copy

import numpy as np
import torch

from course_lib.algos import ddpg, replay
from course_lib.grading import exercises
from tests.grading_contract import contract_tests, says

REFERENCE = {"3-1": ddpg.td_target, "3-2": ddpg.critic_loss, "3-3": ddpg.actor_loss,
             "3-4": ddpg.soft_update, "3-5": replay.her_relabel}


def test_exercise_3_has_five_parts():
    assert {i for i in exercises() if i.startswith("3-")} == set(REFERENCE)


(test_reference_passes, test_placeholder_is_not_attempted,
 test_inputs_and_results_are_plain_data) = contract_tests(REFERENCE)


def test_td_target_mistakes():
    def bootstraps_always(r, s2, d, g, mu, Q):
        with torch.no_grad():
            return r + g * Q(s2, mu(s2))

    def no_gamma(r, s2, d, g, mu, Q):
        with torch.no_grad():
            return r + (1 - d) * Q(s2, mu(s2))

    says("3-1", bootstraps_always, "bootstraps at terminal transitions")
    says("3-1", no_gamma, "forgets the discount")
    says("3-1", lambda r, s2, d, g, mu, Q: r + g * (1 - d) * Q(s2, mu(s2)), "carries a gradient")
    says("3-1", lambda *a: ddpg.td_target(*a)[:, None], "shape")
    says("3-1", lambda *a: ddpg.td_target(*a).numpy(), "torch tensor")


def test_loss_mistakes():
    says("3-2", lambda Q, s, a, y: ((y - Q(s, a)) ** 2).sum(), "sums over the batch")
    says("3-2", lambda Q, s, a, y: (y - Q(s, a)).mean(), "forgets the square")
    says("3-2", lambda Q, s, a, y: ((y - Q(s, a)) ** 2).mean().detach(), "no gradient reaches")
    says("3-2", lambda Q, s, a, y: (y - Q(s, a)) ** 2, "must be a scalar")
    says("3-3", lambda mu, Q, s: Q(s, mu(s)).mean(), "loss is minus Q")
    says("3-3", lambda mu, Q, s: -Q(s, mu(s).detach()).mean(), "no gradient reaches")


def test_soft_update_mistakes():
    def swapped(target, source, tau):
        with torch.no_grad():
            for pt, p in zip(target.parameters(), source.parameters()):
                pt.copy_((1 - tau) * p + tau * pt)

    def returns_a_copy(target, source, tau):
        new = copy.deepcopy(target)
        ddpg.soft_update(new, source, tau)
        return new

    def moves_the_source(target, source, tau):
        ddpg.soft_update(source, target, tau)

    says("3-4", swapped, "τ and 1 − τ are swapped")
    says("3-4", returns_a_copy, "returned a new network")
    says("3-4", moves_the_source, "the source network changed")
    says("3-4", lambda target, source, tau: target.load_state_dict(source.state_dict()), "hard update")


def _relabel(pick_future, reward_from=1, relabel_all=False):
    def her(ag, g, t, future_p, rng, compute_reward):
        B, rows = len(t), np.arange(len(t))
        relabel = np.ones(B, bool) if relabel_all else rng.random(B) < future_p
        goal = np.where(relabel[:, None], ag[rows, pick_future(t, ag.shape[1] - 1, rng)], g)
        return goal, compute_reward(ag[rows, t + reward_from], goal, None)
    return her


def test_her_relabel_mistakes():
    says("3-5", _relabel(lambda t, T, rng: rng.integers(t, T)), "*before* the action")
    says("3-5", _relabel(lambda t, T, rng: np.full_like(t, T)), "'final' strategy")
    says("3-5", _relabel(lambda t, T, rng: np.minimum(rng.integers(t + 1, T + 1), T - 1) * (t < T - 1)
                          + T * (t == T - 1)), "off-by-one")
    says("3-5", _relabel(lambda t, T, rng: rng.integers(t + 1, T + 1), reward_from=0), "used ag_t")
    says("3-5", _relabel(lambda t, T, rng: rng.integers(t + 1, T + 1), relabel_all=True),
          "with probability future_p")

    def original_goal_reward(ag, g, t, future_p, rng, compute_reward):
        goal, _ = replay.her_relabel(ag, g, t, future_p, rng, compute_reward)
        return goal, compute_reward(ag[np.arange(len(t)), t + 1], g, None)

    says("3-5", original_goal_reward, "reward for the original goal")
    says("3-5", lambda *a: replay.her_relabel(*a)[0], "tuple (goal, reward)")
