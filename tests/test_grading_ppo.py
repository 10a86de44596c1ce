"""Exercise 4's checks: the reference passes, and each typical PPO mistake gets its message."""

import torch
from torch import nn

from course_lib.algos import ppo
from tests.grading_contract import contract_tests, says

REFERENCE = {"4-1": ppo.clipped_surrogate_loss, "4-2": ppo.clipped_value_loss,
             "4-3": ppo.ppo_minibatch_update}


(test_reference_passes, test_placeholder_is_not_attempted,
 test_inputs_and_results_are_plain_data) = contract_tests(REFERENCE)


def test_surrogate_mistakes():
    def slip28(lp, old, A, eps):
        r = torch.exp(lp - old)
        c = torch.where(r > 1 + eps, torch.full_like(r, 1 - eps), torch.clamp(r, min=1 - eps))
        return -torch.min(r * A, c * A).mean()

    says("4-1", slip28, "slip of eq. (28)")
    says("4-1", lambda *a: -ppo.clipped_surrogate_loss(*a), "the loss to *minimize* is its negative")
    says("4-1", lambda lp, o, A, e: (-torch.min(torch.exp(lp - o) * A, torch.clamp(
        torch.exp(lp - o), 1 - e, 1 + e) * A)).sum(), "sums instead of averaging")
    says("4-1", lambda lp, o, A, e: ppo.clipped_surrogate_loss(lp, o, A, e).item(), "torch tensor")
    says("4-1", lambda *a: ppo.clipped_surrogate_loss(*a).detach(), "no gradient flows back")


def test_value_loss_mistakes():
    says("4-2", lambda v, o, y, e: ((v - y) ** 2).mean(), "drops the ½")
    says("4-2", lambda v, o, y, e: 0.5 * ((v - y) ** 2).mean(), "ignores the clipping")


def test_update_mistakes():
    def no_clip(net, opt, obs, act, lp0, adv, ret, v0, clip, cv, c_v, c_e, g):
        a = (adv - adv.mean()) / (adv.std() + 1e-8)
        loss = (ppo.clipped_surrogate_loss(net.log_prob(obs, act), lp0, a, clip)
                + c_v * ppo.clipped_value_loss(net.value(obs), v0, ret, cv) - c_e * net.entropy())
        opt.zero_grad()
        loss.backward()
        opt.step()
        return {"policy_loss": 0.0, "value_loss": 0.0}

    says("4-3", no_clip, "does not clip the gradient norm")

    def no_step(net, opt, *args):
        return {"policy_loss": 0.0, "value_loss": 0.0}

    says("4-3", no_step, "did you call optimizer.step()")

    def accumulates(net, opt, obs, act, lp0, adv, ret, v0, clip, cv, c_v, c_e, g):
        a = (adv - adv.mean()) / (adv.std() + 1e-8)
        loss = (ppo.clipped_surrogate_loss(net.log_prob(obs, act), lp0, a, clip)
                + c_v * ppo.clipped_value_loss(net.value(obs), v0, ret, cv) - c_e * net.entropy())
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), g)
        opt.step()
        return {"policy_loss": 0.0, "value_loss": 0.0}

    says("4-3", accumulates, "never resets the gradients")
