"""Plain OMPL code with armfilter's pieces: the exact validity checker, the certified motion
validator and the pre-filter sampler in an og.SimpleSetup, on a MotionBenchMaker problem.

    python -m planners.example_plain_ompl [SCENE.yaml REQUEST.yaml]

Without arguments it plans bookshelf_small problem 1 from ../shared/mbm/panda (or
$ARMFILTER_MBM), or the built-in demo shelf problem when those files are absent. The found
path is checked with the exact continuous gate (armfilter.exact.paths.check_path) before it is
reported. Exit status 0 when a certified path was found, 1 when not.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

import planners  # noqa: F401  (first: makes ompl safe to import, see planners/ompl_compat.py)
from armfilter import Robot
from armfilter.exact import ExactChecker, check_path
from armfilter.network import Prefilter
from armfilter.scenes import read_request, read_scene
from planners import CertifiedMotionValidator, ExactValidityChecker, PrefilterSampler

MBM = Path(os.environ.get("ARMFILTER_MBM", Path(__file__).resolve().parents[2] / "shared" / "mbm" / "panda"))


def problem(robot: Robot, argv: list[str]):
    """(scene, start, goal) from the given MoveIt files, an MBM problem, or the demo problem."""
    if argv:
        scene_file, request_file = argv
    elif (MBM / "bookshelf_small" / "scene0001.yaml").is_file():
        scene_file, request_file = MBM / "bookshelf_small" / "scene0001.yaml", MBM / "bookshelf_small" / "request0001.yaml"
    else:
        from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

        return DEMO_SCENE, DEMO_START, DEMO_GOAL
    request = read_request(request_file, robot.joint_names)  # a MotionRequest: start, goal (arm joints)
    return read_scene(scene_file), request.start, request.goal


def main(argv: list[str]) -> int:
    ou.setLogLevel(ou.LOG_WARN)  # OMPL's Info/Debug lines off (ou.LOG_INFO brings them back)
    robot = Robot.load("panda")
    scene, start_values, goal_values = problem(robot, argv)
    checker = ExactChecker(robot, scene)
    prefilter = Prefilter.load("panda", robot=robot)
    prefilter.set_scene(scene)

    space = ob.RealVectorStateSpace(robot.dof)
    bounds = ob.RealVectorBounds(robot.dof)
    for i, (lo, hi) in enumerate(zip(robot.lower, robot.upper)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    samplers = []  # OMPL keeps only a raw reference to Python samplers: keep them alive here

    def allocate(s):
        samplers.append(PrefilterSampler(s, prefilter, goal_values, robot.lower, robot.upper))
        return samplers[-1]

    space.setStateSamplerAllocator(ob.StateSamplerAllocator(allocate))
    setup = og.SimpleSetup(space)
    si = setup.getSpaceInformation()
    setup.setStateValidityChecker(ExactValidityChecker(si, checker))  # the exact pybullet check
    si.setMotionValidator(CertifiedMotionValidator(si, checker))  # no state between checks collides
    start, goal = ob.State(space), ob.State(space)
    for i in range(robot.dof):
        start[i], goal[i] = float(start_values[i]), float(goal_values[i])
    setup.setStartAndGoalStates(start, goal)
    rrt = og.RRTConnect(si)
    rrt.setRange(1.0)  # radians; OMPL's default for the Panda (2.68) plans several times slower here
    setup.setPlanner(rrt)
    solved = setup.solve(10.0) and setup.haveExactSolutionPath()
    if not solved:
        print("no path found in 10 s")
        return 1
    path = setup.getSolutionPath()
    waypoints = [[path.getState(k)[i] for i in range(robot.dof)] for k in range(path.getStateCount())]
    gate = check_path(checker, waypoints)  # certified motions are cached: this re-check is cheap
    print(f"{scene.name}: {len(waypoints)} waypoints, continuous check {'passed' if gate.valid else 'FAILED'}; "
          f"{samplers[0].stats.served if samplers else 0} samples from PrefilterSampler, "
          f"{samplers[0].stats.pruned if samplers else 0} candidates pruned by the network")
    return 0 if gate.valid else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
