"""The shipped PPO walker under other rounding: how much its 100-episode evaluation depends on the last bit.

A deterministic walk is a long chain of matrix products and Box2D steps, so a machine whose
CPU or library build rounds one product differently may send the walker on another path.
This script stands in for other machines: it multiplies every weight of the shipped policy by
``1 + 2**-23 * z`` (``z`` standard normal, drawn with ``torch.Generator().manual_seed(k)``), a
change of about one float32 unit in the last place, and evaluates the record's 100 episodes
(seeds 1000...) for each ``k``, after the unperturbed weights. Lecture 04's full-mode check
(mean >= 300, at most 2 falls) is what every row must pass.

    python benchmarks/walker_rounding.py [--draws 1 2 3 4 5 6 7 8]
"""

from __future__ import annotations

import argparse
import time

import torch

from course_lib.algos import ppo
from course_lib.pretrained import ppo_walker


def perturbed(k: int):
    agent = ppo_walker.load()
    if k:
        gen = torch.Generator().manual_seed(k)
        with torch.no_grad():
            for p in agent.net.parameters():
                p.mul_(1 + 2.0**-23 * torch.randn(p.shape, generator=gen))
    return agent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, nargs="+", default=list(range(1, 9)))
    args = ap.parse_args()
    torch.set_num_threads(1)
    rec = ppo_walker.record()
    print(f"record: {rec['eval_mean_return']:.2f} ± {rec['eval_std_return']:.2f}, lowest "
          f"{rec['eval_min_return']:.1f} ({rec['date']}, {rec['machine']}); torch {torch.__version__}")
    for k in [0, *args.draws]:
        t = time.perf_counter()
        r = ppo.evaluate(perturbed(k), episodes=ppo_walker.EVAL_EPISODES, seed=ppo_walker.EVAL_SEED)
        falls = int((r < 0).sum())
        verdict = "passes" if r.mean() >= 300 and falls <= 2 else "FAILS"
        print(f"{'unperturbed' if k == 0 else f'draw {k}':>11}: {r.mean():.2f} ± {r.std():.2f}, lowest "
              f"{r.min():.1f}, falls {falls}, below 300 {(r < 300).sum()}; lecture 04's check {verdict} "
              f"({time.perf_counter() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
