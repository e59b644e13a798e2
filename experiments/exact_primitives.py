"""Cost of each exact primitive of ExactChecker, per state and per motion, free and colliding,
on MotionBenchMaker scenes (or random paper scenes when the problems are absent).

    python -m experiments.exact_primitives --families bookshelf_tall table_pick --ids 1-3 --out primitives

For each scene: uniform states (split into free and colliding by the answer itself) and
motions from free states up to --reach rad per joint away. Prints the machine and a table of
microseconds per state (per motion for the motion checks) and the share of the uniform states
each level of the check decides (ExactChecker.deciding_level); writes OUT.json and OUT.md.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from armfilter import Robot
from armfilter.exact import ExactChecker
from armfilter.exact.certifier import LEVELS
from armfilter.exact.paths import segment_states
from armfilter.planning.rrt_connect import motion_free, state_free, state_scratch
from armfilter.scenes import Scene
from armfilter.util.io import write_atomic, write_json
from armfilter.util.machine import this_machine
from armfilter.util.progress import progress
from experiments.plan_benchmark import add_problem_arguments, id_list, mbm_problems
from planners import ompl_compat


def per_item_us(fn, items) -> float:
    """Mean wall-clock microseconds of fn(item) over items (one warm-up call first)."""
    if len(items) == 0:
        return float("nan")
    fn(items[0])
    t0 = time.perf_counter()
    for item in items:
        fn(item)
    return (time.perf_counter() - t0) / len(items) * 1e6


def split_by_answer(fn, items) -> tuple[float, float]:
    """Mean microseconds of fn(item) where it answered True and where it answered False: each
    item is timed on its own (once: a repeated motion would be answered from the cache)."""
    times = {True: [], False: []}
    for item in items:
        t0 = time.perf_counter()
        answer = bool(fn(item))
        times[answer].append(time.perf_counter() - t0)
    return tuple(statistics.fmean(times[k]) * 1e6 if times[k] else float("nan") for k in (True, False))


def ompl_segment(robot: Robot) -> float:
    """OMPL's longest valid segment for the robot's joint box (1% of its diagonal by default)."""
    space = ompl_compat.make_space(robot.lower, robot.upper)
    space.setup()
    return space.getLongestValidSegmentLength()


def measure_scene(robot: Robot, scene: Scene, states: int, motions: int, reach: float, rng) -> dict:
    with ExactChecker(robot, scene) as checker:
        q = robot.sample(states, rng)
        t0 = time.perf_counter()
        valid = checker.is_valid(q, check_limits=False)
        is_valid_us = (time.perf_counter() - t0) / len(q) * 1e6
        t0 = time.perf_counter()
        checker.depths(q, check_limits=False)
        depths_us = (time.perf_counter() - t0) / len(q) * 1e6
        free, colliding = q[valid], q[~valid]
        a = free[:motions]
        pairs = list(zip(a, np.clip(a + rng.uniform(-reach, reach, a.shape), robot.lower, robot.upper)))
        certify_free, certify_colliding = split_by_answer(lambda p: checker.certify_motion(*p).valid, pairs)
        discrete_free, discrete_colliding = split_by_answer(
            lambda p: checker.first_collision(segment_states(*p, 0.01), check_limits=False) < 0, pairs)
        certified = np.mean([checker.certify_motion(*p).valid for p in pairs])  # from the cache
        # The search's motion checks at OMPL's resolution: plain OMPL's states in one compiled call
        # from Python (search_check "batch"), and inside the compiled RRT-Connect (bounds only).
        segment = ompl_segment(robot)
        steps = [max(1, math.ceil(float(np.linalg.norm(b - a)) / segment)) for a, b in pairs]
        batch_free, batch_colliding = split_by_answer(
            lambda k: not checker.motion_collides(*pairs[k], steps[k], check_limits=False), range(len(pairs)))
        counters, scratch, bounds = np.zeros(4, dtype=np.int64), np.empty(robot.dof), checker.state_bounds
        hint, tmp = np.zeros(1, dtype=np.int64), state_scratch()
        compiled_free, compiled_colliding = split_by_answer(
            lambda p: motion_free(*p, segment, counters, bounds, hint, tmp, scratch), pairs)
        levels = checker.deciding_level(q, check_limits=False)
        return {
            "state_is_valid free": per_item_us(checker.state_is_valid, free.tolist()),
            "state_is_valid colliding": per_item_us(checker.state_is_valid, colliding.tolist()),
            "compiled search state (bounds only)": per_item_us(lambda x: state_free(x, bounds, hint, tmp), q),
            "is_valid (batch)": is_valid_us,
            "depths (batch)": depths_us,
            "certify_motion free (per motion)": certify_free,
            "certify_motion colliding (per motion)": certify_colliding,
            "discrete 0.01 rad free (per motion)": discrete_free,
            "discrete 0.01 rad colliding (per motion)": discrete_colliding,
            "OMPL resolution, batch call, free (per motion)": batch_free,
            "OMPL resolution, batch call, colliding (per motion)": batch_colliding,
            "OMPL resolution, compiled search, free (per motion)": compiled_free,
            "OMPL resolution, compiled search, colliding (per motion)": compiled_colliding,
            "colliding states": float(1 - valid.mean()),
            "certified motions": float(certified),
            **{f"states decided by {level}": float(np.mean(levels == level)) for level in LEVELS},
        }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_problem_arguments(parser, ids="1-2")
    parser.add_argument("--states", type=int, default=1000)
    parser.add_argument("--motions", type=int, default=200)
    parser.add_argument("--reach", type=float, default=0.5, help="radians per joint of the measured motions")
    parser.add_argument("--out", help="output path without extension")
    args = parser.parse_args(argv)
    if args.states <= 0 or args.motions <= 0 or args.reach <= 0:
        parser.error("--states, --motions and --reach must be positive")
    robot = Robot.load("panda")
    machine = this_machine().describe()
    print(machine)
    root = Path(args.problems)
    scenes = ([(f"{fam} {i}", scene) for fam, i, scene, *_ in mbm_problems(root, args.families, id_list(args.ids), robot)]
              if root.is_dir() else [(f"random {i}", Scene.random(i)) for i in id_list(args.ids)])
    rng = np.random.default_rng(0)
    rows = []
    for n, (name, scene) in enumerate(scenes):
        rows.append({"scene": name, **measure_scene(robot, scene, args.states, args.motions, args.reach, rng)})
        progress(f"scene {n + 1}/{len(scenes)}")
    print(file=sys.stderr)
    keys = [k for k in rows[0] if k != "scene"]
    summary = {k: statistics.median(r[k] for r in rows if r[k] == r[k]) for k in keys}
    lines = ["| primitive | us (median over scenes) |", "|---|---|"]
    shares = {"colliding states", "certified motions"} | {f"states decided by {level}" for level in LEVELS}
    lines += [f"| {k} | {v:.1%} |" if k in shares else f"| {k} | {v:.1f} |" for k, v in summary.items()]
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        write_json(args.out + ".json", {"args": vars(args), "machine": machine, "summary": summary, "rows": rows})
        write_atomic(args.out + ".md", table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
