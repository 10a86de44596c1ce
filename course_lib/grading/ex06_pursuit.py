"""Checks of Exercise 6 (lecture 06, pursuit–evasion with a swarm).

6-1 the Voronoi evader's step (:func:`course_lib.envs.pursuit_evasion.evader_step`): the
wanted direction from the closest pursuer through the midpoint of their shared Voronoi
edge, the turn rate (short way round, limited), one exact step of eq. (18), the walls.
6-2 the pursuers' observations of the paper (:func:`~course_lib.envs.pursuit_evasion.
pursuer_observations`, 11 values each for 4 pursuers). Cases send configurations as plain
arrays; judges compare with the reference and name the typical mistakes.
"""

from __future__ import annotations

import numpy as np

from course_lib.envs import pursuit_evasion as pe
from course_lib.grading.core import Case, Exercise, check_array, fmt

ARENA = 100.0

# -- 6-1 the evader's step -----------------------------------------------------------------------


def _configs(rng, n_configs, n_pursuers, evader_box=(10.0, 90.0)):
    """Random starts with the evader at least 5 m from every pursuer."""
    out = []
    while len(out) < n_configs:
        P = rng.uniform(2, 98, (n_pursuers, 2)).round(3)
        E = np.array([*rng.uniform(*evader_box, 2).round(3), round(rng.uniform(0, 2 * np.pi), 4)])
        if np.min(np.linalg.norm(P - E[:2], axis=1)) >= 5:
            out.append((P, E))
    return out


def _step_inputs(kind):
    def make(rng):
        if kind == "open":
            configs = _configs(rng, 12, 4)
        elif kind == "one pursuer":
            configs = _configs(rng, 8, 1)
        elif kind == "wall":  # the evader at a wall, heading into it, a pursuer on the inner side
            configs = []
            for k in range(8):
                side = k % 4
                y = rng.uniform(20, 80)
                E = [[99.6, y, 0.0], [0.4, y, np.pi], [y, 99.6, np.pi / 2], [y, 0.4, 3 * np.pi / 2]][side]
                P = [[85.0, y + 3], [15.0, y - 3], [y - 3, 85.0], [y + 3, 15.0]][side]
                configs.append((np.array([P, *rng.uniform(2, 98, (2, 2)).round(3)]), np.array(E)))
        else:  # "behind": the wanted direction is behind the evader, a big turn (short way, limit)
            configs = []
            for _ in range(8):
                E = np.array([*rng.uniform(30, 70, 2).round(3), round(rng.uniform(0, 2 * np.pi), 4)])
                back = E[2] + np.pi + rng.uniform(-0.5, 0.5)
                P = E[:2] - 8 * np.array([np.cos(back), np.sin(back)])
                configs.append((np.vstack([P, rng.uniform(2, 98, (3, 2))]).round(3), E))
        return {"pursuers": [c[0] for c in configs], "evaders": [c[1] for c in configs],
                "v_e": 2.0, "omega_max": 2.0, "dt": float(rng.choice([1.0, 0.5])), "size": ARENA}
    return make


def _run_step(fn, inp):
    states, omegas = [], []
    for P, E in zip(inp["pursuers"], inp["evaders"]):
        out = fn(np.array(P, dtype=float), np.array(E, dtype=float), inp["v_e"], inp["omega_max"],
                 inp["dt"], inp["size"])
        if not isinstance(out, (tuple, list)) or len(out) != 2:
            raise TypeError("evader_step must return a pair (new_evader, omega)")
        state, omega = out
        states.append(np.asarray(state, dtype=float).reshape(-1))
        omegas.append(float(omega))
    if len({s.shape for s in states}) > 1:
        raise ValueError("new_evader must always be an array (x, y, φ)")
    return {"state": np.array(states), "omega": np.array(omegas)}


def _variant_step(P, E, v_e, omega_max, dt, size, mistake):
    """The reference step with one typical mistake built in (``mistake=None``: the reference)."""
    P, E = np.asarray(P, dtype=float), np.asarray(E, dtype=float)
    c = 0 if mistake == "pursuer0" else int(np.argmin(np.linalg.norm(P - E[:2], axis=1)))
    sites = np.vstack([P, E[:2]])
    verts, labels = pe.voronoi_cell(sites, len(P), size)
    _, m = pe.shared_edge(verts, labels, c)
    if m is None:
        m = (P[c] + E[:2]) / 2
    u = {"flee": E[:2] - P[c], "to_mid": m - E[:2]}.get(mistake, m - P[c])
    turn = np.arctan2(u[1], u[0]) - E[2]
    if mistake != "no_wrap":
        turn = float(pe.wrap_angle(turn))
    omega = turn / dt if mistake == "no_limit" else float(np.clip(turn / dt, -omega_max, omega_max))
    if mistake == "euler":
        x, y, phi = E[0] + v_e * np.cos(E[2]) * dt, E[1] + v_e * np.sin(E[2]) * dt, np.mod(E[2] + omega * dt,
                                                                                          2 * np.pi)
    else:
        x, y, phi = pe.unicycle_step(E[0], E[1], E[2], v_e, omega, dt)
    if mistake != "no_walls":
        x, y = np.clip(x, 0, size), np.clip(y, 0, size)
    return np.array([float(x), float(y), float(phi)]), float(omega)


