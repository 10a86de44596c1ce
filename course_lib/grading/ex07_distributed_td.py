"""Checks of Exercise 7 (lecture 07, distributed consensus TD(λ)).

7-1 the local ETD(λ) update (eqs. 7.3–7.7), 7-2 the consensus step (eq. 7.10). Judges
compare with :mod:`course_lib.algos.distributed_td` and, when a wrong answer equals a
typical mistake (no importance ratio, a wrong follow-on trace, column- instead of
row-stochastic averaging, ...), say which one.
"""

from __future__ import annotations

import numpy as np

from course_lib.algos import distributed_td as ref
from course_lib.grading.core import Case, Exercise, check_array, fmt

# ------------------------------------------------------------------------------------------
# 7-1 the local ETD(λ) update
# ------------------------------------------------------------------------------------------

ETD_ARGS = ("theta", "e", "f", "rho_prev", "gamma_n", "phi", "phi_next", "r", "gamma_next",
            "rho", "alpha", "lam", "interest")


def _etd_inputs(R=6, N=4, p=5, episode_start=False, lam=0.4):
    def make(rng):
        shape = (R, N)
        g = np.where(rng.random(shape) < 0.25, 0.0, 0.9)  # some transitions start an episode
        return {
            "theta": rng.normal(size=(*shape, p)).round(3),
            "e": rng.normal(size=(*shape, p)).round(3),
            "f": rng.uniform(1.0, 4.0, size=shape).round(3),
            "rho_prev": rng.uniform(0.2, 2.5, size=shape).round(3),
            "gamma_n": np.zeros(shape) if episode_start else g,
            "phi": rng.uniform(0, 1, size=(*shape, p)).round(3),
            "phi_next": rng.uniform(0, 1, size=(*shape, p)).round(3),
            "r": rng.normal(size=shape).round(2),
            "gamma_next": np.where(rng.random(shape) < 0.25, 0.0, 0.9),
            "rho": rng.uniform(0.2, 2.5, size=shape).round(3),
            "alpha": 0.1, "lam": float(lam),
            "interest": rng.uniform(0.5, 1.5, size=shape).round(3),
        }
    return make


def _etd_variant(inp, mistake=None):
    """The reference update, or the update with one typical mistake."""
    x = {k: np.array(v, dtype=float) if not np.isscalar(v) else float(v) for k, v in inp.items()}
    theta, e, f, rho_prev, g_n = x["theta"], x["e"], x["f"], x["rho_prev"], x["gamma_n"]
    phi, phi2, r, g2, rho = x["phi"], x["phi_next"], x["r"], x["gamma_next"], x["rho"]
    alpha, lam, i = x["alpha"], x["lam"], x["interest"]
    trace_rho = rho if mistake == "rho_n in traces" else rho_prev
    f_rho = 1.0 if mistake == "follow-on without ρ" else trace_rho
    f_g = 1.0 if mistake == "follow-on without γ" else g_n
    f_new = f_g * f_rho * f + i
    if mistake == "follow-on with λ":
        f_new = lam * g_n * trace_rho * f + i
    mu = lam * i + (1 - lam) * f_new
    if mistake == "emphasis swapped":
        mu = (1 - lam) * i + lam * f_new
    elif mistake == "no emphasis":
        mu = i
    elif mistake == "emphasis = f":
        mu = f_new
    decay = lam * g_n * trace_rho
    if mistake == "trace without ρ":
        decay = lam * g_n
    e_new = decay[..., None] * e + mu[..., None] * phi
    v, v2 = np.sum(phi * theta, -1), np.sum(phi2 * theta, -1)
    delta = r + g2 * v2 - v
    if mistake == "slide's TD error sign":
        delta = r - g2 * v2 - v
    step = alpha * (1.0 if mistake == "no ρ in the update" else rho) * delta
    theta_new = theta + step[..., None] * e_new
    if mistake == "old trace in the update":
        theta_new = theta + step[..., None] * e
    return theta_new, e_new, f_new


