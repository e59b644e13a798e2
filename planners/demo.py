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
    """A start and goal for any robot in `scene` that the search has to work for: of 512 uniform
    states, among the free ones, the two whose tool positions lie farthest apart and whose straight
    motion collides (the pair farthest apart when every straight motion is free; the Panda's own
    problem is DEMO_START, DEMO_GOAL). The farthest pair alone was a straight line for the KUKA
    and the xArm7: two exact checks, and nothing for the network to do."""
    from armfilter.errors import ArmfilterError
    from armfilter.exact.paths import segment_states

    q = robot.sample(512, np.random.default_rng([seed, 7]))
    q = q[checker.is_valid(q)][:128]
    if len(q) < 2:
        raise ArmfilterError(f"{robot.name} has fewer than 2 free states of 512 in scene {scene.name!r}")
    tip = robot.fk(q, reference=False)[:, -1, :3]
    far = np.linalg.norm(tip[:, None] - tip[None], axis=2)
    order = np.argsort(-far, axis=None)[::2][:200]  # each pair once (the matrix is symmetric), farthest first
    pairs = [np.unravel_index(int(k), far.shape) for k in order]
    for i, j in pairs:
        if checker.first_collision(segment_states(q[i], q[j], 0.05), check_limits=False) >= 0:
            return q[i], q[j]
    i, j = pairs[0]
    return q[i], q[j]


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="plan a built-in shelf problem with plain OMPL and with the plugin")
    from armfilter.cli import add_robot_arguments, positive_int

    from .config import timeout_arg

    add_robot_arguments(p)
    p.add_argument("--model", help="the network (a checkpoint) for a robot without a shipped model; without one, "
                                   "only the exact modes run")
    p.add_argument("--seeds", type=positive_int, default=3, help="plans per mode (the table shows medians)")
    p.add_argument("--timeout", type=timeout_arg, default=20.0)
    p.add_argument("--out", default="demo.png", help="PNG of the scene and each mode's path")
    p.set_defaults(func=run, output_files=("out",))


def run(args) -> int:
    from armfilter.cli import robot_from_args
    from armfilter.exact import ExactChecker, densify
    from armfilter.figures import scene_with_paths
    from armfilter.network import Prefilter
    from armfilter.network.prefilter import shipped_models
    from armfilter.util.machine import this_machine

    from .config import MODES, NETWORK_AFTER, SearchConfig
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
    print("network modes use the network from their first motion here (network_after=0; plan's default hands over "
          f"after {NETWORK_AFTER} exact motions, and only where this machine's stored costs say a network motion is "
          f"the cheaper: planners.costs)")
    print(f"{'mode':20s} {'solved':>7s} {'time s':>8s} {'states':>8s} {'motions':>8s} {'predicted':>10s} "
          f"{'network s':>10s} {'length':>7s} {'trajectory s':>13s} {'dense re-check':>15s}")
    drawn = {}

    def run_once(mode: str, seed: int):
        checker.forget()  # each run pays for its own gate
        search = SearchConfig(seed=seed, network_after=0 if MODES[mode].network else NETWORK_AFTER)
        return plan(robot, DEMO_SCENE, start, goal, mode=mode, prefilter=prefilter, checker=checker,
                    timeout=args.timeout, search=search)

    for mode in modes:
        results = [run_once(mode, s) for s in range(args.seeds)]
        solved = [r for r in results if r.solved]
        valid = sum(r.dense_check.valid for r in solved)
        def med(values):
            return float(np.median(values)) if values else float("nan")

        print(f"{mode:20s} {len(solved):>3d}/{len(results):<3d} {med([r.planning_seconds for r in results]):8.3f} "
              f"{med([r.search.states for r in results]):8.0f} {med([r.search.motions for r in results]):8.0f} "
              f"{med([r.network_states for r in results]):10.0f} {med([r.network_seconds for r in results]):10.3f} "
              f"{med([r.path_length for r in solved]):7.2f} "
              f"{med([r.trajectory.duration for r in solved if r.trajectory is not None]):13.2f} "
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