_STEP_MISTAKES = {
    "flee": "flees straight away from the closest pursuer (x_e − x_c); the strategy runs along "
            "m_c − x_c, from the pursuer through the midpoint of the shared Voronoi edge",
    "to_mid": "heads from the evader to the edge's midpoint (m_c − x_e): that runs *toward* the "
              "pursuer's side; the direction is m_c − x_c",
    "pursuer0": "uses pursuer 0 instead of the closest pursuer c",
    "no_wrap": "does not wrap the heading error to [−π, π): the evader turns the long way round",
    "no_limit": "does not limit ω_e to [−ω_max, ω_max]",
    "euler": "moves in a straight line along the old heading (an Euler step) instead of along the arc "
             "of eq. (18): use unicycle_step(x, y, φ, v, ω, dt)",
    "no_walls": "lets the evader leave the arena: clip x and y to [0, size]",
}


def _angle_close(a, b, atol=1e-6):
    return np.abs(pe.wrap_angle(np.asarray(a) - np.asarray(b))) <= atol


def _judge_step(inp, got):
    if not isinstance(got, dict) or "state" not in got:
        return "the check could not read your result"
    ref = [_variant_step(P, E, inp["v_e"], inp["omega_max"], inp["dt"], inp["size"], None)
           for P, E in zip(inp["pursuers"], inp["evaders"])]
    ref_state, ref_omega = np.array([r[0] for r in ref]), np.array([r[1] for r in ref])
    state, omega = np.asarray(got["state"]), np.asarray(got["omega"])
    if state.shape != ref_state.shape:
        return f"new_evader has shape {state.shape[1:]}, expected (3,): (x, y, φ)"
    bad_omega = ~np.isclose(omega, ref_omega, atol=1e-6)
    bad_xy = ~np.all(np.isclose(state[:, :2], ref_state[:, :2], atol=1e-6), axis=1)
    bad_phi = ~_angle_close(state[:, 2], ref_state[:, 2])
    bad = bad_omega | bad_xy | bad_phi
    if not bad.any():
        return None
    k = int(np.flatnonzero(bad)[0])
    P, E = np.asarray(inp["pursuers"][k]), np.asarray(inp["evaders"][k])
    pts = ", ".join(f"({x:.3f}, {y:.3f})" for x, y in P)
    where = (f"for pursuers at {pts} and the evader at (x, y, φ) = ({E[0]:.3f}, {E[1]:.3f}, {E[2]:.4f}) "
             f"(dt = {inp['dt']})")
    if bad_omega[k]:
        msg = f"ω_e is wrong {where}: expected {fmt(ref_omega[k])}, got {fmt(omega[k])}"
    elif bad_xy[k]:
        msg = (f"the new position is wrong {where}: expected {fmt(ref_state[k, :2])}, "
               f"got {fmt(state[k, :2])}")
    else:
        msg = f"the new heading φ is wrong {where}: expected {fmt(ref_state[k, 2])}, got {fmt(state[k, 2])}"
    for key, text in _STEP_MISTAKES.items():
        var = [_variant_step(P_, E_, inp["v_e"], inp["omega_max"], inp["dt"], inp["size"], key)
               for P_, E_ in zip(inp["pursuers"], inp["evaders"])]
        vs, vo = np.array([v[0] for v in var]), np.array([v[1] for v in var])
        same = (np.isclose(omega, vo, atol=1e-6).all() and np.allclose(state[:, :2], vs[:, :2], atol=1e-6)
                and _angle_close(state[:, 2], vs[:, 2]).all())
        if same and not (np.allclose(vs, ref_state) and np.allclose(vo, ref_omega)):
            return f"{msg}. It looks like your step {text}"
    if np.isnan(state).any():
        return f"{msg} (your result contains NaN)"
    return msg + f" ({int(bad.sum())} of {len(bad)} configurations differ)"


EVADER_STEP = Exercise(
    id="6-1", title="the Voronoi evader's step", function="evader_step",
    hint="c = closest pursuer; verts, labels = voronoi_cell(np.vstack([P, E[:2]]), len(P), size); "
         "L, m = shared_edge(verts, labels, c); u = m - P[c]; "
         "ω = clip(wrap_angle(atan2(u_y, u_x) − φ) / dt, −ω_max, ω_max); "
         "x, y, φ = unicycle_step(x, y, φ, v_e, ω, dt); clip x, y to [0, size]",
    cases=(
        Case("four pursuers, the evader in the open", _step_inputs("open"), _run_step, _judge_step),
        Case("one pursuer: the cell is cut by one bisector", _step_inputs("one pursuer"), _run_step,
             _judge_step),
        Case("the wanted direction is behind the evader: short way round, ω limited",
             _step_inputs("behind"), _run_step, _judge_step),
        Case("at a wall, heading into it: the evader stays in the arena", _step_inputs("wall"),
             _run_step, _judge_step),
    ),
)

