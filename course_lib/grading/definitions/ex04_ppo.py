"""Checks of Exercise 4 (lecture 04, PPO): 4-1 the clipped surrogate loss, 4-2 the clipped
value loss, 4-3 one PPO minibatch update.

The student's functions work on torch tensors; the cases send plain arrays and the runners
(:mod:`course_lib.grading.runners.ex04_ppo`) turn them into tensors, call the function and
return plain numbers: the loss *and its gradient* (the gradient shows whether clipping
switches the gradient off where it should).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import numpy as np

from course_lib.grading.core import Case, Exercise, check_array, fmt
from course_lib.grading.runners import ex04_ppo as run

PPO = "course_lib.algos.ppo"

# -- 4-1 the clipped surrogate -----------------------------------------------------------------


def _surrogate_inputs(rng, n=64, clip=None):
    ratio = np.exp(rng.normal(0.0, 0.3, size=n))  # many ratios inside, some outside [1-ε, 1+ε]
    old = rng.normal(-2.0, 0.5, size=n)
    return {"log_prob": old + np.log(ratio), "old_log_prob": old,
            "advantages": rng.normal(size=n), "clip": float(clip if clip else
                                                            round(rng.uniform(0.1, 0.3), 2))}


def _surrogate_variants(inp):
    """The reference (−L^CLIP, eq. 27) and typical wrong versions, as (loss, d loss/d log_prob)."""
    import torch

    def evaluate(body):
        lp = torch.tensor(inp["log_prob"], requires_grad=True)
        loss = body(lp, torch.tensor(inp["old_log_prob"]), torch.tensor(inp["advantages"]), inp["clip"])
        loss.backward()
        return float(loss.detach()), lp.grad.numpy().copy()

    def ref(lp, old, A, eps):
        r = torch.exp(lp - old)
        return -torch.min(r * A, torch.clamp(r, 1 - eps, 1 + eps) * A).mean()

    def slip28(lp, old, A, eps):  # the lecture's eq. (28): x > 1+ε mapped to 1−ε
        r = torch.exp(lp - old)
        c = torch.where(r > 1 + eps, torch.full_like(r, 1 - eps), torch.clamp(r, min=1 - eps))
        return -torch.min(r * A, c * A).mean()

    return {
        "correct": evaluate(ref),
        "returns +L^CLIP: the loss to *minimize* is its negative": evaluate(lambda *a: -ref(*a)),
        "copies the slip of eq. (28): clip(x) above 1+ε is 1+ε, not 1−ε": evaluate(slip28),
        "uses max instead of min: PPO takes the pessimistic (smaller) of the two terms":
            evaluate(lambda lp, o, A, e: -torch.max(torch.exp(lp - o) * A,
                                                    torch.clamp(torch.exp(lp - o), 1 - e, 1 + e) * A).mean()),
        "uses only the clipped term: keep min(r·Â, clip(r)·Â)":
            evaluate(lambda lp, o, A, e: -(torch.clamp(torch.exp(lp - o), 1 - e, 1 + e) * A).mean()),
        "sums instead of averaging over the minibatch":
            evaluate(lambda *a: ref(*a) * len(inp["log_prob"])),
        "computes the ratio as log_prob / old_log_prob: it is exp(log_prob − old_log_prob)":
            evaluate(lambda lp, o, A, e: -torch.min(lp / o * A,
                                                    torch.clamp(lp / o, 1 - e, 1 + e) * A).mean()),
    }


def _judge_loss(variants_fn, what):
    def judge(inp, got):
        if not isinstance(got, dict) or "loss" not in got:
            return "the check could not read your loss"
        variants = variants_fn(inp)
        ref_loss, ref_grad = variants["correct"]
        loss, grad = got["loss"], got.get("grad")
        if not isinstance(loss, float) or not np.isfinite(loss):
            return f"{what} is {loss!r}, expected a finite number"
        ok_value = np.isclose(loss, ref_loss, rtol=1e-6, atol=1e-9)
        if ok_value and grad is None:
            return (f"{what} has the right value but no gradient flows back to the network: "
                    "did you use .item(), .detach() or numpy inside?")
        ok_grad = grad is not None and check_array(grad, ref_grad, "the gradient", atol=1e-9) is None
        if ok_value and ok_grad:
            return None
        if ok_value:
            msg = (f"{what} is right ({fmt(loss)}) but its gradient is not: "
                   f"{check_array(grad, ref_grad, 'the gradient')}")
        else:
            msg = f"{what} is {fmt(loss)}, expected {fmt(ref_loss)}"
        for name, (v, g) in variants.items():
            if name != "correct" and np.isclose(loss, v, rtol=1e-6, atol=1e-9) and (
                    grad is None or np.allclose(grad, g, atol=1e-9)):
                return f"{msg}. It looks like your loss {name}"
        return msg
    return judge


SURROGATE = Exercise(
    id="4-1", title="the clipped surrogate loss", function="clipped_surrogate_loss",
    hints=(
        "Eq. (27): L^CLIP is the mean over the minibatch of the smaller of two terms, the "
        "ratio r_t(θ) times Â_t and the ratio clipped to [1 − ε, 1 + ε] times Â_t (mind the "
        "slip in eq. (28): above 1 + ε the clip gives 1 + ε). The ratio comes from log "
        "probabilities: π_θ / π_θold = exp(log π_θ − log π_θold). The optimizer minimizes, so "
        "return −L^CLIP, as a torch scalar with its gradient.",
        "Structure: (1) the ratio from the two log-probabilities; (2) the unclipped term; "
        "(3) the clipped ratio (a clamp with the two bounds) times the advantages; (4) the "
        "element-wise minimum of (2) and (3); (5) minus its mean.",
    ),
    references=(f"{PPO}:clipped_surrogate_loss", f"{PPO}:ppo_loss"),
    cases=(
        Case("64 samples, ε = 0.2", partial(_surrogate_inputs, clip=0.2), run.surrogate,
             _judge_loss(_surrogate_variants, "your loss")),
        Case("random ε, many ratios outside the clip range",
             partial(_surrogate_inputs, n=256), run.surrogate,
             _judge_loss(_surrogate_variants, "your loss")),
        Case("one sample", partial(_surrogate_inputs, n=1, clip=0.1), run.surrogate,
             _judge_loss(_surrogate_variants, "your loss")),
    ),
)

# -- 4-2 the clipped value loss --------------------------------------------------------------------


def _value_inputs(rng, n=64, clip=0.2):
    old = rng.normal(size=n)
    return {"values": old + rng.normal(0, 0.3, size=n), "old_values": old,
            "returns": old + rng.normal(0, 1.0, size=n), "clip": clip}


def _value_variants(inp):
    import torch

    def evaluate(body):
        v = torch.tensor(inp["values"], requires_grad=True)
        loss = body(v, torch.tensor(inp["old_values"]), torch.tensor(inp["returns"]), inp["clip"])
        loss.backward()
        return float(loss.detach()), v.grad.numpy().copy()

    def ref(v, old, y, eps):
        if eps is None:
            return 0.5 * ((v - y) ** 2).mean()
        vc = old + torch.clamp(v - old, -eps, eps)
        return 0.5 * torch.max((v - y) ** 2, (vc - y) ** 2).mean()

    if inp["clip"] is None:
        return {"correct": evaluate(ref), "drops the ½ of eq. (34)": evaluate(lambda *a: 2 * ref(*a))}

    return {
        "correct": evaluate(ref),
        "drops the ½ of eq. (35)": evaluate(lambda *a: 2 * ref(*a)),
        "uses min instead of max: the value loss is also the pessimistic (larger) one":
            evaluate(lambda v, o, y, e: 0.5 * torch.min((v - y) ** 2,
                                                        (o + torch.clamp(v - o, -e, e) - y) ** 2).mean()),
        "ignores the clipping (that is eq. (34))":
            evaluate(lambda v, o, y, e: 0.5 * ((v - y) ** 2).mean()),
        "clips V itself to [−ε, ε] instead of V − V_old":
            evaluate(lambda v, o, y, e: 0.5 * torch.max((v - y) ** 2,
                                                        (torch.clamp(v, -e, e) - y) ** 2).mean()),
    }


VALUE = Exercise(
    id="4-2", title="the clipped value loss", function="clipped_value_loss",
    hints=(
        "Eq. (35): the new value may move at most ε away from the old one, V_clip = V_old + "
        "clip(V − V_old, −ε, ε); the loss is ½ times the mean of the *larger* of the two "
        "squared errors against the returns (pessimistic, like the surrogate). With clip None "
        "it is eq. (34), ½ times the plain mean squared error.",
        "Structure: if clip is None, return ½ × mean of the squared error of the values; "
        "otherwise (1) the clipped values from the old values and the clamped change; (2) "
        "the squared errors of the values and of the clipped values; (3) their element-wise "
        "maximum; (4) ½ × its mean.",
    ),
    references=(f"{PPO}:clipped_value_loss", f"{PPO}:ppo_loss"),
    cases=(
        Case("64 samples, ε = 0.2", _value_inputs, run.value,
             _judge_loss(_value_variants, "your value loss")),
        Case("ε = 0.05: most samples clipped", partial(_value_inputs, n=128, clip=0.05),
             run.value, _judge_loss(_value_variants, "your value loss")),
        Case("clip=None: the plain squared error of eq. (34)",
             partial(_value_inputs, n=32, clip=None), run.value,
             _judge_loss(_value_variants, "your value loss")),
    ),
)

# -- 4-3 the complete PPO update ---------------------------------------------------------------
#
# Two kinds of case. On a fixed rollout the runner reports the weights after the student's
# update and which samples each gradient step used; the judge replays the reference update
# on exactly those minibatches (so any shuffling passes) for each valid design (advantages
# normalized per minibatch or over the rollout, with either standard deviation) and, when
# none matches, for the typical mistakes. In the training case the trusted side collects
# every rollout with the current weights (the course's trainer), sends weights and rollout
# to the student's side, loads the weights that come back, and at the end evaluates the
# policy itself: no score depends on a number the student's side reports about itself.

HIDDEN = (64, 64)
MARGIN = 250.0  # the training case: trained minus untrained mean return, on the same starts (RESULTS:
# the reference gained 362-1038 on 120 grader-drawn cases, an update that ascends its loss at most 111 on 50)
TOL = 1e-3  # largest weight difference, relative to the largest change the update makes
GROUPS = (("mu.", "the policy network μ_θ"), ("_log_std", "the policy's log σ"),
          ("v.", "the value network V_φ"))


def _rollout_inputs(n=256, obs_dim=3, act_dim=1, n_epochs=4, batch_size=64, clip=0.2, clip_value=None,
                    vf_coef=0.5, ent_coef=0.0, max_grad_norm=0.5, lr=3e-3):
    """A rollout of ``n`` samples from a random policy network, with targets y = Â + V_old (eq. 33)."""
    def make(rng):
        import torch

        from course_lib.algos.ppo import ActorCritic

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**31)))
            net = ActorCritic(obs_dim, act_dim, hidden=HIDDEN)
        with torch.no_grad():
            net.mu[-1].weight.mul_(30.0)  # a policy that depends on the state: ratios move
            obs = torch.as_tensor(rng.normal(size=(n, obs_dim)), dtype=torch.float32)
            d = net.dist(obs)
            act = d.mean + d.stddev * torch.as_tensor(rng.normal(size=(n, act_dim)), dtype=torch.float32)
            old_log_prob = net.log_prob(obs, act)
            old_values = net.value(obs)
        advantages = torch.as_tensor(rng.normal(1.0, 3.0, size=n), dtype=torch.float32)  # not normalized
        return {"state": {k: v.numpy().copy() for k, v in net.state_dict().items()},
                "shape": [obs_dim, act_dim], "hidden": list(HIDDEN), "lr": lr, "optimizer": None,
                "rollout": {"obs": obs.numpy(), "act": act.numpy(), "old_log_prob": old_log_prob.numpy(),
                            "old_values": old_values.numpy(), "advantages": advantages.numpy(),
                            "returns": (advantages + old_values).numpy()},
                "n_epochs": n_epochs, "batch_size": batch_size, "clip": clip, "clip_value": clip_value,
                "vf_coef": vf_coef, "ent_coef": ent_coef, "max_grad_norm": max_grad_norm,
                "seed": int(rng.integers(2**31))}
    return make


@dataclass(frozen=True)
class _Design:
    """One way of writing the update; the defaults are the lecture's (and ``ppo.train``'s)."""

    norm: str = "minibatch"  # advantages normalized per "minibatch", over the "rollout", or "none"
    unbiased: bool = True  # the standard deviation with n − 1 (torch's default) or n (numpy's)
    ratio: str = "exp"  # "exp" of the log-ratio, the "quotient" of log-probs, or the "log"-ratio itself
    pessimism: str = "min"  # of the two surrogate terms
    old: str = "rollout"  # old log-probs from the "rollout", recomputed every "epoch", or every "step"
    value_target: str = "returns"  # the rollout's returns, or "normalized" advantages + V_old
    value_clip: str = "given"  # ε of the value loss: "given", "none", or the policy's ε ("policy")
    value_sign: float = 1.0
    entropy_sign: float = -1.0
    zero_grad: bool = True
    clip_grad: bool = True
    aligned: bool = True  # every array of the rollout shuffled with the same permutation


VALID = (_Design(), _Design(unbiased=False), _Design(norm="rollout"), _Design(norm="rollout", unbiased=False))

MISTAKES = (
    ("does not normalize the advantages (the lecture normalizes them to mean 0 and standard "
     "deviation 1, per minibatch or over the rollout)", {"norm": "none"}),
    ("computes the ratio as log π_θ / log π_θold; the ratio of probabilities is the exponential of "
     "the *difference* of the log-probabilities (eq. 26)", {"ratio": "quotient"}),
    ("uses the log-ratio log π_θ − log π_θold as the ratio; the ratio is its exponential (eq. 26)",
     {"ratio": "log"}),
    ("takes the larger of the two surrogate terms; L^CLIP takes the smaller, the pessimistic "
     "bound (eq. 27)", {"pessimism": "max"}),
    ("recomputes the old log-probabilities from the network at the start of every epoch: π_θold is "
     "the policy that collected the rollout, fixed for all epochs, or the ratio never leaves the clip "
     "range for long", {"old": "epoch"}),
    ("uses the current log-probabilities (detached) as the old ones: the ratio is then always 1 and "
     "nothing is ever clipped; π_θold is the policy that collected the rollout", {"old": "step"}),
    ("regresses the values on the normalized advantages plus V_old; the value targets are the "
     "rollout's returns, unnormalized (eq. 33)", {"value_target": "normalized"}),
    ("ignores clip_value: with a number the value loss is clipped (eq. 35)", {"value_clip": "none"}),
    ("clips the value loss with the policy's ε; the value loss has its own, clip_value (None: no "
     "clipping, eq. 34)", {"value_clip": "policy"}),
    ("subtracts the value loss: the critic must *minimize* it, so it enters the loss with + c_v",
     {"value_sign": -1.0}),
    ("adds the entropy bonus to the loss: we minimize −L^CLIP + c_v L^V − c_e H, so a larger "
     "entropy must *lower* the loss", {"entropy_sign": 1.0}),
    ("never resets the gradients: without optimizer.zero_grad() before backward() they add up "
     "over the steps", {"zero_grad": False}),
    ("does not clip the gradient norm to max_grad_norm (after backward, before the step)",
     {"clip_grad": False}),
    ("shuffles the observations but not the other arrays of the rollout: every array must be "
     "indexed with the same minibatch indices", {"aligned": False}),
)


def _normalize(x, unbiased: bool):
    return (x - x.mean()) / (x.std(correction=1 if unbiased else 0) + 1e-8)


def _replay(inp: dict, steps: list, d: _Design) -> dict:
    """The update with design ``d``, one gradient step per entry of ``steps`` (sample indices)."""
    import torch
    from torch import nn

    from course_lib.algos import ppo

    net = run._network(inp)
    opt = run._optimizer(net, inp)
    R = {k: torch.as_tensor(np.asarray(inp["rollout"][k], dtype=np.float32)) for k in run.ROLLOUT_KEYS}
    bs, clip = int(inp["batch_size"]), inp["clip"]
    per_epoch = len(R["obs"]) // bs
    clip_value = {"given": inp["clip_value"], "none": None, "policy": clip}[d.value_clip]
    adv_all = _normalize(R["advantages"], d.unbiased) if d.norm == "rollout" else R["advantages"]
    old_all = R["old_log_prob"]
    for k, idx in enumerate(steps):
        idx = torch.as_tensor(np.asarray(idx, dtype=np.int64))
        if d.old == "epoch" and k % per_epoch == 0:
            with torch.no_grad():
                old_all = net.log_prob(R["obs"], R["act"])
        j = k % per_epoch
        other = idx if d.aligned else torch.arange(j * bs, (j + 1) * bs)
        log_prob = net.log_prob(R["obs"][idx], R["act"][other])
        adv = _normalize(adv_all[other], d.unbiased) if d.norm == "minibatch" else adv_all[other]
        old = log_prob.detach() if d.old == "step" else old_all[other]
        if d.ratio == "exp" and d.pessimism == "min":
            policy_loss = ppo.clipped_surrogate_loss(log_prob, old, adv, clip)
        else:
            if d.ratio == "exp":
                r = torch.exp(log_prob - old)
            else:
                r = log_prob / old if d.ratio == "quotient" else log_prob - old
            pick = torch.min if d.pessimism == "min" else torch.max
            policy_loss = -pick(r * adv, torch.clamp(r, 1 - clip, 1 + clip) * adv).mean()
        old_values = R["old_values"][other]
        target = R["returns"][other] if d.value_target == "returns" else adv + old_values
        value_loss = ppo.clipped_value_loss(net.value(R["obs"][idx]), old_values, target, clip_value)
        loss = (policy_loss + d.value_sign * inp["vf_coef"] * value_loss
                + d.entropy_sign * inp["ent_coef"] * net.entropy())
        if d.zero_grad:
            opt.zero_grad()
        loss.backward()
        if d.clip_grad:
            nn.utils.clip_grad_norm_(net.parameters(), inp["max_grad_norm"])
        opt.step()
    return run._weights(net)


def _distance(mine: dict, ref: dict, start: dict, prefix: str = "") -> float:
    """Largest weight difference, relative to the largest change of the reference update."""
    keys = [k for k in ref if k.startswith(prefix)]
    diff = max(float(np.abs(np.asarray(mine[k], dtype=float) - ref[k]).max()) for k in keys)
    moved = max(float(np.abs(ref[k] - np.asarray(start[k], dtype=float)).max()) for k in keys)
    return diff / max(moved, 1e-12)


def _read_weights(got, start: dict) -> tuple[dict | None, str | None]:
    """The weights the student's side returned, checked against the network's parameters."""
    weights = got.get("weights") if isinstance(got, dict) else None
    if not isinstance(weights, dict):
        return None, "the check could not read the network's weights after your update"
    if set(weights) != set(start):
        changed = ", ".join(sorted(set(weights) ^ set(start)))
        return None, (f"the network's parameters changed names ({changed}): update the network "
                      "you are given in place")
    for k, w in start.items():
        got_w = weights[k]
        if not isinstance(got_w, np.ndarray) or got_w.shape != np.shape(w) or got_w.dtype.kind != "f":
            return None, (f"the parameter {k} came back as something other than an array of shape "
                          f"{np.shape(w)}")
        if not np.isfinite(got_w).all():
            return None, (f"after your update the parameter {k} is not finite (NaN or infinite): "
                          "a loss that diverged, or a division by a zero standard deviation?")
    return weights, None


def _structure(inp: dict, steps: list, unknown: int) -> str | None:
    """Are the gradient steps ``n_epochs`` passes over shuffled minibatches of the rollout?"""
    n, bs, E = len(inp["rollout"]["obs"]), int(inp["batch_size"]), int(inp["n_epochs"])
    per_epoch = n // bs
    setup = f"({n} samples, minibatches of {bs}, {E} epochs: {E * per_epoch} gradient steps)"
    if unknown:
        return (f"the network was evaluated (with gradient) on {unknown} observations that are not "
                "rows of the rollout: evaluate the policy and the value on the rollout's observations, "
                "as they are")
    if not steps:
        return "your update never called optimizer.step(): the weights did not move " + setup
    sizes = [len(s) for s in steps]
    if 0 in sizes:
        k = sizes.index(0)
        return (f"gradient step {k + 1} used no sample: no output of the network received a gradient "
                "before that optimizer.step() (a step without a backward pass?) " + setup)
    if len(steps) != E * per_epoch:
        text = f"your update took {len(steps)} gradient steps; expected {E * per_epoch} {setup}"
        if len(steps) == per_epoch:
            text += ". It looks like a single epoch: pass over the rollout n_epochs times"
        elif len(steps) == E:
            text += (". It looks like one step per epoch on the whole rollout: split each epoch into "
                     "minibatches")
        return text
    if any(s != bs for s in sizes):
        k = next(i for i, s in enumerate(sizes) if s != bs)
        text = (f"gradient step {k + 1} used {sizes[k]} different samples; expected a minibatch of "
                f"{bs} {setup}")
        if sizes[k] == n:
            text += (". If the log-probabilities or values of the whole rollout were computed once and then "
                     "sliced, they are stale after the first step: compute them per minibatch")
        return text
    for e in range(E):
        epoch = np.concatenate(steps[e * per_epoch:(e + 1) * per_epoch])
        if len(np.unique(epoch)) != n:
            missing = np.setdiff1d(np.arange(n), epoch)
            return (f"in epoch {e + 1}, {len(missing)} samples were never used (e.g. sample "
                    f"{int(missing[0])}) and others more than once: an epoch uses every sample exactly "
                    "once (shuffle the indices, then cut them into minibatches)")
    if all(np.array_equal(np.sort(s), np.arange(j * bs, (j + 1) * bs))
           for j, s in enumerate(steps[:per_epoch])):
        return ("the minibatches are consecutive slices of the rollout in its original order: shuffle "
                "the sample indices at the start of every epoch (a rollout's consecutive steps are "
                "strongly correlated)")
    if E > 1 and all(np.array_equal(np.sort(steps[k]), np.sort(steps[k % per_epoch]))
                     for k in range(len(steps))):
        return ("every epoch uses the same minibatches in the same order: draw a new permutation at "
                "the start of each epoch")
    return None


def _judge_rollout(inp, got):
    start = inp["state"]
    weights, msg = _read_weights(got, start)
    if msg:
        return msg
    if all(np.array_equal(weights[k], start[k]) for k in start):
        return "the network's weights did not change: did you call optimizer.step()?"
    steps = got.get("steps")
    if not isinstance(steps, list) or not all(isinstance(s, np.ndarray) and s.dtype.kind == "i"
                                              for s in steps):
        return "the check could not read which samples your gradient steps used"
    unknown = got.get("unknown_rows", 0)
    msg = _structure(inp, steps, unknown if isinstance(unknown, int) else 1)
    if msg:
        return msg
    if min(_distance(weights, _replay(inp, steps, d), start) for d in VALID) <= TOL:
        return None
    ref = _replay(inp, steps, VALID[0])
    parts = [(label, _distance(weights, ref, start, prefix)) for prefix, label in GROUPS]
    wrong = [label for label, dist in parts if dist > TOL]
    text = (f"your update used every sample as it should, but after its {len(steps)} gradient steps the "
            f"weights differ from the reference update on the same minibatches (by up to "
            f"{100 * _distance(weights, ref, start):.0f} % of the change the update makes; wrong: "
            f"{', '.join(wrong) if wrong else 'all parameters a little'})")
    for name, change in MISTAKES:
        for base in VALID[::2]:
            if _distance(weights, _replay(inp, steps, dataclasses.replace(base, **change)), start) <= TOL:
                return f"{text}. It looks like your update {name}"
    if wrong == [GROUPS[2][1]]:
        text += ". Only the value network is off: look at the value loss and its targets"
    elif GROUPS[2][1] not in wrong:
        text += ". The value network is right: look at the policy's part of the loss"
    return text


# -- 4-3 inside a training loop ------------------------------------------------------------------
#
# The trusted side runs PPO on the pendulum: it collects every rollout with the current weights
# (the steps of ``ppo.train``: normalized observations, scaled rewards, GAE of lecture 02), sends
# weights, Adam's state and the rollout to the student's side, loads what comes back, and in the
# end evaluates the deterministic policy itself, on starts the student's side never sees.

PENDULUM = dict(env_id="Pendulum-v1", n_envs=16, n_steps=128, gamma=0.95, lam=0.95, lr=2e-3,
                n_epochs=10, batch_size=512, clip=0.2, clip_value=None, vf_coef=0.5, ent_coef=0.0,
                max_grad_norm=0.5)


def _training_inputs(updates: int, margin: float, episodes: int = 10):
    def make(rng):
        return {"seed": int(rng.integers(2**20)), "updates": updates, "margin": margin,
                "episodes": episodes, "eval_seed": int(rng.integers(2**20, 2**21))}
    return make


def train_pendulum(call, seed: int, updates: int, curve: list | None = None):
    """PPO on the pendulum with ``call(inputs) -> {"weights", "optimizer"}`` as its update.

    ``call`` gets what :func:`course_lib.grading.runners.ex04_ppo.update` expects; returns the
    trained :class:`~course_lib.algos.ppo.PPOAgent` (the lr falls linearly to zero over
    ``updates``, as ``PPOConfig(anneal_lr=True)``) or a message if a result could not be read.
    ``curve``, if given, gets the mean return of the episodes that ended in each rollout.
    """
    import torch

    from course_lib.algos import ppo
    from course_lib.algos.gae import compute_gae_torch

    c = PENDULUM
    N, T = c["n_envs"], c["n_steps"]
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    env = ppo.make_vec_env(c["env_id"], N, seed)
    low, high = env.single_action_space.low, env.single_action_space.high
    net = ppo.ActorCritic(3, 1, HIDDEN)
    obs_norm, ret_rms, running = ppo.ObsNormalizer(3), ppo.RunningMeanStd(), np.zeros(N)
    optimizer = None
    obs = obs_norm(env.reset(seed=[seed + i for i in range(N)])[0], update=True)
    ep_ret = np.zeros(N)
    try:
        for k in range(updates):
            R = {key: [] for key in ("obs", "act", "old_log_prob", "rew", "val", "next_val", "term", "trunc")}
            finished = []
            for _t in range(T):
                x = torch.as_tensor(obs)
                with torch.no_grad():
                    a, logp = net.sample(x, gen)
                    v = net.value(x)
                raw, r, term, trunc, info = env.step(np.clip(a.numpy(), low, high))
                done = term | trunc
                ep_ret += r
                finished += list(ep_ret[done])
                ep_ret[done] = 0.0
                running = running * c["gamma"] + r  # rewards scaled by the return's std
                ret_rms.update(running)
                running[done] = 0.0
                obs = obs_norm(raw, update=True)
                nxt = obs.copy()
                if done.any():  # bootstrap a truncated episode from its final observation
                    idx = np.flatnonzero(done)
                    nxt[idx] = obs_norm(np.stack(info["final_obs"][idx]))
                with torch.no_grad():
                    next_v = net.value(torch.as_tensor(nxt))
                for key, val in (("obs", x), ("act", a), ("old_log_prob", logp), ("val", v),
                                 ("next_val", next_v), ("rew", r / np.sqrt(ret_rms.var + 1e-8)),
                                 ("term", term), ("trunc", trunc)):
                    R[key].append(torch.as_tensor(val))
            if curve is not None:
                curve.append(float(np.mean(finished)) if finished else float("nan"))
            S = {key: torch.stack(val) for key, val in R.items()}
            adv, ret = compute_gae_torch(S["rew"].float(), S["val"], S["next_val"], S["term"], S["trunc"],
                                         c["gamma"], c["lam"])
            rollout = {"obs": S["obs"].reshape(N * T, 3).numpy(), "act": S["act"].reshape(N * T, 1).numpy(),
                       "old_log_prob": S["old_log_prob"].reshape(-1).numpy(),
                       "old_values": S["val"].reshape(-1).numpy(), "advantages": adv.reshape(-1).numpy(),
                       "returns": ret.reshape(-1).numpy()}
            start = {name: w.detach().numpy().copy() for name, w in net.state_dict().items()}
            got = call({"state": start, "shape": [3, 1], "hidden": list(HIDDEN),
                        "lr": c["lr"] * (1.0 - k / updates), "optimizer": optimizer, "rollout": rollout,
                        **{h: c[h] for h in run.HYPER}, "seed": seed + k})
            weights, msg = _read_weights(got, start)
            if msg:
                return f"after update {k + 1}: {msg}"
            optimizer = got.get("optimizer") if isinstance(got, dict) else None
            net.load_state_dict({name: torch.as_tensor(w) for name, w in weights.items()})
    finally:
        env.close()
    return ppo.PPOAgent(net, obs_norm, ppo.PPOConfig(env_id=c["env_id"], n_envs=N, n_steps=T), low, high)


def pendulum_gain(inp, call) -> tuple[float, float] | str:
    """The training case's figures: the mean deterministic return of the untrained and of the
    trained policy on the same starts (or a message if the update's result was unreadable)."""
    import torch

    from course_lib.algos import ppo

    agent = train_pendulum(call, inp["seed"], inp["updates"])
    if isinstance(agent, str):
        return agent
    torch.manual_seed(inp["seed"])  # the network train_pendulum started from
    untrained = ppo.PPOAgent(ppo.ActorCritic(3, 1, HIDDEN), ppo.ObsNormalizer(3, False), agent.config,
                             agent.action_low, agent.action_high)
    before = float(ppo.evaluate(untrained, episodes=inp["episodes"], seed=inp["eval_seed"]).mean())
    after = float(ppo.evaluate(agent, episodes=inp["episodes"], seed=inp["eval_seed"]).mean())
    return before, after


def _drive_training(inp, call):
    figures = pendulum_gain(inp, call)
    if isinstance(figures, str):
        return figures
    before, after = figures
    if after >= before + inp["margin"]:
        return None
    steps = inp["updates"] * PENDULUM["n_envs"] * PENDULUM["n_steps"]
    return (f"PPO with your update does not learn the pendulum: after {steps} steps ({inp['updates']} "
            f"updates) its deterministic policy scores {after:.0f} on average over {inp['episodes']} "
            f"episodes, the untrained one {before:.0f} on the same starts; the reference gains more "
            f"than {inp['margin']:.0f} on every seed we tried. Check the signs of the losses, the "
            "advantage normalization, and that every epoch reuses the rollout's old log-probabilities")


UPDATE = Exercise(
    id="4-3", title="the complete PPO update", function="ppo_update",
    hints=(
        "One PPO update reuses one rollout for n_epochs passes. Each pass shuffles the samples "
        "and cuts them into minibatches of batch_size; every minibatch gives one gradient step "
        "on its total loss: your 4-1 surrogate loss on the minibatch's advantages normalized to "
        "mean 0 and standard deviation 1, plus c_v times your 4-2 value loss (targets: the "
        "rollout's returns), minus c_e times the entropy. The old log-probabilities are the "
        "rollout's, the same for every epoch; the log-probabilities and values with gradient "
        "are computed anew for each minibatch, because the network changes after every step.",
        "Structure: a loop over the epochs; inside it, a random permutation of the sample "
        "indices (torch.randperm with the generator you are given) and a loop over its slices "
        "of batch_size; per slice: select the same indices from every array of the rollout, "
        "normalize the advantages, evaluate net.log_prob and net.value on the minibatch, form "
        "the total loss, then clear the gradients, back-propagate, clip the gradient norm "
        "(torch has a utility for it) and take the optimizer step.",
    ),
    references=(f"{PPO}:ppo_minibatch_update", f"{PPO}:ppo_loss", f"{PPO}:_gradient_step",
                f"{PPO}:compiled_minibatch_update",
                f"{PPO}:clipped_surrogate_loss", f"{PPO}:clipped_value_loss"),
    cases=(
        Case("a fixed rollout: 256 samples, 4 epochs of minibatches of 64", _rollout_inputs(),
             run.traced_update, _judge_rollout),
        Case("a fixed rollout with clip_value = 0.2 and an entropy bonus of 0.01",
             _rollout_inputs(n=192, obs_dim=5, act_dim=2, n_epochs=3, batch_size=32, clip=0.15,
                             clip_value=0.2, ent_coef=0.01),
             run.traced_update, _judge_rollout),
        Case("PPO with your update learns the pendulum (40,960 steps)",
             _training_inputs(updates=20, margin=MARGIN), run.update, drive=_drive_training,
             scope="grader"),  # the notebook's last cell runs it for the student, with a curve
    ),
)

EXERCISES = (SURROGATE, VALUE, UPDATE)
