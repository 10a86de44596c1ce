"""Checks of Exercise 9 (lecture 09, multi-task consensus actor–critic), the trusted side.

9-1 the actor's local step and consensus step (eqs. 9.15/9.18 and 9.19), 9-2 the ETD(λ)
variant's actor traces (eqs. 9.11–9.14), 9-3 an outcome-graded design: actor features with at
most three dimensions that the consensus actor–critic, under a fixed budget, turns into a
near-optimal policy for the averaged task. Judges compare with
:mod:`course_lib.algos.distributed_ac` and, when a wrong answer equals a typical mistake, say
which one; 9-3 is judged on what the learner achieves with the student's features, measured
exactly from the models. How the student's functions are called is in
:mod:`course_lib.grading.runners.ex09_distributed_ac`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from course_lib.algos import distributed_ac as ref
from course_lib.algos import distributed_td as D7
from course_lib.grading.core import Case, Exercise, check_array, fmt
from course_lib.grading.runners import ex09_distributed_ac as run

DAC = "course_lib.algos.distributed_ac"
DTD = "course_lib.algos.distributed_td"


def _where(idx):
    text = f"run {idx[0]}, agent {idx[1]}"
    return text + (f", component {idx[2]}" if len(idx) > 2 else "")


# ------------------------------------------------------------------------------------------
# 9-1 the actor's step and the consensus step
# ------------------------------------------------------------------------------------------


def _step_inputs(kind="random", R=4, N=5, L=6, scaled=False):
    def make(rng):
        if kind == "identity":
            A = np.broadcast_to(np.eye(N), (R, N, N)).copy()
        elif kind == "equal":
            A = np.full((R, N, N), 1.0 / N)
        else:
            adj = D7.make_topology("random", N, p_edge=0.5, seed=int(rng.integers(1000)))
            A = D7.consensus_matrices(adj, R, rng, p_link=0.8)
        scale = rng.uniform(0.5, 2.0, size=N).round(3) if scaled else np.ones(N)
        return {"w": rng.normal(size=(R, N, L)).round(3), "step": rng.normal(size=(R, N, L)).round(3),
                "beta": float(round(rng.uniform(0.01, 0.5), 3)), "scale": scale, "A": A}
    return make


def _step_variant(inp, mistake=None):
    w, d, beta = np.asarray(inp["w"]), np.asarray(inp["step"]), inp["beta"]
    s, A = np.asarray(inp["scale"])[None, :, None], np.asarray(inp["A"])
    local = beta * s * d
    if mistake == "no scale":
        local = beta * d
    elif mistake == "divided by the scale":
        local = beta * d / s
    elif mistake == "no step size":
        local = s * d
    if mistake == "averaged before the step":
        return A @ w + local
    if mistake == "only the step averaged":
        return w + A @ local
    if mistake == "no consensus":
        return w + local
    if mistake == "transposed":
        return np.swapaxes(A, 1, 2) @ (w + local)
    if mistake == "one matrix for all runs":
        return A[0] @ (w + local)
    return A @ (w + local)


STEP_MISTAKES = {
    "averaged before the step": "each agent first makes its local step, w̃ = w + β c/π ρδε̃ "
                                "(9.15), and then averages the *new* parameters w̃ of its "
                                "neighbours (9.19)",
    "only the step averaged": "the agents average their whole new parameters w̃, not only the "
                              "increments",
    "no consensus": "after the local step comes the consensus step (9.19): agent i's new "
                    "parameters are the a_ij-weighted average of its neighbours' w̃_j",
    "transposed": "agent i averages with row i of A_t, Σ_j a_ij w̃_j, whose weights sum to 1; "
                  "you used column i",
    "one matrix for all runs": "every run has its own random matrix A_t",
    "no scale": "agent i's step is scaled by its own factor c^i/π^i (scale[i]) before the "
                "averaging, so that the network ascends Σ c^i J^i",
    "divided by the scale": "multiply agent i's step by scale[i] = c^i/π^i, do not divide",
    "no step size": "the local step is β times the agent's direction",
}


def _judge_step(inp, got):
    expected = _step_variant(inp)
    msg = check_array(got, expected, "w after the step and the consensus", atol=1e-9, where=_where)
    if msg is None:
        return None
    if np.shape(got) != expected.shape:
        return msg
    for name, text in STEP_MISTAKES.items():
        if np.allclose(got, _step_variant(inp, name), atol=1e-9):
            return f"{msg}. It looks like a typical mistake: {text}"
    return f"{msg} (β = {inp['beta']}, scale = {fmt(np.asarray(inp['scale']))})"


ACTOR_STEP = Exercise(
    id="9-1", title="the actor's step and the consensus step", function="consensus_actor_step",
    hints=(
        "Two parts, in this order. Part 1, local (9.15): every agent moves its own actor "
        "parameters along its own sampled direction, by the slow step size β times its own "
        "scale c^i/π^i. Part 2, consensus (9.19): every agent replaces its parameters by the "
        "weighted average of its neighbours' *new* parameters, with the weights of its row of "
        "that run's random row-stochastic matrix.",
        "Structure: (1) the scale is one number per agent: give it axes so that it multiplies "
        "agent i's whole direction vector, in every run; (2) w̃ from w, β, the scaled "
        "direction; (3) for every run, that run's matrix times that run's stack of w̃ "
        "(agents × parameters): one batched matrix product; return it.",
    ),
    references=(f"{DAC}:actor_consensus_step", f"{DTD}:consensus_step"),
    cases=(
        Case("A_t = I: only the local step", _step_inputs("identity"), run.actor_step, _judge_step),
        Case("equal weights 1/N: every agent gets the mean", _step_inputs("equal"), run.actor_step,
             _judge_step),
        Case("random row-stochastic A_t, 4 runs", _step_inputs(), run.actor_step, _judge_step),
        Case("agents with different scales c^i/π^i", _step_inputs(scaled=True), run.actor_step,
             _judge_step),
        Case("one run, two agents", _step_inputs(R=1, N=2, L=3, scaled=True), run.actor_step,
             _judge_step),
    ),
)

# ------------------------------------------------------------------------------------------
# 9-2 the ETD(λ) variant's actor traces
# ------------------------------------------------------------------------------------------


def _trace_inputs(R=5, N=4, L=6, lam=0.5, episode_start=False):
    def make(rng):
        shape = (R, N)
        g = np.zeros(shape) if episode_start else np.where(rng.random(shape) < 0.25, 0.0, 0.65)
        return {
            "eps": rng.normal(size=(*shape, L)).round(3), "mu": rng.normal(size=(*shape, L)).round(3),
            "f": rng.uniform(1.0, 4.0, size=shape).round(3), "m": rng.uniform(1.0, 3.0, size=shape).round(3),
            "rho_prev": rng.uniform(0.2, 2.2, size=shape).round(3), "gamma_n": g, "lam": float(lam),
            "glp": rng.normal(size=(*shape, L)).round(3), "glp_prev": rng.normal(size=(*shape, L)).round(3),
        }
    return make


def _trace_variant(inp, mistake=None):
    x = {k: np.asarray(v, dtype=float) if not np.isscalar(v) else float(v) for k, v in inp.items()}
    eps, mu, f, m, lam = x["eps"], x["mu"], x["f"], x["m"], x["lam"]
    decay = x["gamma_n"] * x["rho_prev"]
    if mistake == "decay without ρ":
        decay = x["gamma_n"]
    m_new = 1.0 + decay * (m - lam)
    if mistake == "m̃ without −λ":
        m_new = 1.0 + decay * m
    f_new = m_new + decay * lam * f
    if mistake == "f̃ without λ":
        f_new = m_new + decay * f
    score_prev = x["glp"] if mistake == "current score in μ̃" else x["glp_prev"]
    m_in_mu = m_new if mistake == "new m̃ in μ̃" else m
    mu_new = decay[..., None] * ((m_in_mu - lam)[..., None] * score_prev + mu)
    if mistake == "the slide's f̃ in μ̃":
        mu_new = f_new[..., None] + mu_new
    eps_decay = decay if mistake == "the slide's decay γρ" else decay * lam
    f_in_eps = f if mistake == "old f̃ in ε̃" else f_new
    eps_new = f_in_eps[..., None] * x["glp"] + mu_new + eps_decay[..., None] * eps
    return eps_new, mu_new, f_new, m_new


TRACE_MISTAKES = {
    "the slide's decay γρ": "ε̃ decays like the critic's trace, by γλρ_{t-1} (9.14); with the "
                            "slide's γρ_{t-1} the μ̃ term biases the step unless the critic is exact",
    "current score in μ̃": "μ̃_t = ∇_w m̃_t comes from differentiating ρ_{t-1} in (9.11), so it "
                          "uses the *previous* step's score ∇log π(a_{t-1}|s_{t-1}) (glp_prev)",
    "new m̃ in μ̃": "the bracket of (9.13) holds the *previous* emphasis m̃_{t-1} (the argument m), "
                  "as in the recursion (9.11) it differentiates",
    "the slide's f̃ in μ̃": "the slide's μ̃ line starts with f̃_t +, a scalar added to a vector; "
                          "μ̃_t is the derivative of m̃_t, the bracket alone (9.13)",
    "f̃ without λ": "f̃ (9.12) carries the previous f̃ with γρ_{t-1}λ",
    "m̃ without −λ": "(9.11) is m̃_t = 1 + γρ_{t-1}(m̃_{t-1} − λ)",
    "decay without ρ": "every trace is carried over with the previous importance ratio ρ_{t-1} "
                       "(and γ_t, 0 at an episode's start)",
    "old f̃ in ε̃": "the new ε̃ uses the new f̃_t of (9.12)",
}


def _judge_trace(inp, got):
    expected = _trace_variant(inp)
    names = ("ε̃ (eps)", "μ̃ (mu)", "f̃ (f)", "m̃ (m)")
    msgs = [check_array(g, e, n, atol=1e-8, rtol=1e-7, where=_where) for g, e, n in zip(got, expected, names)]
    bad = [m for m in msgs if m]
    if not bad:
        return None
    if all(np.shape(g) == np.shape(e) for g, e in zip(got, expected)):
        for name, text in TRACE_MISTAKES.items():
            if all(np.allclose(g, w, atol=1e-8) for g, w in zip(got, _trace_variant(inp, name))):
                return f"{bad[0]}. It looks like a typical mistake: {text}"
    return bad[0] + f" (λ = {inp['lam']})"


ACTOR_TRACE = Exercise(
    id="9-2", title="the actor's traces (ETD(λ) variant)", function="etd_actor_trace",
    hints=(
        "Four recursions, each carried over from the previous step with γ_t ρ_{t-1} (γ_t = 0 at "
        "an episode's start resets them): the emphasis m̃ (9.11), the scalar trace f̃ (9.12) "
        "built on the *new* m̃, the vector μ̃ (9.13), which is the derivative of m̃ and so "
        "uses the *previous* m̃ and the *previous* score, and ε̃ (9.14), which decays like the "
        "critic's trace. Mind the slide's slips in (9.13) and (9.14).",
        "Structure: (1) the common factor γ_t ρ_{t-1}, one number per agent; (2) new m̃ from "
        "the old one; (3) new f̃ from the new m̃ and the old f̃; (4) new μ̃ from the old m̃, "
        "the previous score and the old μ̃ (per-agent scalars get a trailing axis to multiply "
        "vectors); (5) new ε̃ from the new f̃, the current score, the new μ̃ and the old ε̃. "
        "Return the four new values in the order (ε̃, μ̃, f̃, m̃).",
    ),
    references=(f"{DAC}:etd_actor_trace", f"{DAC}:gtd1_actor_trace", f"{DAC}:slide_etd_actor_trace"),
    cases=(
        Case("one run, one agent", _trace_inputs(R=1, N=1, L=3), run.actor_trace, _judge_trace),
        Case("5 runs × 4 agents, some episode starts", _trace_inputs(), run.actor_trace, _judge_trace),
        Case("every agent starts an episode (γ_t = 0)", _trace_inputs(episode_start=True),
             run.actor_trace, _judge_trace),
        Case("λ = 0", _trace_inputs(lam=0.0), run.actor_trace, _judge_trace),
        Case("λ = 1 (m̃ = 1, μ̃ = 0)", _trace_inputs(lam=1.0), run.actor_trace, _judge_trace),
    ),
)

# ------------------------------------------------------------------------------------------
# 9-3 design the actor's features (outcome-graded)
# ------------------------------------------------------------------------------------------

MAX_FEATURES = 3
BAR = 0.05  # the median run must close 95 % of the gap from the uniform policy to J*
#: Runs per case. Even with the model features 4-9 % of single runs end far from J* (some worse
#: than the uniform policy) on tasks whose optimum exits late, so a median of 4 runs failed a
#: correct design in about 1 case in 23 at 9 %; that of 12 runs fails in about 1 in 3300
#: (binomial; benchmarks/ex09_features.py --traps, benchmarks/RESULTS.md "Exercise 9-3's cases").
N_RUNS = 12
STEPS = dict(alpha=0.2, beta=0.1, n0=5000.0, kappa_alpha=0.6, kappa_beta=0.7)
OTHER_TASKS = {"p_exit_move": (0.9, 0.9, 0.7, 0.9, 1.0), "exit_reward": (-1.0, -1.02, -1.05, -1.05, -1.02),
               "behaviour_p_exit": (0.5, 0.45, 0.5, 0.55, 0.45), "gamma": 0.65}  # optimum: exit from 7


def _first_exit(policy):
    exits = np.flatnonzero(np.asarray(policy)[:-1] == 1)
    return int(exits[0]) + 1 if exits.size else None


def _tasks_inputs(tasks, n_steps, n_runs):
    def make(rng):
        return {**{k: list(v) if isinstance(v, tuple) else v for k, v in tasks.items()},
                "n_steps": n_steps, "n_runs": n_runs, "seed": int(rng.integers(2**31))}
    return make


def _secret_tasks_inputs(n_steps, n_runs):
    """Five drivers drawn for the grader: their averaged optimum is a single exit position."""
    def make(rng):
        while True:
            tasks = {"p_exit_move": rng.choice([0.6, 0.7, 0.8, 0.9, 1.0], 5).tolist(),
                     "exit_reward": rng.choice([-1.0, -1.02, -1.05, -1.1, -1.15, -1.2], 5).tolist(),
                     "behaviour_p_exit": rng.choice([0.45, 0.5, 0.55], 5).tolist(), "gamma": 0.65}
            pol = ref.exhaustive_search(ref.highway_tasks(**tasks))["policy"][:-1]
            k = _first_exit(np.append(pol, 0))
            if k is not None and 4 <= k <= 12 and np.all(pol[k - 1:] == 1):
                return {**tasks, "n_steps": n_steps, "n_runs": n_runs, "seed": int(rng.integers(2**31))}
    return make


def _judge_features(inp, got):
    tasks = {k: inp[k] for k in ("p_exit_move", "exit_reward", "behaviour_p_exit", "gamma")}
    prob = ref.highway_tasks(**tasks)
    S = prob.n_states
    Psi = np.asarray(got, dtype=float)
    if Psi.ndim != 3 or Psi.shape[:2] != (S, 2):
        return (f"the features must be an array of shape (S, 2, L) = ({S}, 2, L): ψ(s, a) for every "
                f"state (13 positions and the destination) and both actions; got shape {Psi.shape}")
    L = Psi.shape[2]
    if not 1 <= L <= MAX_FEATURES:
        return (f"use at most {MAX_FEATURES} features (L ≤ {MAX_FEATURES}); yours have L = {L}. "
                "Tabular features would do, but the point is to need fewer")
    if not np.isfinite(Psi).all():
        return "the features contain NaN or infinite values"
    prob = dataclasses.replace(prob, Psi=Psi)
    best = ref.exhaustive_search(prob)
    J_star, k_star = best["J"], _first_exit(best["policy"])
    J0 = float(ref.objective(prob, np.full((S, 2), 0.5)))  # the uniform policy, w = 0
    try:
        h = ref.run_actor_critic(prob, "etd", n_steps=inp["n_steps"], n_runs=inp["n_runs"], p_link=0.8,
                                 record_every=inp["n_steps"], seed=inp["seed"], **STEPS)
    except FloatingPointError:
        return "with your features the actor–critic diverged (non-finite parameters); scale them down"
    gap = (J_star - ref.history_objective(prob, h)[-1].mean(-1)) / (J_star - J0)  # (runs,)
    median = float(np.median(gap))
    if median <= BAR:
        return None
    learned = (ref.exit_probabilities(prob, h["w"][-1]).mean(axis=(0, 1)) > 0.5).astype(int)
    text = (f"after {inp['n_steps']} steps ({inp['n_runs']} runs) the learned policy closes only "
            f"{100 * (1 - median):.0f} % of the gap from the uniform policy to J* (median run; the bar is "
            f"{100 * (1 - BAR):.0f} %). The optimum exits from position {k_star}; your learned greedy "
            f"policy exits from {_first_exit(np.append(learned, 0))}")
    ga = ref.gradient_ascent(prob, n_iter=400, lr=5.0, record_every=400)
    ga_gap = (J_star - ga["J"][-1]) / (J_star - J0)
    if ga_gap > BAR:
        text += (f". Even 400 steps of exact gradient ascent with your features close only "
                 f"{100 * (1 - ga_gap):.0f} % of the gap: either they cannot express a policy close to the "
                 "optimum, or the way there is very long for them")
    else:
        text += (f". Exact gradient ascent with your features closes {100 * (1 - ga_gap):.0f} % of the "
                 "gap, so they can express it: learning is too slow with them (features of small size, "
                 "or that make the policy's logits hard to move, need more steps)")
    return text


FEATURES = Exercise(
    id="9-3", title="design the actor's features", function="design_actor_features",
    hints=(
        "First find the policy the network should learn: the lecture computes the averaged "
        "objective exactly and searches all deterministic policies. Then choose at most three "
        "actor features whose Gibbs policies include that policy (or come very close to it), "
        "and check your design with a short run of the actor–critic and the exact objective. "
        "Every feature is another parameter to learn from noisy samples.",
        "Structure: (1) build the five tasks with the lecture's constructor and the arguments "
        "you are given; (2) search for the best deterministic policy and note where it changes "
        "from highway to exit; (3) a policy that is constant on stretches of road needs one "
        "indicator feature (for the exit action) per stretch; (4) return the array ψ(s, a) of "
        "shape (S, 2, L), zero rows for the destination.",
    ),
    references=(f"{DAC}:block_actor_features",),
    cases=(
        Case("the lecture's five drivers, 12000 steps", _tasks_inputs(
            {"p_exit_move": ref.LECTURE_P_EXIT_MOVE, "exit_reward": ref.LECTURE_EXIT_REWARD,
             "behaviour_p_exit": ref.LECTURE_BEHAVIOUR_P_EXIT, "gamma": ref.LECTURE_GAMMA}, 12_000, N_RUNS),
             run.features, _judge_features),
        Case("five other drivers, 12000 steps", _tasks_inputs(OTHER_TASKS, 12_000, N_RUNS), run.features,
             _judge_features, scope="check"),
        Case("drivers the grader draws, 15000 steps", _secret_tasks_inputs(15_000, N_RUNS), run.features,
             _judge_features, scope="grader"),
    ),
)

EXERCISES = (ACTOR_STEP, ACTOR_TRACE, FEATURES)
