"""The `armfilter` command line."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.util.numbers import MAX_SEED
from armfilter.exact.depth import DEFAULT_CLEARANCE


def positive_int(text: str) -> int:
    """argparse type: an integer > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def seed_int(text: str) -> int:
    """argparse type: a seed, an integer >= 0 (numpy's generators refuse negative ones)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {MAX_SEED}] (OMPL's seeds are 32-bit), got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {value}")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def add_robot_arguments(p: argparse.ArgumentParser, builtin: bool = True) -> None:
    """--robot NAME, or --urdf PATH with the options of armfilter.robots.from_urdf; builtin=False:
    --urdf only, for commands whose input (a dataset, a model) names its robot, when the URDF it
    was made from has moved."""
    if builtin:
        p.add_argument("--robot", default="panda", help="a built-in robot (armfilter robots lists them)")
        p.add_argument("--urdf", help="your own arm's URDF instead of --robot")
    else:
        p.add_argument("--urdf", help="the robot's URDF, where the one its input records has moved (the same "
                                      "content: its fingerprint is checked)")
    p.add_argument("--tip-link", help="with --urdf: the last arm link (default: the child of the deepest revolute joint)")
    p.add_argument("--joint-values", metavar="JOINT=VALUE,...", help="with --urdf: values of the non-arm joints")
    p.add_argument("--allowed-pairs", metavar="LINK:LINK,...", help="with --urdf: link pairs that touch by design")


def robot_spec_from_args(args):
    """The RobotSpec that add_robot_arguments' options name (None: the input's own robot)."""
    from armfilter.robots.spec import RobotSpec

    if args.urdf is None and (args.tip_link or args.joint_values or args.allowed_pairs):
        raise ArmfilterError("--tip-link, --joint-values and --allowed-pairs go with --urdf")
    if args.urdf is None and getattr(args, "robot", None) is None:
        return None
    return RobotSpec.parse(getattr(args, "robot", None), args.urdf, args.tip_link, args.joint_values,
                           args.allowed_pairs)


def robot_from_args(args):
    """The robot that add_robot_arguments' options name (None: the input's own robot)."""
    spec = robot_spec_from_args(args)
    return spec.build() if spec is not None else None


def cmd_robots(args) -> int:
    from armfilter.robots.builtin import MissingExtraError
    from armfilter.robots.model import Robot

    for name in Robot.builtin_names():
        try:
            robot = Robot.load(name)
        except MissingExtraError as e:
            print(f"{name}: not available ({e})")
            continue
        print(f"{name}: {robot.dof} joints, {len(robot.bodies)} bodies, base {', '.join(robot.base_links)}")
        print(f"  urdf: {robot.urdf_path}")
        for j, lo, hi in zip(robot.joint_names, robot.lower, robot.upper):
            print(f"  joint {j:24s} [{lo:+.4f}, {hi:+.4f}] rad")
        for b in robot.bodies:
            size = " x ".join(f"{v:.3f}" for v in b.extent)
            print(f"  body  {b.name:24s} links {', '.join(b.links)}; box {size} m")
    return 0


def load_scene(spec: str | None, seed: int):
    """A scene from a file (.json, or MoveIt .yaml) or, without one, the paper's generator."""
    from armfilter.scenes.scene import Scene

    if spec is None:
        return Scene.random(seed)
    path = Path(spec)
    if path.suffix in (".yaml", ".yml"):
        from armfilter.scenes.moveit import read_scene

        return read_scene(path)
    return Scene.load(path)


