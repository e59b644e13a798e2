"""The paper's Table 2, measured side by side in one run: for a batch of uniform states in a
random paper scene, the exact pybullet check against building the network input from the voxel
grid, cold (a new scene: every voxel probed for the first time) and warm (cached grid), the
shipped network's inference, and input (warm) plus inference.

    python -m experiments.checker_speed --robot panda --batch 1024 8192 --repeats 5 --out speed

Writes OUT.json and OUT.md. Each figure is the median over `repeats` scenes.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
import torch

from armfilter import Robot
from armfilter.exact import ExactChecker
from armfilter.network import FeatureBuilder
from armfilter.scenes import Scene
from armfilter.util.io import write_atomic, write_json
from armfilter.util.progress import progress
from armfilter.util.timing import median_seconds

PAPER_MS = {"exact": 1892.0, "voxels_cold": 319.0, "network": 192.0, "voxels_cold+network": 511.0}


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure(robot: Robot, batch: int, repeats: int, seed: int, model: str) -> dict:
    from armfilter.network import Prefilter, VoxelGrid

    network = Prefilter.load(model, robot=robot, threads=torch.get_num_threads()).fast

    grid = VoxelGrid(robot, Scene.random(seed))
    builder = FeatureBuilder(robot, grid)
    builder(robot.sample(8, 0))  # loads pybullet and compiles the gather once, outside the timings
    out = np.zeros((batch, builder.layout.dim), dtype=np.float32)  # reused, as a planner would
    rows = {"exact": [], "voxels_cold": [], "voxels_warm": [], "network": [], "probes_cold": []}
    for r in range(repeats):
        scene = Scene.random(seed + 1 + r)
        q = robot.sample(batch, np.random.default_rng([seed, r]))
        with ExactChecker(robot, scene) as checker:
            rows["exact"].append(timed(lambda: checker.depths(q)))
        grid.scene = scene
        probes = grid.probes
        rows["voxels_cold"].append(timed(lambda: builder(q, out=out)))
        rows["probes_cold"].append(grid.probes - probes)
        rows["voxels_warm"].append(median_seconds(lambda: builder(q, out=out), repeats=3))
        x = torch.from_numpy(out)
        rows["network"].append(median_seconds(lambda: network(x), repeats=3))
        progress(f"batch {batch}: scene {r + 1}/{repeats}")
    print(file=sys.stderr)
    exact_ms = statistics.median(rows["exact"]) * 1e3
    result = {"batch": batch, "repeats": repeats}
    rows["voxels_cold+network"] = [a + b for a, b in zip(rows["voxels_cold"], rows["network"])]
    rows["voxels_warm+network"] = [a + b for a, b in zip(rows["voxels_warm"], rows["network"])]
    for key in NAMES:
        ms = statistics.median(rows[key]) * 1e3
        result[key] = {"total_ms": ms, "us_per_state": ms / batch * 1e3, "percent_of_exact": 100 * ms / exact_ms,
                       "all_ms": [t * 1e3 for t in rows[key]]}
    result["probes_cold"] = {"median": statistics.median(rows["probes_cold"]), "all": rows["probes_cold"]}
    return result


NAMES = {"exact": "Collision detection with Bullet (exact per body)",
         "voxels_cold": "Voxel grids generation, new scene (cold)",
         "voxels_warm": "Input from a cached grid (warm)",
         "network": "Neural network inference",
         "voxels_cold+network": "Voxel grids generation (cold) + NN inference",
         "voxels_warm+network": "Input (warm) + NN inference"}


def markdown(robot: str, results: list[dict]) -> str:
    lines = [f"Robot {robot}, torch threads {torch.get_num_threads()}, median over scenes, the shipped network.", "",
             "| row | batch | total ms | ms per state | % of exact | paper at 8192 |", "|---|---|---|---|---|---|"]
    for res in results:
        for key, label in NAMES.items():
            row = res[key]
            paper = f"{PAPER_MS[key]:.0f} ms" if key in PAPER_MS else ""
            lines.append(f"| {label} | {res['batch']} | {row['total_ms']:.1f} | {row['us_per_state'] / 1e3:.4f} "
                         f"| {row['percent_of_exact']:.1f}% | {paper} |")
        lines.append(f"| unique probes (cold) | {res['batch']} | {res['probes_cold']['median']:.0f} | | | 69,349 |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--batch", type=int, nargs="+", default=[8192])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--model", default="panda", help="the network timed (a checkpoint or a shipped model)")
    parser.add_argument("--out", help="output path without extension (writes .json and .md)")
    args = parser.parse_args(argv)
    robot = Robot.load(args.robot)
    results = [measure(robot, b, args.repeats, args.seed, args.model) for b in args.batch]
    table = markdown(robot.name, results)
    print(table)
    if args.out:
        write_json(args.out + ".json", {"robot": robot.name, "torch_threads": torch.get_num_threads(), "results": results})
        write_atomic(args.out + ".md", table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
