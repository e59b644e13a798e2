"""`armfilter demo`: plan a built-in shelf problem with plain OMPL and with the plugin."""
from __future__ import annotations

import numpy as np

from armfilter.scenes import Obstacle, Scene

DEMO_SCENE = Scene((
    Obstacle("box", (0.8, 1.2, 0.04), (0.65, 0.0, 0.18), name="table"),
    Obstacle("box", (0.4, 0.02, 0.62), (0.7, -0.3, 0.51), name="shelf_left"),
    Obstacle("box", (0.4, 0.02, 0.62), (0.7, 0.3, 0.51), name="shelf_right"),
    Obstacle("box", (0.4, 0.62, 0.02), (0.7, 0.0, 0.5), name="shelf_middle"),
    Obstacle("box", (0.4, 0.62, 0.02), (0.7, 0.0, 0.82), name="shelf_top"),
    Obstacle("box", (0.02, 0.62, 0.62), (0.9, 0.0, 0.51), name="shelf_back"),
    Obstacle("cylinder", (0.04, 0.2), (0.45, -0.45, 0.3), name="can"),
), name="demo-shelf")
"""A table with a two-compartment shelf on it, in the style of MotionBenchMaker's bookshelves."""
DEMO_START = np.array([-0.2232, 0.491, 0.4401, -1.9672, 0.016, 3.2377, 1.1204])
"""The Panda's hand in the lower compartment."""
DEMO_GOAL = np.array([0.2263, 1.1086, -1.5607, -0.6789, 1.4734, 2.378, 2.2998])
"""The Panda's hand in the upper compartment."""
DEMO_MODES = ("exact-default", "exact", "prefilter", "lazy", "lazy+prefilter")
"""Every mode of planners.config.MODES."""


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="plan a built-in shelf problem with plain OMPL and with the plugin")
    from armfilter.cli import positive_float, positive_int

    p.add_argument("--seeds", type=positive_int, default=3, help="plans per mode (the table shows medians)")
    p.add_argument("--timeout", type=positive_float, default=20.0)
    p.add_argument("--out", default="demo.png", help="PNG of the scene and each mode's path")
    p.set_defaults(func=run, output_files=("out",))


def run(args) -> int:
    from armfilter import Robot
    from armfilter.exact import ExactChecker, densify
    from armfilter.figures import scene_with_paths
    from armfilter.network import Prefilter

    from .config import SearchConfig
    from .setup import plan

    robot = Robot.load("panda")
    prefilter = Prefilter.load("panda", robot=robot)
    checker = ExactChecker(robot, DEMO_SCENE)
    from armfilter.util.machine import this_machine

    print(this_machine().describe(threads=prefilter.threads, precision=prefilter.PREDICT_PRECISION))
    print(f"Panda, scene {DEMO_SCENE.name!r} ({len(DEMO_SCENE.obstacles)} obstacles): hand from the lower to the "
          f"upper shelf compartment; RRT-Connect, {args.seeds} seeds per mode, medians")
    prefilter.set_scene(DEMO_SCENE)
    print(f"network warm-up (the scene's voxel grid, once per scene, not in the times below): "
          f"{prefilter.warm_up():.3f} s")
    print(f"{'mode':20s} {'solved':>7s} {'time s':>8s} {'exact checks':>13s} {'network s':>10s} {'dense re-check':>15s}")
    drawn = {}

    def run_once(mode: str, seed: int):
        checker.forget()  # each run pays for its own gate
        return plan(robot, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode=mode, prefilter=prefilter, checker=checker, timeout=args.timeout, search=SearchConfig(seed=seed))

    for mode in DEMO_MODES:
        results = [run_once(mode, s) for s in range(args.seeds)]
        solved = [r for r in results if r.solved]
        valid = sum(r.dense_check.valid for r in solved)
        print(f"{mode:20s} {len(solved):>3d}/{len(results):<3d} {np.median([r.planning_seconds for r in results]):8.3f} "
              f"{np.median([r.exact_checks for r in results]):13.0f} {np.median([r.network_seconds for r in results]):10.3f} "
              f"{f'{valid}/{len(solved)} valid':>15s}")
        if solved:
            seed = next(i for i, r in enumerate(results) if r.solved)
            first = results[seed]
            label = f"{mode}, seed {seed}" + ("" if first.dense_check.valid else ": penetrates")
            drawn[label] = (robot.fk(first.path, reference=False)[:, :, :3], robot.fk(densify(first.path))[:, -1, :3])
    if drawn:
        scene_with_paths(DEMO_SCENE, drawn, args.out, title="each mode's path: the hand (red), the arm at the waypoints")
        print(f"wrote {args.out} ({len(drawn)} modes)")
    return 0