def cmd_check(args) -> int:
    from armfilter.exact.checker import ExactChecker
    from armfilter.util.timing import median_seconds

    robot = robot_from_args(args)
    scene = load_scene(args.scene, args.seed)
    q = robot.sample(args.states, np.random.default_rng([args.seed, 1]))
    fk_s = median_seconds(lambda: robot.fk(q))
    with ExactChecker(robot, scene) as checker:
        depths = checker.depths(q)  # also the warm-up: the first call loads the compiled kernels
        check_s = median_seconds(lambda: checker.depths(q), repeats=3, warmup=0)
    colliding = depths > 0
    report = {
        "robot": robot.name,
        "scene": scene.name,
        "obstacles": len(scene.obstacles),
        "states": int(len(q)),
        "seed": args.seed,
        "colliding_state_fraction": float(colliding.any(axis=1).mean()),
        "colliding_body_fraction": {b: float(f) for b, f in zip(robot.body_names, colliding.mean(axis=0))},
        "near_miss_body_fraction": float(((depths > -0.01) & (depths <= 0)).mean()),
        "exact_us_per_state": check_s / len(q) * 1e6,
        "fk_us_per_state": fk_s / len(q) * 1e6,
        "fk_timing": "median of 5 warm runs over the whole batch",
        "exact_timing": "median of 3 warm runs of depths over the whole batch",
        "machine": {"cpus": os.cpu_count(), "torch_threads": __import__("torch").get_num_threads()},
    }
    print(f"{robot.name} in scene {scene.name!r} ({len(scene.obstacles)} obstacles), {len(q)} uniform states:")
    print(f"  colliding states: {report['colliding_state_fraction']:.1%}")
    for b, f in report["colliding_body_fraction"].items():
        print(f"    {b:16s} {f:6.1%}")
    print(f"  exact check (depths): {report['exact_us_per_state']:.1f} us/state; "
          f"batched FK: {report['fk_us_per_state']:.2f} us/state (batch {len(q)}, warm calls, medians)")
    if args.json:
        from armfilter.util.io import write_json

        write_json(args.json, report)
        print(f"  wrote {args.json}")
    return 0


def cmd_show_voxels(args) -> int:
    from armfilter.figures import show_voxels
    from armfilter.network.features import FeatureBuilder
    from armfilter.network.voxels import VoxelGrid

    robot = robot_from_args(args)
    if args.body not in robot.body_names:
        raise ArmfilterError(f"unknown body {args.body!r}; {robot.name} has {', '.join(robot.body_names)}")
    b = robot.body_names.index(args.body)
    scene = load_scene(args.scene, args.seed)
    builder = FeatureBuilder(robot, VoxelGrid(robot, scene))
    layout = builder.layout
    size, start = layout.patch_sizes[b], layout.offsets[b]
    q = robot.sample(512, np.random.default_rng([args.seed, 3]))
    x = builder(q)
    patches = x[:, start + 10:start + 10 + size**3]
    # The sampled state whose patch is closest to half colliding shows an obstacle's boundary.
    k = int(np.argmin(np.abs((patches > 0).sum(axis=1) - size**3 / 2)))
    frames = robot.fk(q[k:k + 1], reference=False)[0, :, :3]
    skeleton = np.concatenate([np.zeros((1, 3)), frames])
    title = f"{robot.name}, scene {scene.name}, body {args.body}, state {np.round(q[k], 2).tolist()}"
    show_voxels(scene, skeleton, x[k, start + 7:start + 10], patches[k].reshape((size,) * 3),
                layout.resolution, title, args.out)
    print(f"state {k} of seed {args.seed}: {int((patches[k] > 0).sum())} colliding voxels of {size**3}; wrote {args.out}")
    return 0


def cmd_generate(args) -> int:
    from armfilter.data.generation import PRESETS, GenerationConfig, generate, print_summary
    from armfilter.scenes.families import parse_mix

    preset = PRESETS[args.preset]
    spec = robot_spec_from_args(args)  # generate builds the robot before any work
    config = GenerationConfig(spec if spec.urdf else spec.builtin,
                              args.envs or preset["envs"], args.states or preset["states"], args.seed,
                              scenes=parse_mix(args.scenes), clearance=args.voxel_clearance)
    try:
        manifest = generate(config, args.out, workers=args.workers, executor=args.executor)
    except KeyboardInterrupt:
        print("\ninterrupted: complete shards are kept; run the same command again to resume", file=sys.stderr)
        return 130
    print_summary(manifest["summary"])
    print(f"dataset in {args.out}: {manifest['summary']['bytes_on_disk'] / 1e6:.1f} MB")
    return 0


