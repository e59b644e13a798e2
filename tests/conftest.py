import os
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from armfilter import Robot
from armfilter.robots.builtin import MissingExtraError

REPO = Path(__file__).resolve().parents[1]


def mbm_dir() -> Path | None:
    """The MotionBenchMaker Panda problems: $ARMFILTER_MBM or ../shared/mbm/panda."""
    path = Path(os.environ.get("ARMFILTER_MBM", REPO.parent / "shared" / "mbm" / "panda"))
    return path if path.is_dir() else None


def load_robot(name: str) -> Robot:
    try:
        return Robot.load(name)
    except MissingExtraError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="session")
def panda() -> Robot:
    return Robot.load("panda")


@pytest.fixture(scope="session")
def xarm7() -> Robot:
    return load_robot("xarm7")


@pytest.fixture(scope="session", params=["panda", "xarm7", "kuka_iiwa"])
def any_robot(request) -> Robot:
    return load_robot(request.param)


def closest_point_depths(world, robot: Robot, q: np.ndarray) -> np.ndarray:
    """Reference depths: every checked link pair measured with pybullet's getClosestPoints."""
    cid, rid = world.client, world.robot_id
    with_geometry = [n for n, i in world.link_index.items() if pb.getCollisionShapeData(rid, i, physicsClientId=cid)]
    allowed = robot.allowed_pairs | world.scene.allowed_pairs
    out = np.full((len(q), len(robot.bodies)), -0.01)
    for k, state in enumerate(q):
        world.set_state(state)
        for b, body in enumerate(robot.bodies):
            for link in body.links:
                others = [(oid, -1) for oid in world.obstacle_ids]
                others += [(rid, world.link_index[m]) for m in with_geometry
                           if m not in body.links and frozenset((link, m)) not in allowed]
                for other, other_link in others:
                    for c in pb.getClosestPoints(rid, other, 0.01, linkIndexA=world.link_index[link],
                                                 linkIndexB=other_link, physicsClientId=cid):
                        out[k, b] = max(out[k, b], -c[8])
    return out