ETD_MISTAKES = {
    "no ρ in the update": "the θ update needs the importance ratio ρ_i(n) of the action just "
                          "taken, eq. (7.4): θ' = θ + α ρ δ e",
    "rho_n in traces": "the traces decay with the *previous* ratio ρ_i(n−1) (rho_prev), not "
                       "ρ_i(n): ρ_i(n) belongs to the transition being learned from",
    "follow-on without ρ": "the follow-on trace (7.5) is f = γ_i(n) ρ_i(n−1) f + ι: it must be "
                           "re-weighted by ρ_i(n−1)",
    "follow-on without γ": "the follow-on trace (7.5) decays with γ_i(n) (gamma_n); at an "
                           "episode start γ_i(n) = 0 resets it to ι",
    "follow-on with λ": "the follow-on trace (7.5) has no λ: f = γ_i(n) ρ_i(n−1) f + ι; λ "
                        "enters through the emphasis (7.6)",
    "emphasis swapped": "the emphasis (7.6) is μ = λ ι + (1 − λ) f, you swapped λ and 1 − λ",
    "no emphasis": "the new trace term is μ φ with the emphasis μ of (7.6), not ι φ (that "
                   "is plain TD(λ)'s trace)",
    "emphasis = f": "the emphasis (7.6) mixes interest and follow-on: μ = λ ι + (1 − λ) f",
    "trace without ρ": "the eligibility trace (7.7) decays with λ γ_i(n) ρ_i(n−1)",
    "slide's TD error sign": "the slide's bracket R − γ'φ'ᵀθ − φᵀθ is a typo; the TD error "
                             "(7.3) is δ = R + γ' φ'ᵀθ − φᵀθ",
    "old trace in the update": "update θ with the *new* trace e_i(n) of (7.7), after adding "
                               "μ φ",
}


def _run_etd(fn, inp):
    args = [np.array(inp[k], dtype=float) if not np.isscalar(inp[k]) else inp[k] for k in ETD_ARGS]
    out = fn(*args)
    if not isinstance(out, (tuple, list)) or len(out) != 3:
        raise TypeError("etd_local_update must return a tuple (theta_prime, e, f), got "
                        f"{type(out).__name__}")
    return [np.asarray(o, dtype=float) for o in out]


def _judge_etd(inp, got):
    expected = _etd_variant(inp)
    names = ("theta_prime", "the trace e", "the follow-on trace f")
    msgs = [check_array(g, x, n, atol=1e-8, rtol=1e-7,
                        where=lambda idx: f"run {idx[0]}, agent {idx[1]}"
                        + (f", component {idx[2]}" if len(idx) > 2 else ""))
            for g, x, n in zip(got, expected, names)]
    bad = [m for m in msgs if m]
    if not bad:
        return None
    shapes_ok = all(np.shape(g) == np.shape(x) for g, x in zip(got, expected))
    if shapes_ok:
        for name, text in ETD_MISTAKES.items():
            wrong = _etd_variant(inp, name)
            if all(np.allclose(g, w, atol=1e-8) for g, w in zip(got, wrong)):
                return f"{bad[0]}. It looks like a typical mistake: {text}"
    return bad[0] + (f" (λ = {inp['lam']}, α = {inp['alpha']})" if shapes_ok else "")


ETD_UPDATE = Exercise(
    id="7-1", title="the local ETD(λ) update", function="etd_local_update",
    hint="in this order: the follow-on trace f (7.5), the emphasis μ from the *new* f (7.6), "
         "the trace e (7.7), the TD error δ with the current θ (7.3), then θ' (7.4); scale "
         "vectors by per-agent scalars with x[..., None] * v and take inner products with "
         "(u * v).sum(-1).",
    cases=(
        Case("one agent, one run", _etd_inputs(R=1, N=1, p=3), _run_etd, _judge_etd),
        Case("6 runs × 4 agents, some episode boundaries", _etd_inputs(), _run_etd, _judge_etd),
        Case("every agent starts an episode (γ_i(n) = 0 resets the traces)",
             _etd_inputs(episode_start=True), _run_etd, _judge_etd),
        Case("λ = 0 (emphasis = follow-on trace)", _etd_inputs(lam=0.0), _run_etd, _judge_etd),
        Case("λ = 1 (emphasis = interest)", _etd_inputs(lam=1.0), _run_etd, _judge_etd),
    ),
)

