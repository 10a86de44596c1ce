"""Checks of Exercise 5-2 (lecture 05, MADDPG position control).

5-2a the collision penalty ``col`` of ``r_i = -|g_i - p_i| - col`` (step 1 of the
exercise: the template's ``0 if distance < 2 * radius else 0`` is 0 in both
branches), 5-2b the full observation ``s_i = [p_i, p_j for j ≠ i]`` (step 2: add
the state of the other agents). Judges compare with the references
:func:`course_lib.envs.position_control.collision_penalty` and
:func:`~course_lib.envs.position_control.full_observation` (which the
environment itself uses) and name the typical mistakes.
"""

from __future__ import annotations

import numpy as np

from course_lib.envs.position_control import collision_penalty as ref_penalty
from course_lib.envs.position_control import full_observation as ref_observation
from course_lib.grading.core import Case, Exercise, check_array, fmt

# ------------------------------------------------------------------------------------------
# 5-2a the collision penalty
# ------------------------------------------------------------------------------------------


def _penalty_inputs(radius_range, penalty_range):
    def make(rng):
        r = float(round(rng.uniform(*radius_range), 3))
        # distances well inside, just inside, between r and 2r, just outside and far outside 2r
        factors = np.array([0.2, 0.9, 1.3, 1.7, 1.95, 2.05, 2.5, 4.0, 10.0])
        d = np.round(r * factors * rng.uniform(0.98, 1.0, len(factors)), 4)
        return {"distances": rng.permutation(d), "radius": r,
                "penalty": float(round(rng.uniform(*penalty_range), 2))}
    return make


def _run_penalty(fn, inp):
    out = []
    for d in inp["distances"]:
        v = fn(float(d), inp["radius"], inp["penalty"])
        if v is None or isinstance(v, (str, bytes)) or np.ndim(v) != 0:
            return {"bad": repr(v), "distance": float(d)}
        out.append(float(v))
    return np.array(out)


def _judge_penalty(inp, got):
    d, r, c = np.asarray(inp["distances"]), inp["radius"], inp["penalty"]
    if isinstance(got, dict):
        return (f"collision_penalty({d_fmt(got['distance'])}, {r}, {c}) returned {got['bad']}; "
                "expected one number (the penalty, or 0.0)")
    expected = np.array([ref_penalty(x, r, c) for x in d])
    msg = check_array(got, expected, "the penalties", atol=1e-9)
    if msg is None:
        return None
    got = np.asarray(got, dtype=float)
    wrong = int(np.flatnonzero(~np.isclose(got, expected))[0])
    head = (f"with agent_radius={r} and penalty={c}: at distance {d_fmt(d[wrong])} expected "
            f"{fmt(expected[wrong])}, got {fmt(got[wrong])}")
    if np.all(got == 0):
        return head + (". Every distance gives 0: that is the lecture's template, "
                       "`0 if distance < 2 * radius else 0` has 0 in both branches; the first "
                       "branch (overlapping agents) must return the penalty")
    if np.allclose(got, -expected):
        return head + (". The sign is flipped: the reward subtracts it, r_i = -|g_i - p_i| - col, "
                       "so col itself is the positive penalty")
    if np.allclose(got, [ref_penalty(x, r / 2, c) for x in d]):
        return head + (". You penalize only distances below r: two discs of radius r overlap "
                       "as soon as their centres are closer than r + r = 2r")
    if np.allclose(got, [c if x < 4 * r else 0.0 for x in d]):
        return head + ". Your threshold is 4r; two discs of radius r overlap below 2r"
    if np.allclose(got, [0.0 if x < 2 * r else c for x in d]):
        return head + (". The condition is inverted: the penalty belongs to agents that are "
                       "*closer* than 2r, not farther")
    if np.allclose(got, np.where(expected > 0, 1.0, 0.0)) and not np.isclose(c, 1.0):
        return head + f". You return 1 instead of the given penalty ({c})"
    return head


def d_fmt(x) -> str:
    return f"{float(x):.4g}"