def cmd_export_raw(args) -> int:
    from armfilter.data.dataset import Dataset, export_raw

    dataset = Dataset(args.data)
    envs = dataset.envs if args.split == "all" else dataset.split(seed=args.split_seed)[args.split == "test"]
    records = export_raw(dataset, envs, args.out)
    print(f"wrote {records:,} records of {dataset.layout.dim} + {len(dataset.layout.bodies)} float32 to {args.out}")
    return 0


def train_net_config(args):
    """The NetConfig that train's options name (NetConfig's defaults for those not given);
    refused with --init, whose model brings its own."""
    from armfilter.network.model import NetConfig

    flags = {"--arch": args.arch, "--widths": args.widths, "--grid-size": args.grid_size,
             "--spline-order": args.spline_order}
    if args.init and any(v is not None for v in flags.values()):
        raise ArmfilterError(f"--init {args.init} brings its own architecture: leave out "
                             f"{', '.join(k for k, v in flags.items() if v is not None)}")
    shape = {"head": args.arch, "grid_size": args.grid_size, "spline_order": args.spline_order,
             **({"projection": args.widths[0], "widths": tuple(args.widths)} if args.widths else {})}
    return NetConfig(**{k: v for k, v in shape.items() if v is not None})


def cmd_train(args) -> int:
    from armfilter.training.train import TrainConfig, train

    net = train_net_config(args)
    config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed, device=args.device,
                         miss_weight=args.miss_weight)
    info = train(args.data, args.out, net, config, resume=args.resume, robot=robot_from_args(args), init=args.init)
    print(f"test MSE {info['test_mse']:.3e} after {len(info['log'])} epochs ({info['train_seconds']:.0f} s); "
          f"model in {Path(args.out) / 'model.pt'}")
    return 0


