"""Exercise 9-3's outcome cases: how far the model features get, per grader-drawn case.

Exercise 9-3 (``course_lib.grading.definitions.ex09_distributed_ac``) is graded on what the
lecture's diffusion actor–critic learns with the student's features: the median of the runs
must close at least ``1 - BAR`` of the gap from the uniform policy to the optimum J*. The
grader draws each case's seed (and, in the last case, five drivers) from its secret salt, a new
one for every output folder; here case ``k``'s inputs are drawn from
``numpy.random.default_rng(k)``, the way the grader draws them. This prints the median gap of
the solution notebook's features on every case, and that of a wrong design (one indicator for
the whole road: the policy cannot change from highway to exit), and says how many fail.

    PYTHONPATH=$PWD python benchmarks/ex09_features.py [--cases 0 50] [--only CASE_NAME_PART]
    PYTHONPATH=$PWD python benchmarks/ex09_features.py --traps

``--traps`` measures instead how often a single run of the learner, with the model features,
ends far from J* (its gap above the bar), on 200 runs of four late-exit tasks, and what that
rate means for the median of ``N_RUNS`` runs (binomial: the median fails when half the runs do).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from math import comb

import numpy as np

from course_lib.algos import distributed_ac as ref
from course_lib.grading.definitions import ex09_distributed_ac as d
from course_lib.grading.runners import ex09_distributed_ac as run
from tests.grading_contract import solution_function


def median_gap(inputs: dict, features) -> float:
    """The judge's own measure: the median run's remaining gap to J* (0: optimal, 1: uniform)."""
    tasks = {k: inputs[k] for k in ("p_exit_move", "exit_reward", "behaviour_p_exit", "gamma")}
    prob = ref.highway_tasks(**tasks)
    prob = dataclasses.replace(prob, Psi=np.asarray(features, dtype=float))
    J_star = ref.exhaustive_search(prob)["J"]
    J0 = float(ref.objective(prob, np.full((prob.n_states, 2), 0.5)))
    h = ref.run_actor_critic(prob, "etd", n_steps=inputs["n_steps"], n_runs=inputs["n_runs"], p_link=0.8,
                             record_every=inputs["n_steps"], seed=inputs["seed"], **d.STEPS)
    return float(np.median((J_star - ref.history_objective(prob, h)[-1].mean(-1)) / (J_star - J0)))


def one_stretch(p_exit_move, exit_reward, behaviour_p_exit, gamma):
    """A wrong design: one exit indicator everywhere, so one exit probability for the whole road."""
    S = ref.highway_tasks(p_exit_move=p_exit_move, exit_reward=exit_reward,
                          behaviour_p_exit=behaviour_p_exit, gamma=gamma).n_states
    psi = np.zeros((S, 2, 1))
    psi[:-1, 1, 0] = 1.0
    return psi


def p_median_fails(p: float, n: int) -> float:
    """The chance that at least half of ``n`` independent runs are bad, each with chance ``p``."""
    return sum(comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(n // 2, n + 1))


def traps(model) -> None:
    failed = {"p_exit_move": [0.8, 0.8, 0.7, 1.0, 0.9],  # the draw a test run's grader failed on
              "exit_reward": [-1.15, -1.02, -1.1, -1.05, -1.1],
              "behaviour_p_exit": [0.5, 0.55, 0.45, 0.45, 0.55], "gamma": 0.65}

    def drawn(case, k):
        return {key: v for key, v in case.inputs(np.random.default_rng(k)).items() if key in failed}

    tasks = {"a test run's failing draw": failed, "the lecture's drivers": drawn(d.FEATURES.cases[0], 0)}
    for k in (3, 206):
        tasks[f"grader draw {k}"] = drawn(d.FEATURES.cases[2], k)
    worst = 0.0
    for name, t in tasks.items():
        prob = ref.highway_tasks(**t)
        prob = dataclasses.replace(prob, Psi=run.features(model, t))
        best = ref.exhaustive_search(prob)
        J0 = float(ref.objective(prob, np.full((prob.n_states, 2), 0.5)))
        h = ref.run_actor_critic(prob, "etd", n_steps=15_000, n_runs=200, p_link=0.8, record_every=15_000,
                                 seed=7, **d.STEPS)
        gap = (best["J"] - ref.history_objective(prob, h)[-1].mean(-1)) / (best["J"] - J0)
        rate = float((gap > d.BAR).mean())
        worst = max(worst, rate)
        print(f"{name} (optimum exits from {d._first_exit(best['policy'])}): {(gap > d.BAR).sum()} of 200 "
              f"runs above the bar ({100 * rate:.1f} %), the worst ends at gap {gap.max():.2f}", flush=True)
    for n in (4, 8, d.N_RUNS):
        print(f"median of {n} runs fails (at the worst rate, {100 * worst:.1f} %): "
              f"1 in {1 / p_median_fails(worst, n):.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, nargs=2, default=[0, 50], metavar=("FIRST", "END"))
    parser.add_argument("--only", help="only the cases whose name contains this")
    parser.add_argument("--traps", action="store_true", help="the rate of single runs that fail (see above)")
    args = parser.parse_args()
    model = solution_function("9-3")
    if args.traps:
        return traps(model)
    print(f"bar: the median gap must be at most {d.BAR}")
    for case in d.FEATURES.cases:
        if args.only and args.only not in case.name:
            continue
        for name, fn in (("solution", model), ("one stretch", one_stretch)):
            gaps, t0 = [], time.perf_counter()
            for k in range(*args.cases):
                inputs = case.inputs(np.random.default_rng(k))
                gaps.append(median_gap(inputs, run.features(fn, inputs)))
            g = np.asarray(gaps)
            print(f"{case.name} | {name}: {len(g)} cases, median gap {g.min():.4f} to {g.max():.4f} "
                  f"(median {np.median(g):.4f}); {(g > d.BAR).sum()} above the bar  "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
            if name == "solution":
                worst = np.argsort(g)[-3:][::-1]
                print("   worst cases:", ", ".join(f"{int(k) + args.cases[0]}: {g[k]:.4f}" for k in worst))


if __name__ == "__main__":
    main()