COLLISION_PENALTY = Exercise(
    id="5-2a", title="the collision penalty", function="collision_penalty",
    hint="return penalty if distance_between_agents < 2 * agent_radius else 0.0",
    cases=(
        Case("penalty below 2r, 0 above (radius 0.1, penalty 1)", _penalty_inputs((0.1, 0.1), (1.0, 1.0)),
             _run_penalty, _judge_penalty),
        Case("other radii and penalty sizes", _penalty_inputs((0.05, 0.3), (0.5, 5.0)),
             _run_penalty, _judge_penalty),
    ),
)

# ------------------------------------------------------------------------------------------
# 5-2b the full observation
# ------------------------------------------------------------------------------------------


def _obs_inputs(n_agents):
    def make(rng):
        return {"positions": rng.uniform(-1, 1, (n_agents, 2)).round(3), "n_agents": n_agents}
    return make


def _run_observation(fn, inp):
    P = np.array(inp["positions"], dtype=float)
    out = []
    for i in range(inp["n_agents"]):
        v = fn(P.copy(), i)
        try:
            out.append(np.asarray(v, dtype=float))
        except (TypeError, ValueError):
            return {"bad": repr(v)[:200], "i": i}
    shapes = {a.shape for a in out}
    if len(shapes) > 1:
        return {"shapes": [list(a.shape) for a in out]}
    return np.stack(out)


def _judge_observation(inp, got):
    P, N = np.asarray(inp["positions"]), inp["n_agents"]
    if isinstance(got, dict):
        if "bad" in got:
            return (f"observation(positions, {got['i']}) returned {got['bad']}; "
                    f"expected an array of {2 * N} numbers")
        return f"the observations of different agents have different shapes {got['shapes']}"
    expected = np.stack([ref_observation(P, i) for i in range(N)])
    got = np.asarray(got)
    if got.shape == (N, N, 2):
        return (f"observation returned shape ({N}, 2) per agent; flatten it to one vector of "
                f"{2 * N} numbers, e.g. with np.concatenate")
    if got.shape == (N, 2) and np.allclose(got, P):
        return ("observation returns only the agent's own position p_i (eq. 19, partial "
                "observation); step 2 of the exercise adds the other agents' positions: "
                "s_i = [p_i, p_j for j ≠ i]")
    if got.shape == (N, 2 * N + 2):
        return (f"the observation has {2 * N + 2} numbers, expected {2 * N}: the own position "
                "appears twice (it is first, and must not be repeated among the others)")
    msg = check_array(got.reshape(N, -1) if got.ndim == 2 else got, expected,
                      "the observations (one row per agent)", atol=1e-9)
    if msg is None:
        return None
    fixed_order = np.tile(P.reshape(-1), (N, 1))
    i_bad = next(i for i in range(N) if not np.allclose(got[i], expected[i]))
    head = (f"with positions {fmt(P)}, agent {i_bad} should see {fmt(expected[i_bad])}, got "
            f"{fmt(got[i_bad])}")
    if got.shape == expected.shape and np.allclose(got, fixed_order):
        return head + (". You use the fixed order [p_0, p_1, ...] for every agent; the course "
                       "puts the agent's own position first ([p_i, then the others]), so that "
                       "'me' is always in the same slot (a network shared by all agents, as in "
                       "MAPPO, relies on it)")
    others_first = np.stack([np.concatenate([*[P[j] for j in range(N) if j != i], P[i]])
                             for i in range(N)])
    if got.shape == expected.shape and np.allclose(got, others_first):
        return head + ". The order is wrong: own position first, then the others"
    relative = np.stack([np.concatenate([P[i], *[P[j] - P[i] for j in range(N) if j != i]])
                         for i in range(N)])
    if got.shape == expected.shape and np.allclose(got, relative):
        return head + (". You give the others' positions relative to the agent (p_j - p_i); "
                       "this exercise (and the environment) uses their absolute positions p_j")
    return head


OBSERVATION = Exercise(
    id="5-2b", title="the full observation s_i = [p_i, p_j (j ≠ i)]", function="observation",
    hint="np.concatenate([positions[i]] + [positions[j] for j in range(len(positions)) if j != i])",
    cases=(
        Case("two agents (the lecture's task)", _obs_inputs(2), _run_observation, _judge_observation),
        Case("three agents", _obs_inputs(3), _run_observation, _judge_observation),
        Case("five agents", _obs_inputs(5), _run_observation, _judge_observation),
    ),
)

EXERCISES = (COLLISION_PENALTY, OBSERVATION)
