import json
import math
import subprocess
import sys

import numpy as np
import pybullet as pb
import pytest

from armfilter.scenes.geometry import boxes_overlap
from armfilter.scenes.scene import (
    BASE_KEEP_OUT,
    PAPER_WORKSPACE,
    Obstacle,
    Scene,
    SceneFormatError,
    obstacle_overlaps_box,
)


def test_random_scene_is_deterministic_across_processes():
    code = "import json; from armfilter.scenes.scene import Scene; print(json.dumps(Scene.random(7).to_dict()))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(other.stdout) == Scene.random(7).to_dict()
    assert Scene.random(7) == Scene.random(7)
    assert Scene.random(7) != Scene.random(8)


@pytest.mark.parametrize("seed", range(20))
def test_random_scene_counts_and_ranges(seed):
    scene = Scene.random(seed)
    boxes = [o for o in scene.obstacles if o.name.startswith("box")]
    spheres = [o for o in scene.obstacles if o.kind == "sphere"]
    walls = [o for o in scene.obstacles if o.name.startswith("wall")]
    assert (len(boxes), len(spheres), len(walls), len(scene.obstacles)) == (8, 6, 3, 17)
    lo, hi = np.array(PAPER_WORKSPACE[0]), np.array(PAPER_WORKSPACE[1])
    for o in scene.obstacles:
        assert np.all(np.array(o.position) >= lo) and np.all(np.array(o.position) <= hi)
        assert not obstacle_overlaps_box(o, *BASE_KEEP_OUT)
    for b in boxes:
        assert b.kind == "box" and all(0.01 <= s <= 0.5 for s in b.size)
    for s in spheres:
        assert 0.01 <= s.size[0] <= 0.3
    for w in walls:
        assert w.kind == "box" and w.size[1:] == (1.6, 1.6) and 0.01 <= w.size[0] <= 0.12
        assert w.position[2] == pytest.approx(0.8)  # standing on the floor z = 0
        assert w.orientation[0] == 0 and w.orientation[1] == 0  # vertical: yaw only


def test_json_round_trip_is_exact(tmp_path):
    scene = Scene.random(3)
    scene = Scene(scene.obstacles, scene.workspace, frozenset({frozenset(("panda_link1", "box0"))}), scene.name)
    path = tmp_path / "scene.json"
    scene.save(path)
    assert Scene.load(path) == scene
    assert not list(tmp_path.glob(".*tmp*"))


def test_malformed_scene_files_name_the_problem(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SceneFormatError, match="bad.json.*not valid JSON"):
        Scene.load(bad)
    bad.write_text(json.dumps({"workspace": [[0, 0, 0], [1, 1, 1]]}))
    with pytest.raises(SceneFormatError, match="bad.json.*missing field 'obstacles'"):
        Scene.load(bad)
    bad.write_text(json.dumps({"obstacles": [{"kind": "cone", "size": [1], "position": [0, 0, 0]}]}))
    with pytest.raises(SceneFormatError, match="cone"):
        Scene.load(bad)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(kind="box", size=(1, 1), position=(0, 0, 0)), "size must be 3"),
        (dict(kind="sphere", size=(-1,), position=(0, 0, 0)), "positive"),
        (dict(kind="sphere", size=(1,), position=(0, math.nan, 0)), "position must be 3 finite"),
        (dict(kind="box", size=(1, 1, 1), position=(0, 0, 0), orientation=(0, 0, 0, 2)), "unit quaternion"),
    ],
)
def test_bad_obstacles_are_rejected(kwargs, message):
    with pytest.raises(SceneFormatError, match=message):
        Obstacle(**kwargs)


def test_box_overlap_test_against_pybullet_distances():
    """boxes_overlap(pad) is True whenever two boxes are closer than pad, and False when they
    are farther than 2 pad (the grown box overreaches the true pad-neighbourhood at corners)."""
    rng = np.random.default_rng(0)
    cid = pb.connect(pb.DIRECT)
    pad = 0.05
    try:
        for _ in range(400):
            ha, hb = rng.uniform(0.02, 0.4, 3), rng.uniform(0.02, 0.4, 3)
            qa, qb = (rng.normal(size=4), rng.normal(size=4))
            qa, qb = qa / np.linalg.norm(qa), qb / np.linalg.norm(qb)
            ca, cb = np.zeros(3), rng.uniform(-0.9, 0.9, 3)
            a = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=ha.tolist(), physicsClientId=cid),
                                   basePosition=ca.tolist(), baseOrientation=qa.tolist(), physicsClientId=cid)
            b = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=hb.tolist(), physicsClientId=cid),
                                   basePosition=cb.tolist(), baseOrientation=qb.tolist(), physicsClientId=cid)
            pts = pb.getClosestPoints(a, b, 10.0, physicsClientId=cid)
            distance = min(p[8] for p in pts)
            ra = np.array(pb.getMatrixFromQuaternion(qa.tolist())).reshape(3, 3)
            rb = np.array(pb.getMatrixFromQuaternion(qb.tolist())).reshape(3, 3)
            verdict = bool(boxes_overlap(ca, ra, ha, cb, rb, hb, pad))
            if distance < pad - 1e-4:
                assert verdict, distance
            if distance > 2 * pad + 1e-4:
                assert not verdict, distance
            pb.removeBody(a, physicsClientId=cid)
            pb.removeBody(b, physicsClientId=cid)
    finally:
        pb.disconnect(cid)
