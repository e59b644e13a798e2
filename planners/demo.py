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


def demo_problem(robot, scene: Scene, checker, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A start and goal for any robot in `scene`: of 512 uniform states, the two free ones whose
    tool positions lie farthest apart (the Panda's own problem is DEMO_START, DEMO_GOAL)."""
    from armfilter.errors import ArmfilterError

    q = robot.sample(512, np.random.default_rng([seed, 7]))
    q = q[checker.is_valid(q)][:128]
    if len(q) < 2:
        raise ArmfilterError(f"{robot.name} has fewer than 2 free states of 512 in scene {scene.name!r}")
    tip = robot.fk(q, reference=False)[:, -1, :3]
    far = np.linalg.norm(tip[:, None] - tip[None], axis=2)
    i, j = np.unravel_index(int(np.argmax(far)), far.shape)
    return q[i], q[j]


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="plan a built-in shelf problem with plain OMPL and with the plugin")
    from armfilter.cli import add_robot_arguments, positive_float, positive_int

    add_robot_arguments(p)
    p.add_argument("--model", help="the network (a checkpoint) for a robot without a shipped model; without one, "
                                   "only the exact modes run")
    p.add_argument("--seeds", type=positive_int, default=3, help="plans per mode (the table shows medians)")
    p.add_argument("--timeout", type=positive_float, default=20.0)
    p.add_argument("--out", default="demo.png", help="PNG of the scene and each mode's path")
    p.set_defaults(func=run, output_files=("out",))


def run(args) -> int:
    from armfilter.cli import robot_from_args
    from armfilter.exact import ExactChecker, densify
    from armfilter.figures import scene_with_paths
    from armfilter.network import Prefilter
    from armfilter.network.prefilter import shipped_models
    from armfilter.util.machine import this_machine

    from .config import MODES, SearchConfig
    from .setup import load_kernels, plan

    robot = robot_from_args(args)
    panda = args.urdf is None and args.robot == "panda"  # the built-in problem
    shipped = args.urdf is None and robot.name in shipped_models()
    prefilter = (Prefilter.load(args.model, robot=robot) if args.model
                 else Prefilter.load(robot.name, robot=robot) if shipped else None)
    checker = ExactChecker(robot, DEMO_SCENE)
    start, goal = (DEMO_START, DEMO_GOAL) if panda else demo_problem(robot, DEMO_SCENE, checker)
    modes = DEMO_MODES if prefilter else tuple(m for m in DEMO_MODES if not MODES[m].network)
    print(this_machine().describe(threads=prefilter.threads if prefilter else 1,
                                  precision=prefilter.PREDICT_PRECISION if prefilter else None))
    where = ("hand from the lower to the upper shelf compartment" if panda else
             "between the two free states of 512 whose tools lie farthest apart")
    print(f"{robot.name}, scene {DEMO_SCENE.name!r} ({len(DEMO_SCENE.obstacles)} obstacles): {where}; RRT-Connect, "
          f"{args.seeds} seeds per mode, medians" + ("" if prefilter else "; no model: the exact modes only"))
    print("loading the planner's compiled kernels (the first run after an install compiles them, ~1-2 min) ...",
          flush=True)
    print(f"kernels ready in {load_kernels(robot, network=prefilter is not None):.1f} s (once per process, not in the "
          f"times below)")
    if prefilter:
        prefilter.set_scene(DEMO_SCENE)
        print(f"network warm-up (the scene's voxel grid, once per scene, not in the times below): "
              f"{prefilter.warm_up():.3f} s")
    print(f"{'mode':20s} {'solved':>7s} {'time s':>8s} {'exact checks':>13s} {'network s':>10s} {'dense re-check':>15s}")
    drawn = {}

    def run_once(mode: str, seed: int):
        checker.forget()  # each run pays for its own gate
        return plan(robot, DEMO_SCENE, start, goal, mode=mode, prefilter=prefilter, checker=checker,
                    timeout=args.timeout, search=SearchConfig(seed=seed))

    for mode in modes:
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
