"""Pursuit–evasion with a decentralized swarm (lecture 06), a PettingZoo Parallel environment.

The task of the paper *Pursuit-evasion with Decentralized Robotic Swarm in Continuous
State Space and Action Space via Deep Reinforcement Learning* (equation numbers are the
paper's), rebuilt from its description: ``N`` pursuers (4 by default) must capture one
evader that is **twice as fast** in a closed (non-toroidal) 100 × 100 m arena. Every
agent is a unicycle (eq. 18)

    ẋ = v cos φ,   ẏ = v sin φ,   φ̇ = ω,

with a fixed linear speed ``v``; a pursuer's only action is its angular velocity ω. The
evader is not learned: it is steered by the Voronoi-region strategy of the simulator the
paper used (below, :func:`evader_direction`).

## Agents, action space
Agents ``"pursuer_0"`` … ``"pursuer_{N-1}"``. Each action is ``Box(-1, 1, (1,), float32)``:
the angular velocity ω in rad/s (the paper: pursuers' velocities in [−1, 1]). Values
outside [−1, 1] are clipped (as in the paper's simulator); a missing or unknown agent,
a wrong shape, NaN or inf raises ``ValueError``.

``base_controller="pure_pursuit"`` (not in the paper) makes the action a *correction* of pure
pursuit (residual reinforcement learning): pursuer ``i`` turns at
``ω_i = ω_max · clip(u_i + 2 a_i, −1, 1)`` with ``u_i`` pure pursuit's command
(:func:`pursuit_turns`, computed from the pursuer's own position and heading and the evader's
position, all in its observation). ``a_i = 0`` is pure pursuit; ``a_i = ±1`` turns fully either
way whatever pure pursuit wants, so every turn rate stays reachable. ``base_controller="voronoi"``
corrects the cooperative Voronoi heuristic (:func:`voronoi_turns`, the command of
:func:`voronoi_pursuit_policy`) the same way; that base uses every pursuer's position, which
the observation does not hold. ``correction_scale`` (default 2) replaces the factor 2: with
``correction_scale=c`` the turn is ``ω_max · clip(u_i + c a_i, −1, 1)``, so a smaller ``c`` keeps
the learned policy closer to its base (below 2, not every turn rate is reachable any more). It
is an error without a base controller.

## Observation space (per pursuer, the paper's section 3)
``Box(float32)`` of size ``8 + (N + 1 − 2) = N + 7`` (11 for 4 pursuers), for pursuer ``i``:

| index | raw value | scaled by |
|---|---|---|
| 0, 1 | own position x_i, y_i [m] | arena size (→ [0, 1]) |
| 2, 3 | own velocity (ẋ_i, ẏ_i) = v_p (cos φ_i, sin φ_i) [m/s] | v_p (→ [−1, 1]) |
| 4, 5 | evader position x_e, y_e | arena size |
| 6, 7 | evader velocity (ẋ_e, ẏ_e) = v_e (cos φ_e, sin φ_e) | v_p (→ [−2, 2]) |
| 8 … N+6 | distances d^{i,j} to the other pursuers j ≠ i, in order of j | d_o (→ [0, 1]) |

The paper writes the two velocity entries as v_φ, v_ω ("linear and angular
velocities"). Read literally, with the linear speed fixed, they would not contain the
heading φ, and without φ no policy can know which way to turn. We read them as the
velocity vector of eq. (18), which keeps the paper's size and carries the heading. The
literal reading is available as ``velocity_obs="speed-turn"`` (entries v and ω, scaled
by v_p and by the pursuers' ω_max) for the lecture's experiment.
:func:`pursuer_observations` computes the raw values (Exercise 6-2), :data:`scale`
divides them.

The paper's text says the observation holds "the current position, linear and angular
velocities of all of the pursuer agents", but its own example (above, 11 values) has only
the pursuer's *own* velocity and only the *distances* to the others: we follow the example.
The distances do not say where a teammate is, only how far; ``teammates="position"``
replaces them by the offsets ``(x_j − x_i, y_j − y_i)`` of the other pursuers (scaled by
the arena size, ``2N + 6`` values, 14 for 4 pursuers), which a cooperative strategy such
as :func:`voronoi_pursuit_policy` needs.

## Rewards (eqs. 19–20)
Every pursuer gets the same reward ``R = −min(d_min, d_o) / d_o`` with ``d_min`` the
distance from the evader to its closest pursuer and ``d_o`` the largest possible
distance, the arena's diagonal 100√2 m (global observability). ``R`` lies in [−1, 0].

``reward="area"`` (not in the paper) pays every pursuer ``−A_e / S²`` instead, the
evader's Voronoi cell as a share of the arena (:func:`voronoi_cell`, after the step): the
quantity the paper says the pursuers try to minimize. Unlike ``d_min`` it depends on every
pursuer next to the evader's cell, not only on the closest one.

## Evader (the Voronoi-region strategy)
The arena is split into the Voronoi cells of all agents (each cell: the points closer to
its agent than to any other, clipped to the arena; :func:`voronoi_cell`). A pursuer ``i``
that shares an edge of length ``L_i`` (midpoint ``m_i``) with the evader's cell shrinks
that cell fastest by heading to ``m_i``: the area's gradient is
``∂A_e/∂x_i = −(L_i / ‖x_i − x_e‖)(m_i − x_i)``. The evader runs the same way, from its
closest pursuer ``c`` toward and past the midpoint of their shared edge, direction
``m_c − x_c``: away from ``c`` (which widens its cell) and sideways toward the longer
part of the shared edge, where its cell has room. This is the direction rule of the L-CAS
simulator the paper used (its code writes it with the two parts into which the line
evader–pursuer splits the shared edge; a test checks that the two forms agree). It turns
toward that direction as fast as its angular velocity limit allows.

Where our evader differs from L-CAS's (``deep_rl_for_swarms``, ``evader_agent.py``):

* L-CAS moves its evader *directly*: every step it jumps 2 units along the wanted
  direction, with no heading and no limit on turning. Ours is a unicycle like the
  pursuers (eq. 18, |ω_e| ≤ 2 rad/s), as the paper's text and Figure 4 say.
* L-CAS's evader only sees the pursuers within its ``obs_radius`` (half the communication
  radius, 20 units by default; at most the 10 nearest) and stands still when none is that
  close. Ours sees every pursuer at all times, the paper's global visibility.
* L-CAS bounds the diagram by mirroring the agents across the four walls; ours clips
  the cells to the arena. Both give the same cells inside the arena.

## Constants (the paper's where it gives them)
Arena 100 × 100 m (paper); pursuers v_p = 1 m/s, |ω| ≤ 1 rad/s (paper: [−1, 1]); evader
v_e = 2 m/s, |ω_e| ≤ 2 rad/s (paper: twice as fast, [−2, 2]); episode of 256 steps
(Table 1). Not in the paper, our choices: a step lasts ``dt`` = 1 s, integrated exactly
(arcs of eq. 18) in ``substeps`` = 4 parts with capture checked after each;
radii r_p = r_e = 1 m, so capture happens at a distance below r_e + r_p = 2 m; walls stop
the motion across them (positions are clipped, an agent slides along a wall); pursuers
do not collide with each other (point robots).

## Starting state
All positions uniform in [5, 95]², headings uniform in [0, 2π); the evader starts at
least 10 m from every pursuer. ``reset(options={"pursuers": (N, 3) array, "evader":
(3,) array})`` sets the start (x, y, φ) instead (a wrong shape, NaN, a position outside
the arena, or a pursuer already within the capture radius of the evader raises
``ValueError``; unknown keys are ignored with a warning, since PettingZoo's API test
passes one).

## Baselines
:func:`random_policy` (uniform ω), :func:`pure_pursuit_policy` (every pursuer turns
toward the evader as fast as it can: selfish) and :func:`voronoi_pursuit_policy` (every
pursuer next to the evader's cell heads for the midpoint of their shared edge: cooperative,
but it needs every pursuer's position); :func:`run_episodes` measures a policy's capture
rate, capture time, the evader's cell area over time and the pursuers' angular spread at
the end (:func:`largest_angular_gap`); :func:`area_over_time` averages the areas.

## Symmetries
Nothing in the task singles out a direction: the arena is a square, the starts are uniform
and the evader's rule is geometric. Each of the square's 8 symmetries
(:data:`SQUARE_SYMMETRIES`, rotations by multiples of 90° and four reflections) maps an
episode to an equally likely one with the same rewards; a reflection reverses every turn
(ω → −ω). :func:`transform_observations` maps observations, :func:`symmetry_augment` maps
replay mini-batches for MADDPG (``maddpg.train(..., augment=symmetry_augment)``).

## Episode end
``terminated`` (all agents) when the evader is captured; ``truncated`` after
``max_cycles`` = 256 steps. ``infos[agent]`` holds ``captured`` (bool), ``d_min`` [m],
``evader_cell_area`` [m²] and ``step``; the last step's infos are the episode's result.
"""

