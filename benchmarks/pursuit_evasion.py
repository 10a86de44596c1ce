"""Lecture 06's target: the MADDPG swarm against pure pursuit, training time, capture rate and time.

Trains four pursuers with :func:`course_lib.pretrained.maddpg_pursuit.course_config` in the env of
:data:`~course_lib.pretrained.maddpg_pursuit.COURSE_ENV` on the arena's symmetries (``--no-augment``
to switch that off; ``--table1`` for Table 1 exactly, in the paper's env, without them;
``--episodes`` × 256 transitions) and reports, in one run:

* the wall time of the training (the target: ≤ 15 minutes on the course machine, alone);
* the capture-rate curve of the training episodes (last 50, with exploration noise, the
  paper's Figure 5) and the mean capture time over the same window;
* a deterministic evaluation of the trained actors on ``--eval-episodes`` starts from the
  reserved evaluation seeds (``maddpg_pursuit.EVAL_SEED`` …, never used to choose anything),
  next to random pursuers, pure pursuit and the Voronoi heuristic on the same starts: capture
  rates, mean steps to capture, the ratio of capture times (target: swarm ≤ 0.85 × pure
  pursuit, with a capture rate ≥ pure pursuit's), the evader's mean Voronoi area, the pursuers'
  angular spread at capture, and the test of cooperation: the same actors shown their teammates
  frozen where they stood at the start.

    python benchmarks/pursuit_evasion.py [--episodes 350] [--seed 0] [--eval-episodes 200]
        [--json out.json] [--save-checkpoint] [--set key=value] [--env key=value]

``--set key=value`` overrides a field of the MADDPG configuration (e.g. ``--set actor_lr=1e-3``),
``--env key=value`` an option of the env (e.g. ``--env reward='distance'``).
``--residual`` trains lecture 06's residual swarm instead
(:mod:`course_lib.pretrained.maddpg_pursuit_residual`: a correction of the Voronoi heuristic, the
area reward). ``--save-checkpoint`` writes the actors and the record as the shipped checkpoint
(``course_lib/pretrained/maddpg_pursuit.{pt,json}``, the same as ``rlcourse train maddpg-pursuit``;
with ``--residual`` ``maddpg_pursuit_residual.{pt,json}``).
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
from course_lib.pretrained import maddpg_pursuit_residual as mpr


def _pairs(items):
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value  # a bare word, e.g. --env reward=area
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=None,
                    help="budget in episodes of 256 transitions (default: the recipe's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-episodes", type=int, default=mp.EVAL_EPISODES)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--table1", action="store_true", help="Table 1 exactly, paper's env")
    ap.add_argument("--no-augment", action="store_true", help="no symmetry augmentation")
    ap.add_argument("--residual", action="store_true",
                    help="the residual swarm's recipe (maddpg_pursuit_residual), not the swarm from scratch")
    ap.add_argument("--save-checkpoint", action="store_true")
    args = ap.parse_args(argv)
    if args.residual and args.table1:
        ap.error("--residual and --table1 are two different recipes; choose one")
    overrides = _pairs(args.set)
    base_env = mp.PAPER_ENV if args.table1 else mpr.RESIDUAL_ENV if args.residual else mp.COURSE_ENV
    env = {**base_env, **_pairs(args.env)}
    make_config = (mp.paper_config if args.table1 else mpr.residual_config if args.residual
                   else mp.course_config)
    if args.episodes is None:
        args.episodes = mpr.EPISODES if args.residual else mp.PAPER_EPISODES
    cfg = make_config(args.episodes, **overrides)
    print(f"{datetime.datetime.now():%Y-%m-%d %H:%M}  {platform.machine()}  torch {torch.__version__}  "
          f"load average {os.getloadavg()[0]:.1f}")
    print(cfg, "env:", env)
    t0 = time.perf_counter()
    augment = not (args.no_augment or args.table1)
    agents, history = mp.train_swarm(cfg, seed=args.seed, progress=True, augment=augment, env=env)
    minutes = (time.perf_counter() - t0) / 60
    command = "python benchmarks/pursuit_evasion.py " + " ".join(sys.argv[1:] if argv is None else argv)
    record = mp.make_record(agents, history, cfg, minutes, args.seed, command, augment, args.eval_episodes)
    record.update(load_average_end=round(os.getloadavg()[0], 2), episodes_budget=args.episodes,
                  overrides=overrides)
    s = mp.summary(record)
    print(f"\ntraining: {minutes:.1f} min for {record['training_episodes']} episodes "
          f"({record['transitions']} transitions); target ≤ 15 min alone on the 2-core machine")
    print(f"last 50 training episodes at episode 350: capture rate {record['capture_rate_at_episode_350']}, "
          f"mean capture time {record['capture_steps_at_episode_350']}; first episode at ≥ 90 %: "
          f"{record['first_episode_capture_rate_90']}")
    print(f"deterministic evaluation, {args.eval_episodes} starts from seed {mp.EVAL_SEED}:")
    for name in ("maddpg", "maddpg_frozen", *mp.BASELINES):
        steps = s[f"{name}_mean_capture_steps"]
        gap = s[f"{name}_median_gap_deg"]
        print(f"  {name:13s} capture rate {s[f'{name}_capture_rate']:.2f}, mean steps to capture "
              + (f"{steps:.1f}" if steps is not None else "-")
              + f", mean episode length {s[f'{name}_mean_steps']:.1f}, evader's mean area over "
              f"{mp.AREA_STEPS} steps {s[f'{name}_mean_area']:.0f} m², median angular gap at capture "
              + (f"{gap:.0f}°, surrounded {100 * s[f'{name}_surrounded']:.0f} %" if gap is not None else "-"))
    print("  (maddpg_frozen: the same actors, each shown its teammates where they stood at the start)")
    ratio = s["capture_time_vs_pure_pursuit"]
    print(f"MADDPG capture time / pure pursuit's = {ratio:.2f} (target ≤ 0.85)" if ratio is not None else
          "MADDPG captured nothing")
    print(f"MADDPG capture rate − pure pursuit's = "
          f"{s['maddpg_capture_rate'] - s['pure_pursuit_capture_rate']:+.3f} (target ≥ 0)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**record, "capture_curve": mp.capture_curve(history).tolist(),
                       "capture_time_curve": mp.capture_time_curve(history).tolist()}, f, indent=1)
    if args.save_checkpoint:
        where = mpr if args.residual else mp
        mp.save_actors(agents, where.CHECKPOINT)
        where.RECORD.write_text(json.dumps(record, indent=1))
        print(f"wrote {where.CHECKPOINT} and {where.RECORD}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