# -- 6-2 the pursuers' observations ----------------------------------------------------------------


def _obs_inputs(n):
    def make(rng):
        P = np.column_stack([rng.uniform(0, 100, (n, 2)), rng.uniform(0, 2 * np.pi, n)]).round(4)
        E = np.array([*rng.uniform(0, 100, 2), rng.uniform(0, 2 * np.pi)]).round(4)
        return {"pursuers": P, "evader": E, "v_p": float(rng.choice([1.0, 1.5])),
                "v_e": float(rng.choice([2.0, 3.0]))}
    return make


def _run_obs(fn, inp):
    out = fn(np.array(inp["pursuers"], dtype=float), np.array(inp["evader"], dtype=float), inp["v_p"],
             inp["v_e"])
    return np.asarray(out, dtype=float)


def _reference_obs(inp):
    P = np.asarray(inp["pursuers"])
    return pe.pursuer_observations(P, np.zeros(len(P)), inp["evader"], 0.0, inp["v_p"], inp["v_e"])


def _obs_variants(inp):
    P, E = np.asarray(inp["pursuers"], dtype=float), np.asarray(inp["evader"], dtype=float)
    N, v_p, v_e = len(P), inp["v_p"], inp["v_e"]
    ref = _reference_obs(inp)
    D = np.linalg.norm(P[:, None, :2] - P[None, :, :2], axis=2)
    out = {}
    with_self = np.hstack([ref[:, :8], D])
    out["keeps the distance 0 of each pursuer to itself: leave j = i out"] = with_self
    w = ref.copy()
    w[:, 6:8] *= v_p / v_e
    out["gives the evader the pursuers' speed v_p: the evader's velocity is v_e (cos φ_e, sin φ_e)"] = w
    w = ref.copy()
    w[:, [2, 3, 6, 7]] = w[:, [3, 2, 7, 6]]
    out["swaps cos and sin: ẋ = v cos φ, ẏ = v sin φ (eq. 18)"] = w
    w = ref.copy()
    w[:, 2:4] = P[:, 2:3] * np.ones((1, 2))
    out["puts the heading φ where the velocity (ẋ, ẏ) belongs"] = w
    w = ref.copy()
    w[:, 8:] = np.linalg.norm(P[:, None, :2] - E[None, None, :2], axis=2).repeat(N - 1, axis=1) \
        if N > 1 else w[:, 8:]
    out["uses the distance to the evader instead of the distances to the other pursuers"] = w
    w = np.tile(ref[0], (N, 1))
    out["gives every pursuer pursuer 0's observation: row i is pursuer i's own view"] = w
    w = ref.copy()
    w[:, :2], w[:, 4:6] = ref[:, 4:6], ref[:, :2]
    out["swaps the own position and the evader's position (own first, then the evader)"] = w
    return out


def _judge_obs(inp, got):
    ref = _reference_obs(inp)
    N = len(np.asarray(inp["pursuers"]))
    got = np.asarray(got)
    if got.shape == ref.shape[1:] and N > 1:
        return (f"returned one observation of shape {got.shape}; expected all N = {N} of them, "
                f"shape {ref.shape}")
    for name, v in _obs_variants(inp).items():
        if got.shape == v.shape and np.allclose(got, v, atol=1e-7) and not (
                v.shape == ref.shape and np.allclose(v, ref)):
            base = (f"observations have shape {got.shape}, expected {ref.shape} = (N, N + 7)"
                    if got.shape != ref.shape else "the observations are wrong")
            return f"{base}. It looks like your code {name}"
    names = (["x_i", "y_i", "ẋ_i", "ẏ_i", "x_e", "y_e", "ẋ_e", "ẏ_e"]
             + [f"d^(i,j) entry {k}" for k in range(N - 1)])

    def where(idx):
        return f"pursuer {idx[0]}, entry {idx[1]} ({names[idx[1]]})" if len(idx) == 2 else str(idx)

    msg = check_array(got, ref, "the observations", atol=1e-7, where=where)
    if msg and got.shape == (N, N + 7 + 1) and N > 1:
        msg += " (one value too many per row: is d^(i,i) = 0 still in?)"
    return msg


OBSERVATION = Exercise(
    id="6-2", title="the pursuers' observations", function="pursuer_observations",
    hint="row i: [x_i, y_i, v_p cos φ_i, v_p sin φ_i, x_e, y_e, v_e cos φ_e, v_e sin φ_e] followed by "
         "the distances ‖p_i − p_j‖ for j ≠ i in increasing j; shape (N, N + 7)",
    cases=(
        Case("four pursuers, one evader: 11 values each (the paper)", _obs_inputs(4), _run_obs, _judge_obs),
        Case("two pursuers: 9 values each", _obs_inputs(2), _run_obs, _judge_obs),
        Case("six pursuers: 13 values each", _obs_inputs(6), _run_obs, _judge_obs),
    ),
)

EXERCISES = (EVADER_STEP, OBSERVATION)