from __future__ import annotations

import numbers
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

VELOCITY_OBS = ("xy", "speed-turn")
TEAMMATES = ("distance", "position")
BASE_CONTROLLERS = (None, "pure_pursuit", "voronoi")
REWARDS = ("distance", "area", "distance+area")
EVADER_STRATEGIES = ("voronoi", "static")
WALL = -1  # edge label of the arena's walls in voronoi_cell


# -- Voronoi cells in the arena --------------------------------------------------------------------


def _clip_halfplane(verts: list, labels: list, n: np.ndarray, c: float, label: int):
    """Keep the part of a convex polygon with n·q ≤ c (Sutherland–Hodgman for one line).

    ``labels[k]`` names what made the edge from ``verts[k]`` to ``verts[k + 1]``; the new
    edge along the clipping line gets ``label``.
    """
    out_v, out_l = [], []
    m = len(verts)
    for k in range(m):
        P, Q, L = verts[k], verts[(k + 1) % m], labels[k]
        sp, sq = float(n @ P) - c, float(n @ Q) - c
        if sp <= 0:
            out_v.append(P)
            out_l.append(L)
            if sq > 0:  # the edge leaves the half-plane: cut it, then run along the line
                out_v.append(P + (Q - P) * (sp / (sp - sq)))
                out_l.append(label)
        elif sq <= 0:  # the edge enters the half-plane
            out_v.append(P + (Q - P) * (sp / (sp - sq)))
            out_l.append(L)
    return out_v, out_l


def voronoi_cell(sites: np.ndarray, i: int, size: float | tuple[float, float] = 100.0):
    """The Voronoi cell of ``sites[i]`` clipped to the box [0, W] × [0, H].

    The cell is the set of points of the box at least as close to site ``i`` as to any
    other site: the box cut by one half-plane per other site j,
    ``{q : ‖q − x_i‖ ≤ ‖q − x_j‖} = {q : (x_j − x_i)·q ≤ (‖x_j‖² − ‖x_i‖²)/2}``.

    Returns ``(vertices, labels)``: the cell's corners ``(K, 2)`` counter-clockwise and, for
    each edge ``vertices[k] → vertices[k+1]``, the index of the site on its other side
    (:data:`WALL` = −1 for the arena's walls). Sites that coincide with site ``i`` are
    ignored.
    """
    sites = np.asarray(sites, dtype=float)
    if sites.ndim != 2 or sites.shape[1] != 2:
        raise ValueError(f"sites must have shape (n, 2), got {sites.shape}")
    W, H = (float(size), float(size)) if np.isscalar(size) else map(float, size)
    verts = [np.array(p, dtype=float) for p in ((0.0, 0.0), (W, 0.0), (W, H), (0.0, H))]
    labels = [WALL] * 4
    x_i = sites[i]
    for j, x_j in enumerate(sites):
        if j == i or (abs(x_j[0] - x_i[0]) <= 1e-12 and abs(x_j[1] - x_i[1]) <= 1e-12):
            continue
        verts, labels = _clip_halfplane(verts, labels, x_j - x_i, (x_j @ x_j - x_i @ x_i) / 2, j)
        if not verts:
            break
    return np.array(verts).reshape(-1, 2), np.array(labels, dtype=int)