def cmd_evaluate(args) -> int:
    import torch

    from armfilter.network.prefilter import Prefilter
    from armfilter.training.evaluate import report

    prefilter = Prefilter.load(args.model, robot=robot_from_args(args), precision=args.precision)
    bodies = prefilter.robot.body_names
    results = {"model": str(args.model), "precision": prefilter.precision}
    if args.data:
        from armfilter.data.dataset import Dataset

        data = Dataset(args.data, robot=prefilter.robot)
        envs = data.envs if args.split == "all" else data.split(seed=args.split_seed)[args.split == "test"]
        preds, labels = [], []
        for k in envs:
            x, y, _ = data.load(k)
            preds.append(prefilter.fast(torch.from_numpy(x)).numpy())
            labels.append(y)
        results["dataset"] = {"folder": str(args.data), "split": args.split, "environments": len(envs),
                              **report(np.concatenate(preds), np.concatenate(labels), bodies, args.threshold)}
    if args.scenes:
        from armfilter.exact.checker import ExactChecker

        paths = sorted(Path(args.scenes).rglob("scene*.yaml"))
        if not paths:
            raise ArmfilterError(f"no scene*.yaml under {args.scenes}")
        preds, labels = [], []
        for i, path in enumerate(paths):
            scene = load_scene(str(path), 0)
            q = prefilter.robot.sample(args.states_per_scene, np.random.default_rng([args.seed, i]))
            with ExactChecker(prefilter.robot, scene) as checker:
                labels.append(checker.depths(q))
            prefilter.set_scene(scene)
            preds.append(prefilter.predict(q))
        results["scenes"] = {"folder": str(args.scenes), "scene_files": len(paths),
                             **report(np.concatenate(preds), np.concatenate(labels), bodies, args.threshold)}
    if not (args.data or args.scenes):
        raise ArmfilterError("give --data (a generated dataset) and/or --scenes (a folder of MoveIt scene YAML)")
    for key in ("dataset", "scenes"):
        if key in results:
            r = results[key]
            print(f"{key}: {r['states']:,} states, MSE {r['mse']:.3e}; per link: recall {r['link']['recall']:.2%}, "
                  f"precision {r['link']['precision']:.2%}, accuracy {r['link']['accuracy']:.2%}; per state: recall "
                  f"{r['state']['recall']:.2%}, precision {r['state']['precision']:.2%}, free flagged "
                  f"{r['state']['false_flag_rate']:.2%}")
            deep = [b for b in r["by_depth"] if b["kind"] == "depth" and b["from_m"] >= 0.01][0]
            print(f"  colliding links deeper than 1 cm ({deep['share']:.1%} of them): recall {deep['flagged']:.2%}")
    if args.json:
        from armfilter.figures import confusion_matrices, threshold_sweep
        from armfilter.util.io import write_json

        write_json(args.json, results)
        stem = str(Path(args.json).with_suffix(""))
        for key in ("dataset", "scenes"):
            if key in results:
                confusion_matrices(results[key], f"{stem}-{key}-confusion.png")
                threshold_sweep(results[key]["sweep"], f"{stem}-{key}-sweep.png",
                                results[key]["chosen_threshold"])
        print(f"wrote {args.json} and its figures")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    try:
        installed = version("armfilter")
    except PackageNotFoundError:  # run from a clone that was not installed
        installed = "(not installed)"
    parser = argparse.ArgumentParser(prog="armfilter", description=__doc__)
    parser.add_argument("--version", action="version", version=f"armfilter {installed}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("robots", help="list the built-in robots and their bodies")
    p.set_defaults(func=cmd_robots)
    p = sub.add_parser("check", help="check random states exactly in a scene and time it")
    add_robot_arguments(p)
    p.add_argument("--seed", type=seed_int, default=0, help="scene and state seed")
    p.add_argument("--states", type=positive_int, default=4096)
    p.add_argument("--scene", help="a scene file (.json, or MoveIt .yaml); default: Scene.random(seed)")
    p.add_argument("--json", help="write the report to this JSON file")
    p.set_defaults(func=cmd_check, output_files=("json",))
    p = sub.add_parser("show-voxels", help="draw one body's voxel patch in a scene (the paper's Fig. 2) to a PNG")
    add_robot_arguments(p)
    p.add_argument("--seed", type=seed_int, default=0, help="scene and state seed")
    p.add_argument("--scene", help="a scene file (.json, or MoveIt .yaml); default: Scene.random(seed)")
    p.add_argument("--body", default="tool")
    p.add_argument("--out", default="voxels.png")
    p.set_defaults(func=cmd_show_voxels, output_files=("out",))
    p = sub.add_parser("generate", help="generate a labelled dataset: one shard per random environment")
    add_robot_arguments(p)
    p.add_argument("--preset", choices=["small", "paper"], default="small",
                   help="small: 16 x 256; paper: 4096 environments x 2048 states")
    p.add_argument("--envs", type=positive_int, help="environments (overrides the preset)")
    p.add_argument("--states", type=positive_int, help="states per environment (overrides the preset)")
    p.add_argument("--out", required=True, help="dataset folder; re-running resumes")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1)
    p.add_argument("--executor", choices=["local", "ray"], default="local")
    p.add_argument("--scenes", default="paper", metavar="MIX",
                   help="scene families and shares, e.g. paper=0.4,shelf=0.2,table=0.2,bin=0.2 "
                        "(armfilter.scenes.families; default: the paper's random scenes only)")
    p.add_argument("--voxel-clearance", type=float, default=DEFAULT_CLEARANCE, metavar="METRES",
                   help="voxel values keep probe distances up to this far from obstacles, farther reads "
                        f"-METRES (default {DEFAULT_CLEARANCE}: the paper's); recorded in the feature layout")
    p.set_defaults(func=cmd_generate)
    p = sub.add_parser("export-raw", help="write a dataset in the paper's raw float32 record layout")
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--split", choices=["all", "train", "test"], default="all")
    p.add_argument("--split-seed", type=seed_int, default=0)
    p.set_defaults(func=cmd_export_raw, output_files=("out",))
    p = sub.add_parser("train", help="train the collision-depth network on a generated dataset")
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True, help="run folder: model.pt, checkpoint.pt, log.csv, loss.png")
    p.add_argument("--epochs", type=positive_int, default=20)
    p.add_argument("--batch-size", type=positive_int, default=1024)
    p.add_argument("--lr", type=positive_float, default=0.002)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--arch", choices=["kan", "mlp"],
                   help="the head after Linear-LayerNorm-GELU: mlp (default; what the shipped models use) or the "
                        "paper's kan")
    p.add_argument("--widths", type=positive_int, nargs="+",
                   help="the projection and head widths (default 256 128 64 8); the last is set to the dataset "
                        "robot's body count")
    p.add_argument("--grid-size", type=positive_int, help="KAN grid size (default 4)")
    p.add_argument("--spline-order", type=positive_int, help="KAN spline order (default 2)")
    p.add_argument("--miss-weight", type=float, default=1.0,
                   help="the squared error of a colliding link predicted too shallow counts this many times "
                        "(default: %(default)s, the paper's MSE)")
    p.add_argument("--init", metavar="MODEL",
                   help="start from this model's weights (a checkpoint or a shipped model's name) instead of "
                        "random ones: fine-tuning; its architecture is used")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--resume", action="store_true", help="continue RUN/checkpoint.pt")
    add_robot_arguments(p, builtin=False)
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("evaluate", help="accuracy of a model: MSE, confusion matrices, threshold sweep")
    p.add_argument("--model", default="panda", help="a checkpoint, or the name of a shipped model")
    p.add_argument("--data", help="a generated dataset")
    p.add_argument("--split", choices=["all", "train", "test"], default="test")
    p.add_argument("--split-seed", type=seed_int, default=0)
    p.add_argument("--scenes", help="a folder of MoveIt scene YAML: states sampled there, labelled exactly")
    p.add_argument("--states-per-scene", type=positive_int, default=256)
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--threshold", type=finite_float, default=0.0,
                   help="metres: a link predicted deeper than this counts as flagged")
    p.add_argument("--precision", choices=["float32", "bfloat16"], help="default: the model's own")
    p.add_argument("--json", help="write the report here, and PNGs beside it")
    add_robot_arguments(p, builtin=False)
    p.set_defaults(func=cmd_evaluate, output_files=("json",))
    add_plugin_commands(sub)
    for command in sub.choices.values():
        show_defaults(command)
    return parser


