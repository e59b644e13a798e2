"""The exact check and the network per state against cloud density: where (if anywhere) a
prediction is cheaper than the exact check it stands in for.

    python -m experiments.cloud_density --problems box:1 bookshelf_tall:1 table_pick:1 --out docs/cloud-density

For each MotionBenchMaker problem its obstacles' surfaces are sampled (VAMP's protocol: SAMPLES
points uniformly on each obstacle, seed 0, points beyond 1.19 m of the base dropped), then
downsampled to one point per cube of each CELL (armfilter's voxel_downsample standing in for
VAMP's filter). Per cloud: its points, points to a ready checker (ms), the network's warm-up
(ms), and per uniform state the exact check (ExactChecker.is_valid, warm) and a prediction
(Prefilter.predict at batch 1024) in microseconds, with the share of colliding states the
network flags; and the exact mode's own search on the problem's query in that cloud (SEEDS
plans, raw paths): microseconds per state it checked, the state check the network would stand
in for there. Writes OUT.json and OUT.png (cost per state against points, per cell size).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import planners  # first: makes ompl safe to import
from armfilter import ExactChecker, Prefilter, Robot
from armfilter.figures import _pyplot, save_figure
from armfilter.scenes import PointCloud, Scene, read_request, read_scene
from armfilter.util.io import write_json
from armfilter.util.machine import this_machine

DEFAULT_MBM = Path(__file__).resolve().parents[1].parent / "shared" / "mbm" / "panda"
SEEDS = 2
"""Seeds of the exact plans whose search states are timed per cloud."""
VAMP_CROP = 1.19
"""Metres: VAMP's culling radius around the Panda's base."""


def surface_points(scene: Scene, samples: int, seed: int = 0) -> np.ndarray:
    """`samples` points uniformly on each obstacle's surface (trimesh's primitives at the obstacle's
    pose), one seeded generator for the scene (VAMP seeds numpy once per problem)."""
    import trimesh

    rng = np.random.default_rng(seed)
    out = []
    for ob in scene.obstacles:
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = ob.rotation(), ob.position
        if ob.kind == "box":
            mesh = trimesh.creation.box(ob.size, pose)
        elif ob.kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=ob.size[0], height=ob.size[1], transform=pose, sections=64)
        else:
            mesh = trimesh.creation.icosphere(subdivisions=4, radius=ob.size[0]).apply_transform(pose)
        out.append(trimesh.sample.sample_surface(mesh, samples, seed=rng)[0])
    points = np.concatenate(out)
    return points[np.linalg.norm(points, axis=1) <= VAMP_CROP]


def per_state_us(call, states: np.ndarray, repeats: int = 3) -> float:
    call(states[:16])  # warm
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        call(states)
        best = min(best, time.perf_counter() - started)
    return best / len(states) * 1e6


def search_us(robot, scene, request, checker) -> float | None:
    """Microseconds per state of the exact mode's compiled search (raw paths, SEEDS seeds: its
    seconds over the states it checked, the proofs' certified states among them), None when the
    query cannot be planned in this scene (an end inside the sampled surface's balls)."""
    seconds = states = 0
    for seed in range(SEEDS):
        checker.forget()
        try:
            r = planners.plan(robot, scene, request.start, request.goal, search=planners.SearchConfig(seed=seed),
                              checker=checker, timeout=30, shorten=False, timing=None)
        except planners.PlanningInputError:
            return None
        if not r.solved:
            return None
        seconds, states = seconds + r.search.seconds["search"], states + r.search.states
    return seconds / max(states, 1) * 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mbm", default=str(DEFAULT_MBM))
    parser.add_argument("--problems", nargs="+", default=["box:1", "bookshelf_tall:1", "table_pick:1"])
    parser.add_argument("--cells", nargs="+", type=float, default=[0.01, 0.02, 0.03, 0.04])
    parser.add_argument("--samples", nargs="+", type=int, default=[1000, 10000, 50000])
    parser.add_argument("--states", type=int, default=1024)
    parser.add_argument("--out", default="cloud-density")
    args = parser.parse_args(argv)
    machine = this_machine().describe(threads=1)
    print(machine, flush=True)
    robot = Robot.load("panda")
    planners.load_kernels(robot, network=True)
    prefilter = Prefilter.load("panda", robot=robot)
    states = robot.sample(args.states, rng=0)
    rows = []
    with ExactChecker(robot, Scene(())) as checker:
        for spec in args.problems:
            family, number = spec.split(":")
            primitives = read_scene(Path(args.mbm) / family / f"scene{int(number):04d}.yaml")
            request = read_request(Path(args.mbm) / family / f"request{int(number):04d}.yaml", robot.joint_names)
            checker.scene = primitives
            colliding = ~checker.is_valid(states)
            prefilter.set_scene(primitives)
            prefilter.warm_up()
            rows.append({"family": family, "problem": int(number), "samples": 0, "cell": 0.0, "points": 0,
                         "search_us": search_us(robot, primitives, request, checker),
                         "exact_us": per_state_us(checker.is_valid, states),
                         "network_us": per_state_us(prefilter.predict, states),
                         "flagged": float(prefilter.colliding(states)[colliding].mean())})
            for samples in args.samples:
                raw = surface_points(primitives, samples)
                for cell in args.cells:
                    cloud = PointCloud(raw, name=f"{family}{number}").voxel_downsample(cell)
                    scene = Scene((), clouds=(cloud,))
                    started = time.perf_counter()
                    checker.scene = scene
                    setup = time.perf_counter() - started
                    colliding = ~checker.is_valid(states)
                    prefilter.set_scene(scene)
                    warm = prefilter.warm_up()
                    row = {"family": family, "problem": int(number), "samples": samples, "cell": cell,
                           "points": len(cloud), "setup_ms": setup * 1000, "warm_up_ms": warm * 1000,
                           "exact_us": per_state_us(checker.is_valid, states),
                           "network_us": per_state_us(prefilter.predict, states),
                           "search_us": search_us(robot, scene, request, checker),
                           "colliding": float(colliding.mean()),
                           "flagged": float(prefilter.colliding(states)[colliding].mean()) if colliding.any() else None}
                    rows.append(row)
                    print(f"{family} {number}: {samples} a surface, cell {cell * 100:.0f} cm: {len(cloud):,} points, "
                          f"set-up {row['setup_ms']:.1f} ms, warm-up {row['warm_up_ms']:.1f} ms, exact "
                          f"{row['exact_us']:.1f} us, network {row['network_us']:.1f} us a state; the search's "
                          f"states {row['search_us']:.1f} us", flush=True)
    write_json(args.out + ".json", {"machine": machine, "states": args.states, "rows": rows})
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    clouds = [r for r in rows if r["points"]]
    for cell in args.cells:
        mine = sorted((r for r in clouds if r["cell"] == cell), key=lambda r: r["points"])
        ax.scatter([r["points"] for r in mine], [r["exact_us"] for r in mine], label=f"exact, cell {cell * 100:.0f} cm")
    ax.scatter([r["points"] for r in clouds], [r["network_us"] for r in clouds], marker="x", color="k",
               label="network (batch 1024)")
    searched = [r for r in clouds if r.get("search_us") is not None]
    ax.scatter([r["points"] for r in searched], [r["search_us"] for r in searched], marker="^", color="tab:red",
               label="exact, in the search (per state checked)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("points in the cloud")
    ax.set_ylabel("microseconds per state (uniform, or the search's)")
    ax.set_title(f"Panda, MBM {', '.join(args.problems)}\n{machine}", fontsize=8)
    ax.legend(fontsize=7)
    save_figure(fig, args.out + ".png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