def voronoi_cells(sites: np.ndarray, size: float | tuple[float, float] = 100.0):
    """All cells: a list of ``(vertices, labels)``, one per site (see :func:`voronoi_cell`)."""
    return [voronoi_cell(sites, i, size) for i in range(len(np.asarray(sites)))]


def polygon_area(vertices: np.ndarray) -> float:
    """Area of a simple polygon (shoelace formula); positive for counter-clockwise corners."""
    v = np.asarray(vertices, dtype=float).reshape(-1, 2)
    if len(v) < 3:
        return 0.0
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(x @ np.roll(y, -1) - y @ np.roll(x, -1))


def shared_edge(vertices: np.ndarray, labels: np.ndarray, j: int):
    """Length and midpoint of the cell's edge shared with site ``j`` (length 0 if none)."""
    v = np.asarray(vertices, dtype=float)
    nxt = np.roll(v, -1, axis=0)
    pick = np.asarray(labels) == j
    seg = nxt[pick] - v[pick]
    lengths = np.linalg.norm(seg, axis=1)
    L = float(lengths.sum())
    if L <= 0.0:
        return 0.0, None
    mids = (v[pick] + nxt[pick]) / 2
    return L, (lengths[:, None] * mids).sum(0) / L  # one edge, or pieces of one line


def evader_direction(pursuers_xy: np.ndarray, evader_xy: np.ndarray,
                     size: float | tuple[float, float] = 100.0, cell=None) -> np.ndarray:
    """The unit direction the evader wants to run in (the Voronoi-region strategy).

    With ``c`` the closest pursuer and ``m_c`` the midpoint of the edge its Voronoi cell
    shares with the evader's (cells of all agents, clipped to the arena), the direction is
    ``(m_c − x_c) / ‖m_c − x_c‖``. If that is undefined (no edge of positive length), the
    evader flees straight away from ``c``. ``cell``: the evader's cell ``(vertices, labels)``
    if already computed (:func:`voronoi_cell` of the evader, the last site).
    """
    P = np.asarray(pursuers_xy, dtype=float).reshape(-1, 2)
    x_e = np.asarray(evader_xy, dtype=float).reshape(2)
    c = int(np.argmin(np.linalg.norm(P - x_e, axis=1)))
    verts, labels = voronoi_cell(np.vstack([P, x_e]), len(P), size) if cell is None else cell
    L, m = shared_edge(verts, labels, c)
    u = (m - P[c]) if m is not None else (x_e - P[c])
    n = float(np.linalg.norm(u))
    if n < 1e-12:
        u, n = x_e - P[c], float(np.linalg.norm(x_e - P[c]))
    return u / n if n > 1e-12 else np.array([1.0, 0.0])


def pursuit_turns(pursuers: np.ndarray, evader_xy: np.ndarray, dt: float, omega_max: float) -> np.ndarray:
    """Pure pursuit's turn command for every pursuer, in units of ``omega_max`` (in [−1, 1]): the
    heading error to the evader, wrapped to [−π, π), divided by what one step can turn, clipped."""
    P = np.asarray(pursuers, dtype=float).reshape(-1, 3)
    d = np.asarray(evader_xy, dtype=float)[:2] - P[:, :2]
    err = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - P[:, 2])
    return np.clip(err / (dt * omega_max), -1.0, 1.0)


def wrap_angle(a):
    """An angle (or array of angles) wrapped to [−π, π)."""
    return np.mod(np.asarray(a, dtype=float) + np.pi, 2 * np.pi) - np.pi


def evader_turn_rate(pursuers_xy: np.ndarray, evader: np.ndarray, omega_max: float, dt: float,
                     size: float | tuple[float, float] = 100.0, cell=None) -> float:
    """The evader's angular velocity for the next step: turn toward :func:`evader_direction`.

    ``ω_e = clip(wrap(θ* − φ_e) / dt, −ω_max, ω_max)`` with ``θ*`` the wanted heading and
    the heading error wrapped to [−π, π), so that the evader turns the short way round and
    reaches the wanted heading within the step if its turn-rate limit allows.
    """
    u = evader_direction(pursuers_xy, np.asarray(evader)[:2], size, cell)
    turn = float(wrap_angle(np.arctan2(u[1], u[0]) - float(np.asarray(evader)[2])))
    return float(np.clip(turn / dt, -omega_max, omega_max))


def evader_step(pursuers_xy: np.ndarray, evader: np.ndarray, v_e: float, omega_max: float, dt: float,
                size: float = 100.0):
    """One step of the Voronoi evader (Exercise 6-1): ``(new (x, y, φ), ω_e)``.

    The turn rate of :func:`evader_turn_rate`, one exact step of eq. (18) over ``dt``
    (:func:`unicycle_step`), the position clipped to the arena [0, size]². (The env does
    the same in ``substeps`` parts, checking capture in between.)
    """
    E = np.asarray(evader, dtype=float)
    omega = evader_turn_rate(pursuers_xy, E, omega_max, dt, size)
    x, y, phi = unicycle_step(E[0], E[1], E[2], v_e, omega, dt)
    return np.array([np.clip(x, 0, size), np.clip(y, 0, size), float(phi)]), omega


# -- the kinematics of eq. (18) and the observation ----------------------------------------------------


