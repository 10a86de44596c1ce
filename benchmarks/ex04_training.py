"""Exercise 4-3's training case: how much the reference update gains on the pendulum, per seed.

The grader's last 4-3 case (``course_lib.grading.definitions.ex04_ppo``) trains PPO on
``Pendulum-v1`` for 20 updates of 2048 steps with the student's ``ppo_update`` and asks the
deterministic policy to gain at least ``MARGIN`` over the untrained network on the same 10
starts. This prints that gain for the solution notebook's update and for one that climbs its
loss (the sign of the learning rate flipped); it sizes ``MARGIN``. Case ``k``'s inputs (the
training seed and the evaluation starts) are drawn as the grader draws them, from
``numpy.random.default_rng(k)`` (the grader seeds its generator from its secret salt).

    PYTHONPATH=$PWD python benchmarks/ex04_training.py [--cases 0 20] [--only reference]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from course_lib.grading.definitions import ex04_ppo as d
from course_lib.grading.runners import ex04_ppo as run
from tests.grading_contract import solution_function


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, nargs=2, default=[0, 20], metavar=("FIRST", "END"),
                        help="draw the inputs of cases FIRST..END-1")
    parser.add_argument("--only", choices=("reference", "ascends the loss"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    reference = solution_function("4-3")

    def ascends(net, opt, rollout, *rest):
        for group in opt.param_groups:
            group["lr"] = -group["lr"]
        reference(net, opt, rollout, *rest)

    print(f"load average {os.getloadavg()[0]:.1f}; margin asked: {d.MARGIN:.0f}")
    case = next(c for c in d.UPDATE.cases if c.drive is not None)
    for name, fn in (("reference", reference), ("ascends the loss", ascends)):
        if args.only and name != args.only:
            continue
        gains = []
        for seed in range(*args.cases):
            t0 = time.perf_counter()
            inputs = case.inputs(np.random.default_rng(seed))
            before, after = d.pendulum_gain(inputs, lambda a, fn=fn: run.update(fn, a))
            gains.append(after - before)
            print(f"{name:17s} case {seed} (seed {inputs['seed']}): before {before:7.1f} after "
                  f"{after:7.1f} gain {after - before:6.1f} -> "
                  f"{'pass' if after - before >= d.MARGIN else 'fail'}  ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
        fails = sum(g < d.MARGIN for g in gains)
        print(f"{name}: {len(gains)} cases, gain {min(gains):.1f} to {max(gains):.1f} (median "
              f"{np.median(gains):.1f}), {fails} below the margin {d.MARGIN:.0f}")


if __name__ == "__main__":
    main()
