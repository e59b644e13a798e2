"""How often random states collide in the paper's random scenes, and how fast FK and the exact
check run. Writes JSON.

    python -m experiments.scene_statistics --robot panda --scenes 100 --states 500 --out stats.json
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

from armfilter import Robot
from armfilter.exact import ExactChecker
from armfilter.scenes.scene import BASE_KEEP_OUT, PAPER_WORKSPACE, Scene
from armfilter.util.io import write_json
from armfilter.util.progress import progress
from armfilter.util.timing import median_seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--states", type=int, default=500, help="uniform states per scene")
    parser.add_argument("--speed-batch", type=int, default=8192)
    parser.add_argument("--out", help="JSON output path")
    args = parser.parse_args(argv)

    robot = Robot.load(args.robot)
    fractions, per_body, check_seconds = [], [], 0.0
    for seed in range(args.scenes):
        q = robot.sample(args.states, np.random.default_rng([seed, 2]))
        with ExactChecker(robot, Scene.random(seed)) as checker:
            start = time.perf_counter()
            d = checker.depths(q)
            check_seconds += time.perf_counter() - start
        fractions.append(float((d > 0).any(axis=1).mean()))
        per_body.append((d > 0).mean(axis=0))
        progress(f"scene {seed + 1}/{args.scenes}: colliding {np.mean(fractions):.1%}")
    print(file=sys.stderr)

    q = robot.sample(args.speed_batch, 0)
    fk_numpy = median_seconds(lambda: robot.fk(q))
    qt = torch.as_tensor(q)
    fk_torch = median_seconds(lambda: robot.fk(qt))
    with ExactChecker(robot, Scene.random(0)) as checker:
        exact = median_seconds(lambda: checker.depths(q), repeats=3)
        single = median_seconds(lambda: [checker.state_is_valid(s) for s in q[:2048].tolist()], repeats=3)
    n = args.speed_batch
    report = {
        "robot": robot.name,
        "workspace": PAPER_WORKSPACE,
        "keep_out": BASE_KEEP_OUT,
        "scenes": args.scenes,
        "states_per_scene": args.states,
        "colliding_state_fraction": {"mean": float(np.mean(fractions)), "median": float(np.median(fractions)),
                                     "p10": float(np.percentile(fractions, 10)),
                                     "p90": float(np.percentile(fractions, 90))},
        "colliding_body_fraction": dict(zip(robot.body_names, np.mean(per_body, axis=0).round(4).tolist())),
        "exact_us_per_state_in_statistics_run": check_seconds / (args.scenes * args.states) * 1e6,
        "speed_batch": n,
        "fk_numpy_us_per_state": fk_numpy / n * 1e6,
        "fk_torch_us_per_state": fk_torch / n * 1e6,
        "exact_depths_us_per_state": exact / n * 1e6,
        "exact_single_state_validity_us": single / 2048 * 1e6,
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
    }
    for key, value in report.items():
        print(f"{key}: {value}")
    if args.out:
        write_json(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