def unicycle_step(x: np.ndarray, y: np.ndarray, phi: np.ndarray, v, omega, h: float):
    """Exact solution of eq. (18) over a time ``h`` with constant v and ω (arcs of circles)."""
    x, y, phi = (np.asarray(a, dtype=float) for a in (x, y, phi))
    v, omega = np.broadcast_to(np.asarray(v, dtype=float), phi.shape), np.asarray(omega, dtype=float)
    phi2 = phi + omega * h
    turning = np.abs(omega) > 1e-9
    w = np.where(turning, omega, 1.0)
    dx = np.where(turning, v / w * (np.sin(phi2) - np.sin(phi)), v * np.cos(phi) * h)
    dy = np.where(turning, v / w * (np.cos(phi) - np.cos(phi2)), v * np.sin(phi) * h)
    return x + dx, y + dy, np.mod(phi2, 2 * np.pi)


def pursuer_observations(pursuers: np.ndarray, pursuer_omega: np.ndarray, evader: np.ndarray,
                         evader_omega: float, v_p: float, v_e: float,
                         velocity_obs: str = "xy", teammates: str = "distance") -> np.ndarray:
    """The raw observations of all pursuers, shape ``(N, N + 7)`` (see the module docstring).

    ``pursuers`` is ``(N, 3)`` of (x, y, φ), ``evader`` is (x, y, φ); row ``i`` is
    ``[x_i, y_i, ẋ_i, ẏ_i, x_e, y_e, ẋ_e, ẏ_e, d^{i,j} for j ≠ i]`` (with
    ``velocity_obs="speed-turn"`` the velocity pairs are (v, ω) instead). With
    ``teammates="position"`` the distances are replaced by the offsets
    ``(x_j − x_i, y_j − y_i)`` for ``j ≠ i``, shape ``(N, 2N + 6)``.
    """
    P = np.asarray(pursuers, dtype=float).reshape(-1, 3)
    E = np.asarray(evader, dtype=float).reshape(3)
    N = len(P)
    if velocity_obs == "xy":
        own_vel = v_p * np.stack([np.cos(P[:, 2]), np.sin(P[:, 2])], axis=1)
        ev_vel = v_e * np.array([np.cos(E[2]), np.sin(E[2])])
    else:
        own_vel = np.stack([np.full(N, v_p), np.asarray(pursuer_omega, dtype=float)], axis=1)
        ev_vel = np.array([v_e, float(evader_omega)])
    off = ~np.eye(N, dtype=bool)
    if teammates == "position":
        delta = P[None, :, :2] - P[:, None, :2]                # delta[i, j] = x_j − x_i
        others = delta[off].reshape(N, 2 * (N - 1))
    else:
        D = np.linalg.norm(P[:, None, :2] - P[None, :, :2], axis=2)
        others = D[off].reshape(N, N - 1)                      # row i without its own 0
    return np.hstack([P[:, :2], own_vel, np.tile(E[:2], (N, 1)), np.tile(ev_vel, (N, 1)), others])


# -- the environment ------------------------------------------------------------------------------


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) \
            or value <= 0:
        raise ValueError(f"PursuitEvasionEnv: option {name} must be a positive number, got {value!r}")
    return float(value)


def _count(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"PursuitEvasionEnv: option {name} must be an integer ≥ {low}, got {value!r}")
    return int(value)


