"""Planning on point clouds: the shared MotionBenchMaker clouds (VAMP's own filtered points),
against the same problems' primitives in the same run, every path re-checked ball by ball.

    python -m experiments.cloud_benchmark --ids 1-50 --seeds 2 --out cloud-bench

Per problem: the cloud file is read; its set-up is timed apart (points to a ready checker: the
reach crop, the patches, the distance field and the checker's pairs; and, for network modes, the
voxel grid's warm-up); then each seed plans with each mode on the cloud, and with `exact` on the
primitives (the MoveIt scene the cloud was sampled from). A path on a cloud is valid when the gate
certified it and no ball of the cloud reaches into the robot at any state 0.001 rad apart along it
(pybullet's closest points to a probe ball: armfilter.exact.cloud.max_cloud_penetration). Writes
OUT.json and OUT.md; each problem's runs go to OUT.runs.jsonl as they finish, --resume goes on.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import planners
from armfilter import Robot
from armfilter.exact import ExactChecker
from armfilter.exact.cloud import max_cloud_penetration
from armfilter.exact.paths import densify
from armfilter.network import Prefilter
from armfilter.scenes import PointCloud, Scene, read_request, read_scene
from armfilter.util.io import write_atomic, write_json
from armfilter.util.machine import this_machine
from armfilter.util.progress import progress
from experiments.plan_benchmark import id_list
from experiments.run_statistics import time_statistics
from planners.config import SearchConfig

DEFAULT_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "mbm"
REPORT_STEP = 0.001
"""Radians between the states every returned path is re-checked at (not timed)."""


def problems(root: Path, families, ids, robot):
    for family in sorted(p.name for p in (root / "panda-clouds").iterdir() if p.is_dir()):
        if families and family not in families:
            continue
        for i in ids:
            cloud_path = root / "panda-clouds" / family / f"cloud{i:04d}.npy"
            if not cloud_path.is_file():
                continue
            request = read_request(root / "panda" / family / f"request{i:04d}.yaml", robot.joint_names)
            yield family, i, cloud_path, read_scene(root / "panda" / family / f"scene{i:04d}.yaml"), request


def run_problem(args, robot, checker, prefilter, family, i, cloud_path, primitives, request) -> list[dict]:
    started = time.perf_counter()
    cloud = PointCloud.load(cloud_path).crop_to_reach(robot)
    scene = Scene((), clouds=(cloud,), name=f"{family}{i}-cloud")
    read_s = time.perf_counter() - started
    started = time.perf_counter()
    checker.scene = scene
    setup_s = time.perf_counter() - started
    warm_s = None
    if any(planners.MODES[m].network for m in args.modes):
        prefilter.set_scene(scene)
        warm_s = prefilter.warm_up()
    runs = []
    for seed in range(args.seeds):
        for mode in args.modes + ["exact@primitives"]:
            on_cloud = mode != "exact@primitives"
            checker.scene = scene if on_cloud else primitives
            checker.forget()
            r = planners.plan(robot, scene if on_cloud else primitives, request.start, request.goal,
                              mode=mode if on_cloud else "exact", search=SearchConfig(seed=seed),
                              timeout=args.timeout, prefilter=prefilter, checker=checker)
            depth = None
            if r.solved and on_cloud:
                depth = max_cloud_penetration(robot, densify(r.path, args.recheck_step), cloud.points, cloud.radius)
            valid = bool(r.dense_check.valid and (depth is None or depth <= 0)) if r.solved else None
            runs.append({"family": family, "problem": i, "seed": seed, "mode": mode, "points": len(cloud),
                         "solved": r.solved, "seconds": r.planning_seconds, "valid": valid,
                         "max_depth_mm": None if depth is None else depth * 1000, "read_s": read_s,
                         "setup_s": setup_s, "warm_up_s": warm_s, "states": r.search.states,
                         "network_states": r.network_states, "network_choice": r.network_choice,
                         "network_costs": r.network_costs})
            if valid is False:
                print(f"\nINVALID PATH: {family} {i} seed {seed} {mode}", file=sys.stderr)
    checker.scene = scene
    return runs


def summarize(runs: list[dict], modes: list[str]) -> dict:
    out = {}
    for mode in modes:
        mine = [r for r in runs if r["mode"] == mode]
        solved = [r for r in mine if r["solved"]]
        out[mode] = {"runs": len(mine), "solved": len(solved),
                     "invalid": sum(r["valid"] is False for r in mine),
                     **(time_statistics([r["seconds"] for r in mine]) if mine else {})}
        families = sorted({r["family"] for r in mine})
        out[mode]["per_family_median_s"] = {
            f: time_statistics([r["seconds"] for r in mine if r["family"] == f])["median_s"] for f in families}
    first = [r for r in runs if r["mode"] == modes[0] and r["seed"] == 0]
    if first:
        out["setup"] = {"points": time_statistics([r["points"] for r in first]),
                        "read_s": time_statistics([r["read_s"] for r in first]),
                        "setup_s": time_statistics([r["setup_s"] for r in first])}
        if first[0]["warm_up_s"] is not None:
            out["setup"]["warm_up_s"] = time_statistics([r["warm_up_s"] for r in first])
    return out


def markdown(summary: dict, modes: list[str], machine: str) -> str:
    lines = [f"Machine: {machine}", "", "| mode | solved | invalid | median s | mean s | p95 s |",
             "|---|---|---|---|---|---|"]
    for mode in modes:
        s = summary[mode]
        lines.append(f"| {mode} | {s['solved']}/{s['runs']} | {s['invalid']} | {s['median_s']:.4f} | {s['mean_s']:.4f} "
                     f"| {s['p95_s']:.4f} |")
    if "exact" in summary and "exact@primitives" in summary:
        a, b = summary["exact"], summary["exact@primitives"]
        lines += ["", f"`exact` on clouds / on primitives: median {a['median_s'] / b['median_s']:.2f}x, "
                      f"mean {a['mean_s'] / b['mean_s']:.2f}x, p95 {a['p95_s'] / b['p95_s']:.2f}x"]
    if "setup" in summary:
        st = summary["setup"]
        lines += ["", f"Points per cloud: median {st['points']['median_s']:.0f}; points to a ready checker: median "
                      f"{st['setup_s']['median_s'] * 1000:.1f} ms, p95 {st['setup_s']['p95_s'] * 1000:.1f} ms"]
        if "warm_up_s" in st:
            lines.append(f"Network warm-up: median {st['warm_up_s']['median_s'] * 1000:.1f} ms")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", default=str(DEFAULT_ROOT), help="holds panda/ (MoveIt files) and panda-clouds/")
    parser.add_argument("--families", nargs="*")
    parser.add_argument("--ids", default="1-50")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--modes", nargs="+", default=["exact"], choices=sorted(planners.MODES))
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("--out", default="cloud-bench")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--recheck-step", type=float, default=REPORT_STEP,
                        help="radians between the re-checked states (the default's pybullet probes take ~1-5 min a "
                             "path on a 2-core EPYC; coarser for a quick run, and say so)")
    args = parser.parse_args(argv)
    root = Path(args.root)
    if not (root / "panda-clouds").is_dir() or not (root / "panda").is_dir():
        parser.error(f"--root {root} must hold panda/ and panda-clouds/")
    if args.seeds < 1 or not args.timeout > 0:
        parser.error("--seeds must be >= 1 and --timeout positive")
    machine = this_machine().describe()
    print(machine, flush=True)
    robot = Robot.load("panda")
    planners.load_kernels(robot, network=any(planners.MODES[m].network for m in args.modes))
    prefilter = Prefilter.load("panda", robot=robot) if any(planners.MODES[m].network for m in args.modes) else None
    journal = Path(args.out + ".runs.jsonl")
    runs = []
    if args.resume and journal.is_file():
        runs = [json.loads(line) for line in journal.read_text().splitlines() if line.strip()]
    done = {(r["family"], r["problem"]) for r in runs}
    todo = [p for p in problems(root, args.families, id_list(args.ids), robot) if (p[0], p[1]) not in done]
    refused = []
    with ExactChecker(robot, Scene(())) as checker, open(journal, "a" if args.resume else "w") as log:
        for problem in todo[:1]:  # one untimed round first, as plan_benchmark: first calls load what they use
            try:
                run_problem(argparse.Namespace(**{**vars(args), "seeds": 1}), robot, checker, prefilter, *problem)
            except planners.PlanningInputError:
                pass
        for n, (family, i, cloud_path, primitives, request) in enumerate(todo, 1):
            try:
                mine = run_problem(args, robot, checker, prefilter, family, i, cloud_path, primitives, request)
            except planners.PlanningInputError as e:  # as plan_benchmark: goals past Franka's joint limits
                print(f"\nrefused {family} {i}: {e}", file=sys.stderr)
                refused.append({"family": family, "problem": i, "reason": str(e)})
                continue
            runs += mine
            log.write("".join(json.dumps(r) + "\n" for r in mine))
            log.flush()
            progress(f"{n}/{len(todo)} {family} {i}: " + ", ".join(f"{r['mode']} {r['seconds'] * 1000:.1f} ms"
                                                            for r in mine if r["seed"] == 0))
    modes = args.modes + ["exact@primitives"]
    summary = summarize(runs, modes)
    split = {f"{lo}-{hi}": summarize([r for r in runs if lo <= r["problem"] <= hi], modes)
             for lo, hi in ((1, 25), (26, 50)) if any(lo <= r["problem"] <= hi for r in runs)}
    arguments = {**vars(args), "root": Path(args.root).name, "out": Path(args.out).name}  # no machine's paths
    write_json(args.out + ".json", {"machine": machine, "arguments": arguments, "summary": summary,
                                    "split": split, "refused": refused})
    text = markdown(summary, modes, machine)
    text += (f"\n{len(refused)} problems refused as input: "
             + (", ".join(f"{r['family']} {r['problem']}" for r in refused) or "none") + "\n")
    for name, part in split.items():
        text += f"\nProblems {name}:\n\n" + markdown(part, modes, machine)
    write_atomic(args.out + ".md", text.encode())
    print(text)
    return 1 if any(summary[m]["invalid"] for m in modes) else 0


if __name__ == "__main__":
    sys.exit(main())