def show_defaults(parser: argparse.ArgumentParser) -> None:
    """Every option's --help line ends with its default (argparse shows none for options
    without help text, and ArgumentDefaultsHelpFormatter none for those either)."""
    for action in parser._actions:
        if action.default is None or action.default is False or action.default == argparse.SUPPRESS \
                or not action.option_strings:
            continue
        if action.help is None:
            action.help = "default: %(default)s"
        elif "%(default)" not in action.help and "default" not in action.help:
            action.help += " (default: %(default)s)"


def add_plugin_commands(sub) -> None:
    """Subcommands that other installed packages register under the entry-point group
    `armfilter.commands` (planners registers `demo`): the library never imports them itself."""
    from importlib.metadata import entry_points

    for ep in entry_points(group="armfilter.commands"):
        ep.load()(sub)


STDOUT = "-"
"""An output named "-" goes to standard output (where a command allows it: `stdout_files`)."""


def check_outputs(args, check_output) -> None:
    """Every output a command declares (`output_files`), before it runs: writable, not empty, no two
    the same file, "-" (standard output) only where the command allows it, at most once."""
    seen = {}
    for name in getattr(args, "output_files", ()):
        value = getattr(args, name, None)
        if value is None:
            continue
        flag = "--" + name.replace("_", "-")
        if value == "":
            raise ArmfilterError(f"{flag}: an empty file name")
        if value == STDOUT:
            if name not in getattr(args, "stdout_files", ()):
                raise ArmfilterError(f"{flag} -: this output cannot go to standard output; name a file")
            key = STDOUT
        else:
            check_output(value)
            key = str(Path(value).resolve())
        if key in seen:
            raise ArmfilterError(f"{flag} and --{seen[key].replace('_', '-')} name the same file {value!r}: one "
                                 f"would overwrite the other")
        seen[key] = name


def main(argv: list[str] | None = None) -> int:
    """Refused input (armfilter's own errors, a missing input file) is one line on stderr and
    exit status 2; anything else is a bug and shows its traceback."""
    from armfilter.util.io import check_output

    args = build_parser().parse_args(argv)
    try:
        check_outputs(args, check_output)
        return args.func(args)
    except (ArmfilterError, FileNotFoundError) as e:
        print(f"armfilter: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