class PursuitEvasionEnv(ParallelEnv):
    """N pursuers, one Voronoi-steered evader twice as fast; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "name": "pursuit_evasion_v0", "render_fps": 10,
                "is_parallelizable": True}

    def __init__(self, n_pursuers: int = 4, render_mode: str | None = None,
                 arena_size: float = 100.0, max_cycles: int = 256, pursuer_speed: float = 1.0,
                 pursuer_max_turn: float = 1.0, speed_ratio: float = 2.0,
                 pursuer_radius: float = 1.0, evader_radius: float = 1.0, dt: float = 1.0,
                 substeps: int = 4, velocity_obs: str = "xy", evader_strategy: str = "voronoi",
                 render_size: int = 320, teammates: str = "distance", reward: str = "distance",
                 base_controller: str | None = None, correction_scale: float = 2.0):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"PursuitEvasionEnv: unknown render_mode {render_mode!r}; choose one of "
                             f"{self.metadata['render_modes']} or None")
        if velocity_obs not in VELOCITY_OBS:
            raise ValueError(f"PursuitEvasionEnv: option velocity_obs must be one of {VELOCITY_OBS}, "
                             f"got {velocity_obs!r}")
        if teammates not in TEAMMATES:
            raise ValueError(f"PursuitEvasionEnv: option teammates must be one of {TEAMMATES}, "
                             f"got {teammates!r}")
        if base_controller not in BASE_CONTROLLERS:
            raise ValueError(f"PursuitEvasionEnv: option base_controller must be one of {BASE_CONTROLLERS}, "
                             f"got {base_controller!r}")
        if reward not in REWARDS:
            raise ValueError(f"PursuitEvasionEnv: option reward must be one of {REWARDS}, got {reward!r}")
        self.correction_scale = _positive("correction_scale", correction_scale)
        if base_controller is None and self.correction_scale != 2.0:
            raise ValueError("PursuitEvasionEnv: option correction_scale only applies with a base_controller "
                             f"(got correction_scale={correction_scale!r} and base_controller=None)")
        if evader_strategy not in EVADER_STRATEGIES:
            raise ValueError(f"PursuitEvasionEnv: option evader_strategy must be one of "
                             f"{EVADER_STRATEGIES}, got {evader_strategy!r}")
        self.n_pursuers = _count("n_pursuers", n_pursuers, 1)
        self.max_cycles = _count("max_cycles", max_cycles, 1)
        self.substeps = _count("substeps", substeps, 1)
        self.render_size = _count("render_size", render_size, 32)
        self.arena_size = _positive("arena_size", arena_size)
        self.v_p = _positive("pursuer_speed", pursuer_speed)
        self.omega_max = _positive("pursuer_max_turn", pursuer_max_turn)
        self.speed_ratio = _positive("speed_ratio", speed_ratio)
        self.r_p = _positive("pursuer_radius", pursuer_radius)
        self.r_e = _positive("evader_radius", evader_radius)
        self.dt = _positive("dt", dt)
        if self.r_p + self.r_e >= self.arena_size / 4:
            raise ValueError(f"PursuitEvasionEnv: pursuer_radius + evader_radius = {self.r_p + self.r_e} "
                             f"is too large for arena_size {self.arena_size}")
        self.v_e = self.speed_ratio * self.v_p                 # the paper: twice as fast
        self.omega_e_max = self.speed_ratio * self.omega_max   # ω_e ∈ [−2, 2]
        self.capture_radius = self.r_e + self.r_p
        self.d_o = self.arena_size * np.sqrt(2.0)              # the largest possible distance (eq. 19)
        self.velocity_obs, self.evader_strategy = velocity_obs, evader_strategy
        self.teammates, self.reward, self.base_controller = teammates, reward, base_controller
        self.render_mode = render_mode

        self.possible_agents = [f"pursuer_{i}" for i in range(self.n_pursuers)]
        self.agents: list[str] = []
        N = self.n_pursuers
        n_mates = 2 * (N - 1) if teammates == "position" else N - 1
        self.obs_dim = 8 + n_mates
        mates_scale = [self.arena_size] * n_mates if teammates == "position" else [self.d_o] * n_mates
        mates_low = [-1.0 if teammates == "position" else 0.0] * n_mates
        ve = self.speed_ratio  # the evader's velocity in units of v_p
        if velocity_obs == "xy":
            vel_low, vel_high = [-1.0, -1.0], [1.0, 1.0]
            evel_low, evel_high = [-ve, -ve], [ve, ve]
            self.scale = np.array([self.arena_size] * 2 + [self.v_p] * 2 + [self.arena_size] * 2
                                  + [self.v_p] * 2 + mates_scale)
        else:
            vel_low, vel_high = [0.0, -1.0], [1.0, 1.0]
            evel_low, evel_high = [0.0, -ve], [ve, ve]
            self.scale = np.array([self.arena_size] * 2 + [self.v_p, self.omega_max]
                                  + [self.arena_size] * 2 + [self.v_p, self.omega_max] + mates_scale)
        low = np.array([0, 0, *vel_low, 0, 0, *evel_low] + mates_low, dtype=np.float32)
        high = np.array([1, 1, *vel_high, 1, 1, *evel_high] + [1] * n_mates, dtype=np.float32)
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, (3 * (N + 1),), dtype=np.float32)
        self.np_random, _ = seeding.np_random(None)
        self.pursuers = np.zeros((N, 3))
        self.evader = np.zeros(3)
        self.omega = np.zeros(N)
        self.omega_e = 0.0
        self.t = 0
        self.captured = False
        self._cell_key, self._cell = None, None
        self._fig = None

    # PettingZoo asks for the spaces by agent
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # -- episode ------------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise TypeError(f"PursuitEvasionEnv.reset: options must be a dict, got {type(options).__name__}")
        unknown = set(options) - {"pursuers", "evader"}
        if unknown:  # a warning, not an error: PettingZoo's API test passes an arbitrary option
            warnings.warn(f"PursuitEvasionEnv.reset: ignoring unknown option(s) {sorted(unknown)}; "
                          "known: 'pursuers' ((N, 3) array of x, y, φ), 'evader' ((3,) array)",
                          stacklevel=2)
        N, S, rng = self.n_pursuers, self.arena_size, self.np_random
        lo, hi = 0.05 * S, 0.95 * S
        self.pursuers = np.column_stack([rng.uniform(lo, hi, (N, 2)), rng.uniform(0, 2 * np.pi, N)])
        while True:
            self.evader = np.array([*rng.uniform(lo, hi, 2), rng.uniform(0, 2 * np.pi)])
            if np.min(np.linalg.norm(self.pursuers[:, :2] - self.evader[:2], axis=1)) >= 0.1 * S:
                break
        if "pursuers" in options:
            self.pursuers = self._given_state(options["pursuers"], (N, 3), "pursuers")
        if "evader" in options:
            self.evader = self._given_state(options["evader"], (3,), "evader")
        d = np.linalg.norm(self.pursuers[:, :2] - self.evader[:2], axis=1)
        if np.min(d) < self.capture_radius:  # only given starts can be: random ones keep 10 % of S
            k = int(np.argmin(d))
            raise ValueError(f"PursuitEvasionEnv.reset: the start puts pursuer {k} {d[k]:.3g} m from the "
                             f"evader, inside the capture radius r_e + r_p = {self.capture_radius:g} m: "
                             "that episode would be over before it starts")
        self.omega = np.zeros(N)
        self.omega_e = 0.0
        self.t = 0
        self.agents = list(self.possible_agents)
        self.captured = False
        return self._observations(), self._infos()

    def _given_state(self, value, shape, name):
        arr = np.array(value, dtype=float)
        if arr.shape != shape:
            raise ValueError(f"PursuitEvasionEnv.reset: option {name!r} must have shape {shape} "
                             f"(x, y, φ per agent), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"PursuitEvasionEnv.reset: option {name!r} contains NaN or inf")
        xy = arr[..., :2]
        if np.any(xy < 0) or np.any(xy > self.arena_size):
            raise ValueError(f"PursuitEvasionEnv.reset: option {name!r} puts an agent outside the "
                             f"arena [0, {self.arena_size}]²")
        arr[..., 2] = np.mod(arr[..., 2], 2 * np.pi)
        return arr

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("PursuitEvasionEnv.step: the episode is over; call reset() first")
        u = self._check_actions(actions)
        if self.base_controller == "pure_pursuit":  # the action corrects the pure-pursuit turn
            u = np.clip(pursuit_turns(self.pursuers, self.evader[:2], self.dt, self.omega_max)
                        + self.correction_scale * u, -1.0, 1.0)
        elif self.base_controller == "voronoi":  # ... or the Voronoi heuristic's turn
            u = np.clip(voronoi_turns(self) + self.correction_scale * u, -1.0, 1.0)
        omega = u * self.omega_max
        h = self.dt / self.substeps
        # the evader picks its heading once per step (Voronoi cells of the current positions)
        if self.evader_strategy == "voronoi":
            self.omega_e = evader_turn_rate(self.pursuers[:, :2], self.evader, self.omega_e_max, self.dt,
                                            self.arena_size, cell=self._cell_now())
            v_e = self.v_e
        else:
            self.omega_e, v_e = 0.0, 0.0
        self.omega = omega
        N, S = self.n_pursuers, self.arena_size
        speed = np.append(np.full(N, self.v_p), v_e)
        turn = np.append(omega, self.omega_e)
        A = np.vstack([self.pursuers, self.evader])  # rows: pursuers, then the evader
        for _ in range(self.substeps):  # eq. (18), integrated exactly; walls clip positions
            x, y, phi = unicycle_step(A[:, 0], A[:, 1], A[:, 2], speed, turn, h)
            A = np.column_stack([np.clip(x, 0, S), np.clip(y, 0, S), phi])
            if np.min(np.hypot(A[:N, 0] - A[N, 0], A[:N, 1] - A[N, 1])) < self.capture_radius:
                self.captured = True
                break
        self.pursuers, self.evader = A[:N], A[N].copy()
        self.t += 1
        d_min = self._d_min()
        r = 0.0
        if self.reward in ("distance", "distance+area"):
            r -= min(d_min, self.d_o) / self.d_o  # eqs. (19)-(20)
        if self.reward in ("area", "distance+area"):  # the evader's Voronoi area, a share of the arena
            r -= self._area_now() / (S * S)
        obs, infos = self._observations(), self._infos()
        truncated = self.t >= self.max_cycles and not self.captured
        rewards = {a: float(r) for a in self.agents}
        terms = {a: bool(self.captured) for a in self.agents}
        truncs = {a: bool(truncated) for a in self.agents}
        if self.captured or truncated:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def _check_actions(self, actions) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ValueError(f"PursuitEvasionEnv.step: actions must be a dict agent -> action, got "
                             f"{type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.agents]
        if missing or unknown:
            raise ValueError(f"PursuitEvasionEnv.step: actions must name every live agent exactly: "
                             f"missing {missing}, unknown {unknown}")
        out = np.zeros(self.n_pursuers)
        for i, a in enumerate(self.possible_agents):
            act = np.asarray(actions[a])
            if act.dtype == object or not (np.issubdtype(act.dtype, np.floating)
                                           or np.issubdtype(act.dtype, np.integer)):
                raise ValueError(f"PursuitEvasionEnv.step: the action of {a} must be a number array of "
                                 f"shape (1,), got {actions[a]!r}")
            if act.size != 1 or act.ndim > 1:
                raise ValueError(f"PursuitEvasionEnv.step: the action of {a} must have shape (1,) "
                                 f"(the angular velocity), got shape {act.shape}")
            if not np.isfinite(act).all():
                raise ValueError(f"PursuitEvasionEnv.step: the action of {a} is {act.ravel()[0]} "
                                 "(NaN or inf)")
            out[i] = np.clip(float(act.ravel()[0]), -1.0, 1.0)
        return out

    # -- observations, infos, state ---------------------------------------------------------------

    def _d_min(self) -> float:
        return float(np.min(np.linalg.norm(self.pursuers[:, :2] - self.evader[:2], axis=1)))

    def _observations(self) -> dict:
        raw = pursuer_observations(self.pursuers, self.omega, self.evader, self.omega_e, self.v_p,
                                   self.v_e, self.velocity_obs, self.teammates)
        obs = (raw / self.scale).astype(np.float32)
        obs = np.clip(obs, self._obs_space.low, self._obs_space.high)  # float32 rounding at the walls
        return {a: obs[i] for i, a in enumerate(self.possible_agents) if a in self.agents}

    def evader_cell(self):
        """The evader's Voronoi cell now, ``(vertices, labels)`` (labels: pursuer index or −1)."""
        sites = np.vstack([self.pursuers[:, :2], self.evader[:2]])
        return voronoi_cell(sites, self.n_pursuers, self.arena_size)

    def _cell_now(self):
        """:meth:`evader_cell`, computed once per configuration (the evader's step and the infos
        of the same positions share it)."""
        key = self.pursuers[:, :2].tobytes() + self.evader[:2].tobytes()
        if key != self._cell_key:
            self._cell_key, self._cell = key, self.evader_cell()
            self._area = polygon_area(self._cell[0])
        return self._cell

    def _area_now(self) -> float:
        """The area [m²] of :meth:`_cell_now`."""
        self._cell_now()
        return self._area

    def _infos(self) -> dict:
        info = {"captured": bool(self.captured), "d_min": self._d_min(),
                "evader_cell_area": self._area_now(), "step": int(self.t)}
        return {a: dict(info) for a in self.agents}

    def state(self) -> np.ndarray:
        """Global state: (x, y, φ) of every pursuer then the evader, scaled to [0, 1]."""
        s = np.vstack([self.pursuers, self.evader])
        s = s / np.array([self.arena_size, self.arena_size, 2 * np.pi])
        return s.ravel().astype(np.float32)

    # -- drawing ------------------------------------------------------------------------------------

    def draw(self, ax, trails=None, cells: bool = True):
        """Draw the arena on a matplotlib axis (Voronoi cells, agents, headings, capture disc)."""
        from matplotlib.patches import Circle, Polygon

        S = self.arena_size
        ax.clear()
        ax.set_xlim(0, S)
        ax.set_ylim(0, S)
        ax.set_aspect("equal")
        ax.set_xticks([0, S / 2, S])
        ax.set_yticks([0, S / 2, S])
        if cells:
            sites = np.vstack([self.pursuers[:, :2], self.evader[:2]])
            for i, (verts, _) in enumerate(voronoi_cells(sites, S)):
                if len(verts) >= 3:
                    ev = i == self.n_pursuers
                    ax.add_patch(Polygon(verts, closed=True, fill=ev, alpha=0.25 if ev else 1.0,
                                         facecolor="tab:red" if ev else "none",
                                         edgecolor="0.6", lw=0.8))
        if trails is not None and len(trails):
            tr = np.asarray(trails)
            for i in range(self.n_pursuers):
                ax.plot(tr[:, i, 0], tr[:, i, 1], color="tab:blue", lw=0.7, alpha=0.6)
            ax.plot(tr[:, -1, 0], tr[:, -1, 1], color="tab:red", lw=0.7, alpha=0.6)
        L = 0.04 * S
        for k, (x, y, phi) in enumerate([*self.pursuers, self.evader]):
            ev = k == self.n_pursuers
            col = "tab:red" if ev else "tab:blue"
            ax.add_patch(Circle((x, y), max(self.r_e if ev else self.r_p, 0.008 * S), color=col))
            ax.plot([x, x + L * np.cos(phi)], [y, y + L * np.sin(phi)], color=col, lw=1.5)
        if self.captured:
            ax.add_patch(Circle(self.evader[:2], 3 * self.capture_radius, fill=False, color="k", lw=1.5))
        ax.set_title(f"t = {self.t}" + ("  captured" if self.captured else ""), fontsize=9)

    def render(self):
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("PursuitEvasionEnv.render() called without a render_mode; "
                                  "pass render_mode='rgb_array'")
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if self._fig is None:
            dpi = 80
            self._fig = Figure(figsize=(self.render_size / dpi, self.render_size / dpi), dpi=dpi)
            FigureCanvasAgg(self._fig)
            self._ax = self._fig.add_axes([0.13, 0.08, 0.83, 0.84])
        self.draw(self._ax)
        self._fig.canvas.draw()
        return np.asarray(self._fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self):
        self._fig = None


