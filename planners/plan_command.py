"""`armfilter plan`: plan one query and write the certified path and its trajectory (JSON; CSV and a
figure on request).

The scene comes from a MoveIt scene or armfilter JSON file (`--scene`), a point cloud file
(`--cloud`: .npy, .ply, .pcd) or a depth image (`--depth` with `--intrinsics` and
`--camera-pose`), or a scene file and sensed points together; the query from a MoveIt request
(`--request`) or `--start` and `--goal`. Every input is read and checked before any planning.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMAT = "armfilter.plan/2"
"""The `format` field of the JSON `armfilter plan` writes."""


def _numbers(text: str, n: int | None, what: str) -> np.ndarray:
    from armfilter.errors import ArmfilterError

    try:
        values = np.array([float(v) for v in text.replace(",", " ").split()], dtype=np.float64)
    except ValueError:
        raise ArmfilterError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if (n is not None and len(values) != n) or not np.isfinite(values).all():
        raise ArmfilterError(f"{what}: expected {'' if n is None else f'{n} '}finite numbers, got {text!r}")
    return values


def _camera_pose(text: str) -> np.ndarray:
    """A 4x4 pose: 16 numbers (row-major), 7 (x y z qx qy qz qw) or a .npy / .json file."""
    from armfilter.errors import ArmfilterError
    from armfilter.scenes.scene import quaternion_to_matrix

    path = Path(text)
    if path.suffix.lower() in (".npy", ".json"):
        if not path.is_file():
            raise ArmfilterError(f"--camera-pose: {path}: no such file")
        try:
            pose = (np.load(path, allow_pickle=False) if path.suffix.lower() == ".npy"
                    else np.array(json.loads(path.read_text()), dtype=np.float64))
        except (ValueError, OSError, TypeError) as e:
            raise ArmfilterError(f"--camera-pose: {path}: not a 4x4 matrix of numbers ({type(e).__name__}: "
                                 f"{str(e)[:80]})") from None
        if pose.dtype.kind not in "iuf" or pose.shape != (4, 4):
            raise ArmfilterError(f"--camera-pose: {path}: expected a 4x4 matrix of numbers, got shape {pose.shape} "
                                 f"of {pose.dtype}")
        return np.asarray(pose, dtype=np.float64)
    values = _numbers(text, None, "--camera-pose")
    if len(values) == 16:
        return values.reshape(4, 4)
    if len(values) == 7:
        if not 0.9 <= float(np.linalg.norm(values[3:])) <= 1.1:
            raise ArmfilterError(f"--camera-pose: the quaternion {values[3:].tolist()} is not a unit one (its length "
                                 f"is {float(np.linalg.norm(values[3:])):.6g})")
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = quaternion_to_matrix(values[3:]), values[:3]
        return pose
    raise ArmfilterError(f"--camera-pose: expected 16 numbers (a 4x4 matrix), 7 (x y z qx qy qz qw) or a file, "
                         f"got {len(values)} numbers")


def register(subparsers) -> None:
    from armfilter.cli import add_robot_arguments, positive_float, seed_int
    from armfilter.scenes.cloud import POINT_RADIUS
    from armfilter.scenes.depth import UNKNOWN_CELL
    from armfilter.trajectory import DEFAULT_DT
    from armfilter.trajectory.timing import MAX_DT, MIN_DT, MIN_SCALE

    from .config import MODES, timeout_arg

    p = subparsers.add_parser("plan", help="plan one query (a MoveIt scene, a point cloud or a depth image) and "
                                           "write the certified path as JSON")
    add_robot_arguments(p)
    p.add_argument("--scene", help="obstacles: a MoveIt planning-scene YAML or an armfilter scene JSON")
    p.add_argument("--cloud", help="sensed points: .npy (N x 3), .ply or .pcd, metres, robot base frame")
    p.add_argument("--depth", help="a depth image: 16-bit .png or .npy (see --depth-scale)")
    p.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="with --depth: pinhole intrinsics in pixels")
    p.add_argument("--camera-pose", metavar="POSE", help="with --depth: the camera (OpenCV frame) in the base frame: "
                                                          "16 numbers, x,y,z,qx,qy,qz,qw, or a .npy/.json 4x4")
    p.add_argument("--depth-scale", type=positive_float, default=0.001,
                   help="with --depth: metres per depth unit (0.001: millimetres)")
    p.add_argument("--radius", type=positive_float, default=POINT_RADIUS, help="each sensed point's ball, metres")
    p.add_argument("--voxel", type=positive_float, help="downsample the points to one per cube of this side (m; at "
                                                        "least 1e-4): it warns where it opens gaps a link could pass")
    p.add_argument("--drop-nan", action="store_true",
                   help="with --cloud: drop NaN / inf points (an organized PCD's placeholders) instead of refusing")
    p.add_argument("--unknown", choices=["obstacle", "free"], default="obstacle",
                   help="with --depth: the space behind each measured pixel, which the camera could not see "
                        "(obstacle: certified around; free: taken as free, and the result says so)")
    p.add_argument("--unknown-cell", type=positive_float, default=UNKNOWN_CELL,
                   help="with --depth: metres, the side of the unknown space's cubes")
    p.add_argument("--outside-view", choices=["free", "unknown"], default="free",
                   help="with --depth: what the space outside the camera's view is")
    p.add_argument("--no-crop", action="store_true", help="keep points beyond the robot's reach")
    p.add_argument("--self-filter", type=positive_float, metavar="MARGIN",
                   help="remove the points within MARGIN metres of the robot at the start state")
    p.add_argument("--request", help="a MoveIt motion-plan request YAML (start and goal)")
    p.add_argument("--start", help="the start joint values, comma-separated (radians; --start=-0.1,... when the "
                                   "first is negative)")
    p.add_argument("--goal", help="the goal joint values, comma-separated (radians)")
    p.add_argument("--mode", default="exact", choices=sorted(MODES))
    p.add_argument("--planner", default="RRTConnect",
                   help="OMPL's geometric planner (RRTConnect runs compiled in the exact mode; others in OMPL)")
    p.add_argument("--network-choice", choices=["stored", "always", "measured"], default="stored",
                   help="network modes: whether the network phase starts at the hand-over: by this machine's "
                        "stored per-motion costs (repeatable), always (the paper's), or measured in the plan")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--timeout", type=timeout_arg, default=30.0)
    p.add_argument("--out", default="path.json", help="the certified path and its trajectory as JSON ('-': "
                                                       "standard output, and the messages go to standard error)")
    p.add_argument("--csv", help="also the trajectory as CSV: time, then each joint's position, velocity, acceleration")
    p.add_argument("--draw", metavar="FIGURE", help="also a figure (.png, .pdf, .svg, .jpg): the path in the scene and "
                                                     "the joints over time")
    p.add_argument("--raw", action="store_true", help="the search's path as it is, not shortened")
    p.add_argument("--dt", type=_bounded(MIN_DT, MAX_DT), default=DEFAULT_DT,
                   help=f"seconds between the trajectory's samples, in [{MIN_DT:g}, {MAX_DT:g}]")
    p.add_argument("--velocity-scale", type=_bounded(MIN_SCALE, 1.0),
                   help=f"in [{MIN_SCALE:g}, 1]: the share of each joint's velocity limit the trajectory may use "
                        f"(default: the request's max_velocity_scaling_factor, else 1)")
    p.add_argument("--acceleration-scale", type=_bounded(MIN_SCALE, 1.0),
                   help=f"in [{MIN_SCALE:g}, 1]: the share of each joint's acceleration and jerk limits (default: "
                        f"the request's max_acceleration_scaling_factor, else 1)")
    p.set_defaults(func=run, output_files=("out", "csv", "draw"), stdout_files=("out",))


def _bounded(lo: float, hi: float):
    """argparse type: a number in [lo, hi]."""
    import argparse

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number in [{lo:g}, {hi:g}], got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be a number in [{lo:g}, {hi:g}], got {value:g}")
        return value
    return parse


def read_inputs(args, robot):
    """(scene, start, goal, notes, request) from the arguments, every input checked before planning."""
    from armfilter.errors import ArmfilterError
    from armfilter.exact.cloud import remove_robot, remove_robot_from_view
    from armfilter.scenes import DepthView, PointCloud, Scene, depth_clouds, read_request, read_scene
    from armfilter.scenes.cloud import robot_reach

    if not (args.scene or args.cloud or args.depth):
        raise ArmfilterError("give the scene: --scene FILE, --cloud FILE or --depth FILE (or a scene and sensed "
                             "points)")
    if args.cloud and args.depth:
        raise ArmfilterError("give --cloud or --depth, not both")
    if args.depth and not (args.intrinsics and args.camera_pose):
        raise ArmfilterError("--depth needs --intrinsics FX,FY,CX,CY and --camera-pose")
    if args.drop_nan and not args.cloud:
        raise ArmfilterError("--drop-nan goes with --cloud")
    if args.request and (args.start or args.goal):
        raise ArmfilterError("give --request or --start and --goal, not both")
    if not args.request and not (args.start and args.goal):
        raise ArmfilterError("give the query: --request FILE, or --start and --goal")
    if args.scene:
        path = Path(args.scene)
        scene = Scene.load(path) if path.suffix.lower() == ".json" else read_scene(path)
    else:
        scene = Scene((), name="sensed")
    request = None
    if args.request:
        request = read_request(args.request, robot.joint_names)
        start, goal = request.start, request.goal
    else:
        start = _numbers(args.start, robot.dof, "--start")
        goal = _numbers(args.goal, robot.dof, "--goal")
    clouds = []
    if args.cloud:
        clouds = [PointCloud.load(args.cloud, radius=args.radius, drop_nonfinite=args.drop_nan)]
    elif args.depth:
        fx, fy, cx, cy = _numbers(args.intrinsics, 4, "--intrinsics")
        view = DepthView.from_image(args.depth, fx, fy, cx, cy, _camera_pose(args.camera_pose),
                                    depth_scale=args.depth_scale, name=Path(args.depth).stem)
        if args.self_filter:
            view = remove_robot_from_view(view, robot, start, margin=args.self_filter)
        clouds = list(depth_clouds(view, args.radius, args.unknown, args.unknown_cell, args.outside_view,
                                   reach=robot_reach(robot) + 0.1))
    notes = []
    for cloud in clouds:
        if cloud.kind == "points":
            if not args.no_crop:
                cloud = cloud.crop_to_reach(robot)
            if args.voxel:
                cloud = cloud.voxel_downsample(args.voxel)
            if args.self_filter and not args.depth:  # a depth view's self filter ran on its pixels
                cloud = remove_robot(cloud, robot, start, margin=args.self_filter)
        notes += [f"{cloud.name}: {note}" for note in cloud.notes]
        scene = scene.with_cloud(cloud)
    return scene, start, goal, tuple(notes), request


def run(args) -> int:
    import sys
    import time
    import warnings

    from armfilter.cli import STDOUT, robot_from_args
    from armfilter.errors import GeometryWarning
    from armfilter.exact.cloud import gap_warnings
    from armfilter.figures import figure_format
    from armfilter.trajectory import TrajectoryConfig, time_path
    from armfilter.util.io import write_atomic, write_json
    from armfilter.util.machine import this_machine

    from .config import SearchConfig
    from .setup import plan

    say = sys.stderr if args.out == STDOUT else sys.stdout  # messages stay out of a JSON on standard output
    if args.draw:
        figure_format(args.draw)  # a figure's format by its suffix, refused before any work
    robot = robot_from_args(args)
    search = SearchConfig(seed=args.seed, planner=args.planner, network_probe=20 if args.network_choice == "measured"
                          else 0, network_choice="always" if args.network_choice == "always" else "stored")
    started = time.perf_counter()
    scene, start, goal, notes, request = read_inputs(args, robot)
    velocity_scale = args.velocity_scale or (request.velocity_scale if request else 1.0)
    acceleration_scale = args.acceleration_scale or (request.acceleration_scale if request else 1.0)
    timing = TrajectoryConfig(velocity_scale=velocity_scale, acceleration_scale=acceleration_scale)
    read_s = time.perf_counter() - started
    for note in notes:
        print(f"cloud {note}", file=say)
    for line in gap_warnings(scene, robot):
        print(f"warning: {line}", file=say)
    print(f"{robot.name}: scene {scene.name!r}, {len(scene.obstacles)} obstacles, {scene.n_points:,} points "
          f"(read in {read_s:.3f} s); mode {args.mode}, planner {args.planner}, seed {args.seed}, timeout "
          f"{args.timeout:g} s", file=say)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GeometryWarning)  # printed above, once
        result = plan(robot, scene, start, goal, mode=args.mode, search=search, timeout=args.timeout,
                      shorten=not args.raw, timing=None)
    if not result.solved:
        print(f"not solved within {args.timeout:g} s; nothing written", file=say)
        return 1
    trajectory = time_path(result.path, robot, timing, dt=args.dt)
    shortened = result.raw_path is not result.path
    document = {
        "format": FORMAT, "robot": robot.name, "robot_fingerprint": robot.fingerprint,
        "joint_names": list(robot.joint_names), "path": np.asarray(result.path).tolist(),
        "certified": bool(result.dense_check.valid), "mode": args.mode, "planner": args.planner, "seed": args.seed,
        "certified_against": result.certified_against,
        "planning_seconds": result.planning_seconds, "path_length": result.path_length,
        "shortened": shortened, "raw_length": result.raw_length,
        "raw_path": np.asarray(result.raw_path).tolist(),
        "raw_path_certified": (not shortened) or result.raw_seconds is not None,
        "shorten_seconds": result.shorten_seconds,
        "network_choice": result.network_choice,
        "trajectory": {**trajectory.to_dict(), "velocity_scale": velocity_scale,
                       "acceleration_scale": acceleration_scale},
        "scene": {"name": scene.name, "obstacles": len(scene.obstacles), "points": scene.n_points,
                  "notes": list(notes)},
        "machine": this_machine().describe(),
    }
    if args.out == STDOUT:
        sys.stdout.write(json.dumps(document, indent=1) + "\n")
        written = ["standard output"]
    else:
        write_json(args.out, document)
        written = [args.out]
    if args.csv:
        write_atomic(args.csv, trajectory.csv().encode())
        written.append(args.csv)
    if args.draw:
        from armfilter.exact import densify
        from armfilter.figures import plan_figure

        plan_figure(scene, robot.fk(result.path, reference=False)[:, :, :3], robot.fk(densify(result.path))[:, -1, :3],
                    trajectory.times, trajectory.positions, trajectory.waypoint_times, robot.joint_names, args.draw,
                    title=f"{robot.name}, {scene.name}: {len(result.path)} waypoints, {result.path_length:.2f} rad, "
                          f"{trajectory.duration:.2f} s")
        written.append(args.draw)
    against = document["certified_against"]
    parts = [f"{sum(against['primitives'].values())} primitives"] + [
        f"cloud {c['name']!r} {c['points']:,} points r {c['radius'] * 1000:g} mm" for c in against["clouds"]] + [
        f"unknown space {c['points']:,} cubes" for c in against["unknown_space"]]
    print(f"solved in {result.planning_seconds:.3f} s: {len(result.path)} waypoints, length {result.path_length:.3f} "
          f"rad (raw {result.raw_length:.3f}), certified {'yes' if result.dense_check.valid else 'NO'} against "
          f"{', '.join(parts)}; trajectory {trajectory.duration:.2f} s ({trajectory.limits_source}); wrote "
          f"{', '.join(written)}", file=say)
    return 0 if result.dense_check.valid else 1
