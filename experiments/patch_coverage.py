"""How much of each body its voxel patch shows the network: over uniform states, the share of
the body's collision-hull vertices outside the patch's voxel cells and outside what the cells'
probes reach (a probe at a voxel centre reads an obstacle up to probe radius + clearance away),
beside the per-link recall of a model's evaluation (`--eval`, an `armfilter evaluate` JSON).
Writes OUT.json and OUT.md.

    python -m experiments.patch_coverage --robot panda --states 2000 --eval runs/panda-mlp-3m/eval-test.json --out coverage
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from armfilter import Robot
from armfilter.network import FeatureBuilder, VoxelGrid
from armfilter.scenes import Scene
from armfilter.util.io import write_atomic, write_json


def distance_beyond_patches(builder: FeatureBuilder, q: np.ndarray) -> list[np.ndarray]:
    """Per body, (N, V) distances (metres, Chebyshev) by which its hull vertices lie outside its
    patch's voxel cells in each state; <= 0 inside."""
    robot, grid = builder.robot, builder.grid
    _, corners = builder.prepare(q)
    pos, rot = (t.numpy() for t in robot.frames(torch.as_tensor(q, dtype=torch.float64)))
    out = []
    for b, (body, size) in enumerate(zip(robot.bodies, builder.layout.patch_sizes)):
        points = np.concatenate([h for h in body.hulls if len(h)])
        world = pos[:, b, None] + np.einsum("nij,vj->nvi", rot[:, b], points)
        first = grid.centres(corners[:, b] - grid.max_index)  # the centre of the patch's first voxel
        lo, hi = first - grid.resolution / 2, first + (size - 0.5) * grid.resolution
        out.append(np.maximum(lo[:, None] - world, world - hi[:, None]).max(axis=-1))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval", help="an armfilter evaluate JSON for the same robot: its per-link recall is shown")
    parser.add_argument("--out", help="output path without extension: OUT.json and OUT.md")
    args = parser.parse_args(argv)
    robot = Robot.load(args.robot)
    builder = FeatureBuilder(robot, VoxelGrid(robot, Scene(())))
    grid = builder.grid
    reach = grid.probe_radius + grid.clearance - grid.resolution / 2  # beyond the cells, still probed
    recall = {}
    if args.eval:
        recall = {b: m["recall"] for b, m in json.loads(Path(args.eval).read_text())["dataset"]["link_per_body"].items()}
    q = robot.sample(args.states, args.seed)
    rows = []
    lines = [f"{robot.name}, {args.states} uniform states; probes reach {reach * 100:.1f} cm beyond the cells", "",
             "| body | patch | hull vertices outside the cells | outside the probes' reach | states with any outside "
             "the reach | farthest out | recall |", "|---|---|---|---|---|---|---|"]
    for body, size, beyond in zip(robot.bodies, builder.layout.patch_sizes, distance_beyond_patches(builder, q)):
        row = {"body": body.name, "patch": size, "outside_cells": float((beyond > 0).mean()),
               "outside_reach": float((beyond > reach).mean()),
               "states_outside_reach": float((beyond > reach).any(axis=1).mean()),
               "farthest_out_m": float(beyond.max()), "recall": recall.get(body.name)}
        rows.append(row)
        shown = f"{row['recall']:.2%}" if row["recall"] is not None else ""
        lines.append(f"| {body.name} | {size} | {row['outside_cells']:.1%} | {row['outside_reach']:.1%} | "
                     f"{row['states_outside_reach']:.1%} | {row['farthest_out_m'] * 100:.1f} cm | {shown} |")
    table = "\n".join(lines) + "\n"
    print(table, end="")
    if args.out:
        write_json(args.out + ".json", {"args": vars(args), "probe_reach_beyond_cells_m": reach, "bodies": rows})
        write_atomic(args.out + ".md", table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
