"""Lecture 06's target: MADDPG pursuers (Table 1) vs the Voronoi evader, time and capture rate.

Trains four pursuers with :func:`course_lib.pretrained.maddpg_pursuit.course_config`
(the paper's Table 1 with the course's changes: one shared actor, learning rates 3e-4/1e-3,
γ 0.95, τ 0.01, noise 0.6 → 0.1 over the first 5/7 of the steps, mini-batches of 512) on the
arena's symmetries (``--no-augment`` to switch that
off; ``--table1`` for Table 1 exactly, without them; ``--episodes`` × 256 transitions) and
reports, in one run:

* the wall time of the training (the issue's target: ≤ 15 minutes on the course machine);
* the capture-rate curve of the training episodes (last 50, with exploration noise, the
  paper's Figure 5): its value at episode 350 and the first episode at which it reaches
  90 % (the issue's target: ≥ 90 % within 350 episodes);
* a deterministic evaluation of the trained actors on ``--eval-episodes`` starts, next to
  random pursuers and pure pursuit on the same starts, with ratios.

    python benchmarks/pursuit_evasion.py [--episodes 350] [--seed 0] [--eval-episodes 100]
        [--json out.json] [--save-checkpoint]

``--set key=value`` overrides a field of the configuration (e.g. ``--set actor_lr=1e-3``).
``--save-checkpoint`` writes the actors and the record as the shipped checkpoint
(``course_lib/pretrained/maddpg_pursuit.{pt,json}``), the same as ``rlcourse train maddpg-pursuit``.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import json
import os
import platform
import sys
import time

import torch

from course_lib.pretrained import maddpg_pursuit as mp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=mp.PAPER_EPISODES)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--table1", action="store_true", help="Table 1 exactly (learning rates 1e-4)")
    ap.add_argument("--no-augment", action="store_true", help="no symmetry augmentation")
    ap.add_argument("--save-checkpoint", action="store_true")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = ast.literal_eval(value)
    cfg = (mp.paper_config if args.table1 else mp.course_config)(args.episodes, **overrides)
    print(f"{datetime.date.today()}  {platform.machine()}  torch {torch.__version__}  "
          f"load average {os.getloadavg()[0]:.1f}")
    print(cfg)
    t0 = time.perf_counter()
    augment = not (args.no_augment or args.table1)
    agents, history = mp.train_swarm(cfg, seed=args.seed, progress=True, augment=augment)
    minutes = (time.perf_counter() - t0) / 60
    command = "python benchmarks/pursuit_evasion.py " + " ".join(sys.argv[1:] if argv is None else argv)
    record = mp.make_record(agents, history, cfg, minutes, args.seed, command, augment, args.eval_episodes)
    record.update(load_average_end=round(os.getloadavg()[0], 2), episodes_budget=args.episodes,
                  overrides=overrides)
    curve = mp.capture_curve(history, 50)
    first90 = record["first_episode_capture_rate_90"]
    r, rnd = record["maddpg_capture_rate"], record["random_capture_rate"]
    pp = record["pure_pursuit_capture_rate"]
    print(f"\ntraining: {minutes:.1f} min for {len(curve)} episodes ({record['transitions']} transitions); "
          f"target ≤ 15 min")
    print(f"capture rate of the last 50 training episodes at episode 350: "
          f"{record['capture_rate_at_episode_350']}; first episode at ≥ 90 %: {first90} (target ≤ 350)")
    print(f"deterministic evaluation over {args.eval_episodes} starts: MADDPG {r:.2f}, random {rnd:.2f}, "
          f"pure pursuit {pp:.2f}; MADDPG / pure pursuit = {r / pp if pp else float('nan'):.2f}, "
          f"MADDPG − random = {r - rnd:+.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**record, "capture_curve": curve.tolist()}, f, indent=1)
    if args.save_checkpoint:
        mp.save_actors(agents, mp.CHECKPOINT)
        mp.RECORD.write_text(json.dumps(record, indent=1))
        print(f"wrote {mp.CHECKPOINT} and {mp.RECORD}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
