"""Planner-sized prediction speed, features included: Prefilter.predict (the compiled sparse path)
against predict_reference (dense features + torch) and the exact checker, side by side.

    python -m experiments.prediction_speed --batch 1 16 64 1024 8192 --out prediction_speed

States are uniform in one scene (a MotionBenchMaker scene when the problems are present, else
a random paper scene) whose voxel grid is filled first (warm, as in planning). Prints the
machine (CPU, instruction sets, threads, precision) and us per call and per state; every
figure is the median of --repeats timed calls. Writes OUT.json and OUT.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from armfilter.exact import ExactChecker
from armfilter.network import Prefilter
from armfilter.scenes import Scene, read_scene
from armfilter.util.io import write_atomic, write_json
from armfilter.util.machine import this_machine
from armfilter.util.timing import median_seconds
from experiments.plan_benchmark import DEFAULT_PROBLEMS


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64, 1024, 8192])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--model", default="panda", help="a shipped model's name or a checkpoint (its robot is used)")
    parser.add_argument("--precision", choices=["float32", "bfloat16"], default="float32",
                        help="precision of the reference path (the compiled path is float32)")
    parser.add_argument("--scene", default=str(DEFAULT_PROBLEMS / "bookshelf_tall" / "scene0001.yaml"))
    parser.add_argument("--out", help="output path without extension")
    args = parser.parse_args(argv)
    if min(args.batch) <= 0 or args.repeats <= 0 or args.threads <= 0:
        parser.error("--batch, --repeats and --threads must be positive")
    prefilter = Prefilter.load(args.model, precision=args.precision, threads=args.threads)
    robot = prefilter.robot
    machine = this_machine().describe(threads=args.threads, precision="float32 (reference: " + args.precision + ")")
    print(machine)
    print(f"model {args.model} ({robot.name})")
    scene = read_scene(args.scene) if Path(args.scene).is_file() else Scene.random(0)
    prefilter.set_scene(scene)
    prefilter.warm_up(max(8192, max(args.batch)))
    rows = []
    with ExactChecker(robot, scene) as checker:
        for batch in args.batch:
            q = robot.sample(batch, np.random.default_rng(batch))
            prefilter.predict_reference(q)  # fills what the warm-up missed
            error = float(np.abs(prefilter.predict(q) - prefilter.predict_reference(q)).max())
            repeats = args.repeats if batch < 1024 else max(3, args.repeats // 5)
            fast = median_seconds(lambda: prefilter.predict(q), repeats=repeats)
            reference = median_seconds(lambda: prefilter.predict_reference(q), repeats=repeats)
            exact = median_seconds(lambda: checker.is_valid(q, check_limits=False), repeats=max(3, repeats // 3))
            rows.append({"batch": batch, "predict_us_per_call": fast * 1e6, "predict_us_per_state": fast / batch * 1e6,
                         "reference_us_per_call": reference * 1e6, "exact_is_valid_us_per_state": exact / batch * 1e6,
                         "max_abs_difference": error})
            print(f"batch {batch}: {fast * 1e6:.1f} us/call", file=sys.stderr)
    lines = ["| batch | predict us/call | predict us/state | reference us/call | exact is_valid us/state | "
             "max |predict - reference| |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['batch']} | {r['predict_us_per_call']:.1f} | {r['predict_us_per_state']:.2f} | "
              f"{r['reference_us_per_call']:.1f} | {r['exact_is_valid_us_per_state']:.1f} | {r['max_abs_difference']:.1e} |"
              for r in rows]
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        write_json(args.out + ".json", {"args": vars(args), "machine": machine, "rows": rows})
        write_atomic(args.out + ".md", table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