# -- the symmetries of the square arena -----------------------------------------------------------

#: The 8 symmetries of the square (the dihedral group D4) as 2 × 2 matrices about its centre:
#: the identity, rotations by 90°, 180°, 270°, and the reflections in the two axes and the
#: two diagonals.
SQUARE_SYMMETRIES = np.array([[[1, 0], [0, 1]], [[0, -1], [1, 0]], [[-1, 0], [0, -1]], [[0, 1], [-1, 0]],
                              [[1, 0], [0, -1]], [[-1, 0], [0, 1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]]],
                             dtype=float)


def transform_observations(obs: np.ndarray, g, teammates: str = "distance") -> np.ndarray:
    """Observations (scaled, ``velocity_obs="xy"``, shape ``(..., N + 7)``, or ``(..., 2N + 6)``
    with ``teammates="position"``) of the mirrored or rotated arena: symmetry ``g`` (an index,
    or an array of indices broadcast over the leading axes) of :data:`SQUARE_SYMMETRIES`.

    Positions turn about the arena's centre (0.5 in scaled units), velocities and the offsets
    to teammates turn with them, the pursuer-pursuer distances stay. Nothing in the task
    singles out a direction (square arena, uniform starts, the evader's rule is geometric),
    so the mapped episode is exactly as likely as the original, with the same rewards.
    """
    obs = np.asarray(obs)
    R = SQUARE_SYMMETRIES[np.asarray(g)]                                # (..., 2, 2)
    out = obs.copy()
    pairs = [(0, True), (2, False), (4, True), (6, False)]
    if teammates == "position":
        pairs += [(lo, False) for lo in range(8, obs.shape[-1], 2)]
    for lo, centred in pairs:
        v = obs[..., lo:lo + 2] - (0.5 if centred else 0.0)
        out[..., lo:lo + 2] = np.einsum("...ij,...j->...i", R, v) + (0.5 if centred else 0.0)
    return out.astype(obs.dtype)


