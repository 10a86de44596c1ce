"""Walker recipe research (issue 23): one training run with overrides, held-out evaluations on the way.

Trains ``ppo_walker.PREVIOUS_CONFIG`` (the recipe before round 5) with the round-2 recipe C on
top (32 envs x 256 steps, minibatches of 512, lr 1e-3 annealed over 2M steps, the σ bound
falling to e^-1.6) and then the JSON overrides given, on one core (torch with one thread;
``rollout_workers`` in the overrides uses more). Round 5's recipe is ``ppo_walker.CONFIG``
itself: ``--overrides '{"n_envs": 16, "gamma": 0.99, "log_std_bounds": null,
"log_std_max_final": null, "lr_decay_steps": 2293760, "rollout_workers": 2,
"mean_bound_coef": 0.1}' --steps 2293760`` (MB1 in benchmarks/RESULTS.md). Every ``--every``
updates it evaluates 10 deterministic episodes from seed 200 000 and logs the best average of
100 training episodes so far; from 1M steps on it saves a snapshot every ``--save-every``
updates. At the end: 100 deterministic episodes from seed 300 000. The record's evaluation
seeds (1000...) are never used here: choices are made on these.

    PYTHONPATH=$PWD python benchmarks/walker_research.py NAME SEED [--overrides JSON] \\
        [--steps 1998848] [--every 25] [--save-every 12] [--out /tmp/walker_research]
    PYTHONPATH=$PWD python benchmarks/walker_research.py --evaluate 'DIR/NAME_s0_*.pt' [--episodes 50]

``--init SNAPSHOT`` continues a saved agent (its weights and observation statistics; the reward
scaling and Adam start afresh), as round 3's second phase did: R2 on seed S was
``R2 5+S --init DIR/K_sS_144.pt --steps 802816 --overrides '{"batch_size": 64, "lr": 3e-4,
"lr_decay_steps": 802816}'`` after ``K S --overrides '{"log_std_max_final": null}'`` (seed 0's
snapshot from the full K run; seeds 1 and 2 with ``--steps 1179648``, their ``_final.pt``).

The training seconds it logs leave the evaluations out.
"""

from __future__ import annotations

import argparse
import glob
import json
import re
import time
from pathlib import Path

import torch

from course_lib.algos import ppo
from course_lib.pretrained import ppo_walker as pw

RECIPE_C = {"n_envs": 32, "n_steps": 256, "batch_size": 512, "lr": 1e-3, "lr_decay_steps": 2_000_000,
            "log_std_max_final": -1.6}


def evaluate_snapshots(pattern: str, episodes: int, seed: int) -> None:
    def update_of(path):
        return int(re.findall(r"_(\d+)\.pt$", path)[0])

    for f in sorted(glob.glob(pattern), key=update_of):
        t = time.perf_counter()
        r = ppo.evaluate(ppo.PPOAgent.load(f), episodes=episodes, seed=seed)
        print(f"{f}: {r.mean():.1f} ± {r.std():.1f}, lowest {r.min():.1f}, falls {(r < 0).sum()}, "
              f"below 300 {(r < 300).sum()} of {episodes}  ({time.perf_counter() - t:.0f} s)", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", nargs="?")
    parser.add_argument("seed", nargs="?", type=int)
    parser.add_argument("--overrides", default="{}", help="JSON: PPOConfig fields over recipe C")
    parser.add_argument("--steps", type=int, default=244 * 8192)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--save-every", type=int, default=12)
    parser.add_argument("--out", type=Path, default=Path("/tmp/walker_research"))
    parser.add_argument("--evaluate", metavar="PATTERN", help="evaluate saved snapshots instead")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--init", type=Path, help="continue this saved agent")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.evaluate:
        return evaluate_snapshots(args.evaluate, args.episodes, 300_000)
    if args.name is None or args.seed is None:
        parser.error("NAME and SEED are needed to train")
    over = json.loads(args.overrides)
    if over.get("log_std_bounds") is not None:
        over["log_std_bounds"] = tuple(over["log_std_bounds"])
    cfg = ppo.PPOConfig(**{**pw.PREVIOUS_CONFIG, **RECIPE_C, **over, "total_steps": args.steps,
                           "seed": args.seed})
    args.out.mkdir(parents=True, exist_ok=True)
    print(cfg, flush=True)
    t0, eval_seconds = time.perf_counter(), [0.0]

    def callback(h, agent):
        k = len(h["steps"])
        if h["steps"][-1] >= 1_000_000 and k % args.save_every == 0:
            agent.save(args.out / f"{args.name}_s{args.seed}_{k}.pt")
        if k % args.every == 0:
            te = time.perf_counter()
            r = ppo.evaluate(agent, episodes=10, seed=200_000)
            eval_seconds[0] += time.perf_counter() - te
            best = pw.moving_average_max(h["all_returns"]) if len(h["all_returns"]) >= 100 else float("nan")
            bound = agent.net.bounds[1] if agent.net.bounds else float("nan")
            print(f"update {k}, {h['steps'][-1]} steps, {time.perf_counter() - t0 - eval_seconds[0]:.0f} s: "
                  f"held-out {r.mean():.1f} (falls {(r < 0).sum()} of 10), best average of 100 training "
                  f"episodes {best:.1f}, σ bound e^{bound:.2f}", flush=True)

    init = ppo.PPOAgent.load(args.init) if args.init else None
    agent, h = ppo.train(cfg, progress=False, callback=callback, init=init)
    seconds = time.perf_counter() - t0 - eval_seconds[0]
    agent.save(args.out / f"{args.name}_s{args.seed}_final.pt")
    r = ppo.evaluate(agent, episodes=100, seed=300_000)
    print(f"end: {h['steps'][-1]} steps in {seconds:.0f} s of training; 100 held-out episodes "
          f"{r.mean():.1f} ± {r.std():.1f}, lowest {r.min():.1f}, falls {(r < 0).sum()}; best average of 100 "
          f"training episodes {pw.moving_average_max(h['all_returns']):.1f}", flush=True)


if __name__ == "__main__":
    main()