# ------------------------------------------------------------------------------------------
# 7-2 the consensus step
# ------------------------------------------------------------------------------------------


def _consensus_inputs(kind="random", R=5, N=6, p=4):
    def make(rng):
        theta = rng.normal(size=(R, N, p)).round(3)
        if kind == "identity":
            A = np.broadcast_to(np.eye(N), (R, N, N)).copy()
        elif kind == "equal":
            A = np.full((R, N, N), 1.0 / N)
        else:
            adj = ref.make_topology("random", N, p_edge=0.5, seed=int(rng.integers(1000)))
            A = ref.consensus_matrices(adj, R, rng, p_link=0.8)
        return {"theta_prime": theta, "A": A}
    return make


def _run_consensus(fn, inp):
    return np.asarray(fn(np.array(inp["theta_prime"]), np.array(inp["A"])), dtype=float)


def _consensus_judge(inp, got):
    theta, A = np.asarray(inp["theta_prime"]), np.asarray(inp["A"])
    expected = ref.consensus_step(theta, A)
    msg = check_array(got, expected, "θ after consensus", atol=1e-9,
                      where=lambda idx: f"run {idx[0]}, agent {idx[1]}, component {idx[2]}")
    if msg is None:
        return None
    if np.shape(got) != expected.shape:
        return msg
    wrong = {
        "column-stochastic averaging": (np.swapaxes(A, 1, 2) @ theta,
                                        "you used a_ji instead of a_ij (Aᵀ θ'): agent i averages "
                                        "row i of A(n), θ_i = Σ_j a_ij θ'_j, whose weights sum to 1"),
        "no averaging": (theta, "you returned θ' unchanged; every agent must average its "
                                "neighbours' θ'_j with the weights a_ij"),
        "plain mean": (np.broadcast_to(theta.mean(axis=1, keepdims=True), theta.shape),
                       "you averaged all agents equally; use the weights a_ij of the random "
                       "matrix A(n) (zero for agents that do not communicate with i)"),
        "one matrix for all runs": (A[0] @ theta, "every run has its own A(n): use A[run], e.g. "
                                                  "a batched product A @ theta_prime"),
    }
    for _, (value, text) in wrong.items():
        if np.allclose(got, value, atol=1e-9):
            return f"{msg}. It looks like a typical mistake: {text}"
    i = (0, 0)
    return (f"{msg}; e.g. run 0, agent 0 has weights a_0j = {fmt(A[0, 0])}, expected "
            f"θ_0 = {fmt(expected[i])}")


CONSENSUS = Exercise(
    id="7-2", title="the consensus step", function="consensus_step",
    hint="agent i of run r uses row i of that run's matrix: θ[r, i] = Σ_j A[r, i, j] θ'[r, j]; "
         "a batched matrix product does this for every run at once.",
    cases=(
        Case("A(n) = I leaves θ' unchanged", _consensus_inputs("identity"), _run_consensus,
             _consensus_judge),
        Case("equal weights 1/N give every agent the mean", _consensus_inputs("equal"),
             _run_consensus, _consensus_judge),
        Case("random row-stochastic A(n) on a random graph, 5 runs", _consensus_inputs(),
             _run_consensus, _consensus_judge),
        Case("one run, two agents", _consensus_inputs(R=1, N=2, p=3), _run_consensus,
             _consensus_judge),
    ),
)

EXERCISES = (ETD_UPDATE, CONSENSUS)