def symmetry_augment(batch: dict, rng: np.random.Generator) -> dict:
    """A replay mini-batch with one random symmetry of the arena applied to each transition.

    For :func:`course_lib.algos.maddpg.train` (``augment=``): transition ``b`` of
    ``batch`` (``obs``/``next_obs`` of shape ``(B, N, N + 7)``, or ``(B, N, 2N + 6)`` for
    ``teammates="position"``; ``action`` ``(B, N, 1)``) gets
    symmetry ``g_b`` on all agents' observations; a reflection reverses every turn, so the
    angular velocities change sign where ``det R = −1``. Rewards and terminations stay.
    Eight times the data for the critic, for free.
    """
    B, N, D = np.shape(batch["obs"])
    mates = "position" if N > 1 and D == 2 * N + 6 else "distance"     # the layout, from the size
    g = rng.integers(0, len(SQUARE_SYMMETRIES), B)
    det = np.linalg.det(SQUARE_SYMMETRIES[g]).round()[:, None, None]    # +1 rotation, −1 reflection
    out = dict(batch)
    out["obs"] = transform_observations(batch["obs"], g[:, None], mates)
    out["next_obs"] = transform_observations(batch["next_obs"], g[:, None], mates)
    out["action"] = (batch["action"] * det).astype(batch["action"].dtype)
    return out


# -- baselines ------------------------------------------------------------------------------------


def random_policy(env: PursuitEvasionEnv, obs: dict, rng: np.random.Generator) -> dict:
    """Uniformly random angular velocities: the untrained baseline."""
    return {a: rng.uniform(-1.0, 1.0, 1).astype(np.float32) for a in env.agents}


def pure_pursuit_policy(env: PursuitEvasionEnv, obs: dict, rng: np.random.Generator | None = None) -> dict:
    """Every pursuer turns toward the evader as fast as it can (a hand-made, selfish baseline)."""
    out = {}
    for i, a in enumerate(env.possible_agents):
        if a in env.agents:
            x, y, phi = env.pursuers[i]
            dx, dy = env.evader[:2] - (x, y)
            turn = float(wrap_angle(np.arctan2(dy, dx) - phi))
            out[a] = np.array([np.clip(turn / (env.dt * env.omega_max), -1, 1)], dtype=np.float32)
    return out


def _turn_toward(env: PursuitEvasionEnv, i: int, target) -> np.ndarray:
    x, y, phi = env.pursuers[i]
    turn = float(wrap_angle(np.arctan2(target[1] - y, target[0] - x) - phi))
    return np.array([np.clip(turn / (env.dt * env.omega_max), -1, 1)], dtype=np.float32)


def intercept_policy(env: PursuitEvasionEnv, obs: dict, rng: np.random.Generator | None = None,
                     lead_cap: float = 30.0) -> dict:
    """Selfish, but aiming ahead: every pursuer heads for a point ahead of the evader along the
    evader's heading, as far ahead as the pursuer is from the evader (at most ``lead_cap`` m),
    clipped to the arena. It needs only what the paper's observation holds (own position and
    heading, the evader's position and velocity), and nothing about the teammates."""
    S = env.arena_size
    h = np.array([np.cos(env.evader[2]), np.sin(env.evader[2])])
    out = {}
    for i, a in enumerate(env.possible_agents):
        if a in env.agents:
            d = float(np.linalg.norm(env.pursuers[i, :2] - env.evader[:2]))
            out[a] = _turn_toward(env, i, np.clip(env.evader[:2] + min(d, lead_cap) * h, 0, S))
    return out


def voronoi_pursuit_policy(env: PursuitEvasionEnv, obs: dict, rng: np.random.Generator | None = None,
                           near: float = 4.0) -> dict:
    """The classic cooperative heuristic: every pursuer whose Voronoi cell touches the evader's
    heads for the midpoint of their shared edge (the steepest descent of the evader's area,
    ``∂A_e/∂x_i ∝ −(m_i − x_i)``); the others, and any pursuer closer than ``near`` m, head for
    the evader. It needs every pursuer's position (the evader's cell), which the paper's
    observation does not give: a hand-made reference for what cooperation can buy."""
    u = voronoi_turns(env, near)
    return {a: np.array([u[i]], dtype=np.float32) for i, a in enumerate(env.possible_agents)
            if a in env.agents}


def voronoi_turns(env: PursuitEvasionEnv, near: float = 4.0) -> np.ndarray:
    """The turn commands ``(N,)`` in [−1, 1] of :func:`voronoi_pursuit_policy`, for every pursuer."""
    verts, labels = env._cell_now()
    u = np.empty(env.n_pursuers)
    for i in range(env.n_pursuers):
        _, m = shared_edge(verts, labels, i)
        close = np.linalg.norm(env.pursuers[i, :2] - env.evader[:2]) < near
        u[i] = _turn_toward(env, i, env.evader[:2] if m is None or close else m)[0]
    return u


def largest_angular_gap(pursuers_xy: np.ndarray, evader_xy: np.ndarray) -> float:
    """The largest angle [rad] between neighbouring pursuers as seen from the evader.

    Below π the pursuers surround the evader (it lies inside their convex hull); near 2π they
    all come from one side. A measure of cooperation at the moment of capture."""
    d = np.asarray(pursuers_xy, dtype=float).reshape(-1, 2) - np.asarray(evader_xy, dtype=float)[:2]
    theta = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.r_[theta, theta[0] + 2 * np.pi])
    return float(gaps.max())


def run_episodes(env: PursuitEvasionEnv, policy, episodes: int = 100, seed: int = 10_000) -> dict:
    """Play ``episodes`` episodes (episode j with seed ``seed + j``) with ``policy(env, obs, rng)``.

    Returns per-episode arrays ``captured`` (0/1), ``steps``, ``closest`` (the smallest
    pursuer–evader distance d_min reached in the episode, which shows progress long before
    captures do) and ``gap`` (:func:`largest_angular_gap` at the episode's end); ``area``, a
    list with each episode's evader cell areas A_e(t) [m²] from the start to the end;
    ``capture_rate``, ``mean_capture_steps`` (over the captured episodes; None if none) and
    ``mean_steps`` (over all, an uncaptured episode counting its full length).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, numbers.Integral) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    rng = np.random.default_rng(seed)
    captured, steps, closest, gap, area = [], [], [], [], []
    for j in range(episodes):
        obs, _ = env.reset(seed=seed + j)
        nearest = env._d_min()
        areas = [env._area_now()]
        while env.agents:
            obs, *_ = env.step(policy(env, obs, rng))
            nearest = min(nearest, env._d_min())
            areas.append(env._area_now())
        captured.append(float(env.captured))
        steps.append(env.t)
        closest.append(nearest)
        gap.append(largest_angular_gap(env.pursuers[:, :2], env.evader))
        area.append(np.array(areas))
    captured, steps = np.array(captured), np.array(steps)
    caught = captured > 0
    return {"captured": captured, "steps": steps, "closest": np.array(closest), "gap": np.array(gap),
            "area": area, "capture_rate": float(np.mean(captured)),
            "mean_capture_steps": float(steps[caught].mean()) if caught.any() else None,
            "mean_steps": float(steps.mean())}


def area_over_time(result: dict, horizon: int = 256) -> np.ndarray:
    """The evader's mean Voronoi cell area [m²] at each step ``t = 0 … horizon`` over the episodes of
    :func:`run_episodes` (``result["area"]``): a captured evader counts 0 from its capture on, an
    episode that ran out of time keeps its last area."""
    out = np.zeros(horizon + 1)
    for a, caught in zip(result["area"], result["captured"]):
        a = np.asarray(a, dtype=float)
        row = np.full(horizon + 1, 0.0 if caught else a[-1])
        if caught:
            a = a[:-1]  # the area at the capture step is the cell the capture ends: 0 from then on
        row[: min(len(a), horizon + 1)] = a[: horizon + 1]
        out += row
    return out / len(result["area"])
