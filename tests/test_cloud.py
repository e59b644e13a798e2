"""Point clouds: validation, files, depth images, filters, the checker's structure against brute
force and pybullet, and certified plans re-checked ball by ball."""
import os
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

import planners  # noqa: F401  (first: makes ompl safe to import)
from armfilter import ExactChecker, Obstacle, Robot, Scene
from armfilter.exact.broadphase import CLOUD
from armfilter.exact.cloud import cloud_shapes, max_cloud_penetration, remove_robot
from armfilter.exact.field import field_bound
from armfilter.exact.hulls import PATCH_MET
from armfilter.exact.paths import densify
from armfilter.scenes import CloudError, PointCloud, SceneFormatError
from armfilter.scenes import cloud as cloud_module
from armfilter.scenes.cloud import write_pcd

MBM = Path(os.environ.get("ARMFILTER_MBM", Path(__file__).resolve().parents[2] / "shared" / "mbm" / "panda"))
CLOUDS = MBM.parent / "panda-clouds"


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


def shelf_cloud(rng, n=600, radius=0.0025) -> PointCloud:
    """Points on the surfaces of a board and a post in front of the Panda (a sensed shelf)."""
    board = np.c_[rng.uniform(0.35, 0.75, n // 2), rng.uniform(-0.4, 0.4, n // 2), np.full(n // 2, 0.4)]
    post = np.c_[np.full(n - n // 2, 0.5), rng.uniform(-0.05, 0.05, n - n // 2), rng.uniform(0.0, 0.8, n - n // 2)]
    return PointCloud(np.concatenate([board, post]), radius, "shelf")


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("points, radius, needle", [
    ([[0.0, 0.0, np.nan]], 0.01, "not finite"),
    ([[0.0, np.inf, 0.0], [1, 1, 1]], 0.01, "not finite"),
    (np.zeros((0, 3)), 0.01, "no points"),
    ([[0.0, 0.0, 0.0]], 0.0, "radius must be positive"),
    ([[0.0, 0.0, 0.0]], -0.01, "radius must be positive"),
    ([[0.0, 0.0]], 0.01, "shape (N, 3)"),
    ("points", 0.01, "points"),
    ([[500.0, 0.0, 0.0]], 0.01, "farther than"),
])
def test_bad_clouds_are_refused_by_name(points, radius, needle):
    with pytest.raises(CloudError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        PointCloud(points, radius)


def test_too_many_points_is_refused(monkeypatch):
    monkeypatch.setattr(cloud_module, "MAX_CLOUD_POINTS", 10)
    with pytest.raises(CloudError, match="more than MAX_CLOUD_POINTS"):
        Scene((), clouds=(PointCloud(np.zeros((11, 3))),))
    monkeypatch.setattr(cloud_module, "MAX_READ_POINTS", 10)
    with pytest.raises(CloudError, match="more than MAX_READ_POINTS"):
        PointCloud(np.zeros((11, 3)))


def test_bad_files_are_refused(tmp_path):
    with pytest.raises(CloudError, match="no such file"):
        PointCloud.load(tmp_path / "missing.npy")
    (tmp_path / "x.txt").write_text("1 2 3")
    with pytest.raises(CloudError, match="must end in one of"):
        PointCloud.load(tmp_path / "x.txt")
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(CloudError, match="not a readable"):
        PointCloud.load(tmp_path / "bad.npy")
    np.save(tmp_path / "nan.npy", np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(CloudError, match="nan.npy.*not finite"):
        PointCloud.load(tmp_path / "nan.npy")
    (tmp_path / "short.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                         b"WIDTH 10\nHEIGHT 1\nPOINTS 10\nDATA binary\n" + b"\0" * 12)
    with pytest.raises(CloudError, match="truncated"):
        PointCloud.load(tmp_path / "short.pcd")


def test_scene_refuses_what_is_not_a_cloud_or_an_obstacle():
    with pytest.raises(SceneFormatError, match="obstacles must be a sequence of Obstacle"):
        Scene([1, 2, 3])
    with pytest.raises(SceneFormatError, match="clouds must be"):
        Scene((), clouds=([0, 0, 0],))


# ---------------------------------------------------------------------- files and scenes
def test_files_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    cloud = shelf_cloud(rng, 200)
    cloud.save(tmp_path / "c.npy")
    cloud.save(tmp_path / "c.ply")
    write_pcd(tmp_path / "c.pcd", cloud.points)
    lines = "\n".join(" ".join(f"{v:.6f}" for v in p) + " 7" for p in cloud.points)
    (tmp_path / "a.pcd").write_text(f"VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                                    f"WIDTH {len(cloud)}\nHEIGHT 1\nPOINTS {len(cloud)}\nDATA ascii\n{lines}\n")
    for name, tol in (("c.npy", 0), ("c.ply", 1e-6), ("c.pcd", 1e-6), ("a.pcd", 1e-6)):
        back = PointCloud.load(tmp_path / name)
        assert back.points.shape == cloud.points.shape, name
        assert np.allclose(back.points, cloud.points, atol=tol), name
    scene = Scene((Obstacle("box", (0.1, 0.1, 0.1), (0.5, 0.5, 0.5)),), clouds=(cloud,), name="mixed")
    again = Scene.from_dict(scene.to_dict())
    assert np.array_equal(again.clouds[0].points, cloud.points) and again.clouds[0].radius == cloud.radius
    assert again.obstacles == scene.obstacles


def test_filters_say_what_they_removed(panda):
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(-0.5, 0.5, (500, 3)), [[3.0, 0.0, 0.0]]])
    cloud = PointCloud(pts, name="raw")
    down = cloud.voxel_downsample(0.2)
    cells = np.unique(np.floor(pts / 0.2).astype(int), axis=0)
    assert len(down) == len(cells) and "voxel_downsample" in down.notes[-1]
    assert set(map(tuple, down.points)) <= set(map(tuple, pts))  # points kept, not moved
    near = cloud.crop_to_reach(panda)
    assert len(near) == len(pts) - 1 and "removed 1 of" in near.notes[-1]


def test_self_filter_removes_the_points_on_the_robot(panda):
    q = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    poses = panda.fk(q[None], reference=False)[0]
    on_arm = poses[2:7, :3]  # link frame origins of the arm lie inside its hulls
    far = np.array([[0.9, 0.9, 0.9], [-0.9, 0.5, 0.2]])
    cloud = PointCloud(np.concatenate([on_arm, far]))
    kept = remove_robot(cloud, panda, q, margin=0.01)
    assert np.array_equal(kept.points, far), kept.notes
    assert "removed 5 of 7" in kept.notes[-1]


# ---------------------------------------------------------------------- the structure
def test_field_is_never_above_the_distance_to_the_balls():
    rng = np.random.default_rng(2)
    cloud = shelf_cloud(rng, 400, radius=0.004)
    shapes = cloud_shapes([cloud])
    queries = np.concatenate([rng.uniform(-0.2, 1.2, (3000, 3)), cloud.points[:200] + rng.normal(0, 0.03, (200, 3))])
    pts = np.asarray(cloud.points)
    for x in queries:
        brute = np.linalg.norm(pts - x, axis=1).min() - cloud.radius
        bound = field_bound(x[0], x[1], x[2], shapes.field, shapes.meta)
        assert bound <= brute + 1e-12, (x, bound, brute)
    far = np.array([5.0, 5.0, 5.0])
    assert field_bound(*far, shapes.field, shapes.meta) > 4.0  # outside the grid: the box's distance


def test_patches_hold_every_point_once():
    rng = np.random.default_rng(3)
    clouds = [shelf_cloud(rng, 500), PointCloud(rng.uniform(-1, 1, (300, 3)), 0.01, "noise")]
    shapes = cloud_shapes(clouds)
    every = np.concatenate([c.points for c in clouds])
    assert np.allclose(np.sort(shapes.world_points, axis=0), np.sort(every, axis=0))
    assert sorted(shapes.point_radius) == sorted([0.0025] * 500 + [0.01] * 300)
    covered = sorted(k for k in shapes.order if k >= 0)
    assert covered == list(range(len(shapes.centres)))  # each patch once in the hierarchy


def pybullet_ball_distance(checker, body: int, points, radius) -> float:
    """Brute force: pybullet's distance from the body's links to each ball, the smallest."""
    world = checker.world
    cid = world.client
    shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=cid)
    probe = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, basePosition=[0, 0, -50],
                               physicsClientId=cid)
    best = np.inf
    try:
        for p in points:
            pb.resetBasePositionAndOrientation(probe, p.tolist(), [0, 0, 0, 1], physicsClientId=cid)
            for name in checker.robot.bodies[body].links:
                for c in pb.getClosestPoints(probe, world.robot_id, 1.0, linkIndexB=world.link_index[name],
                                             physicsClientId=cid):
                    best = min(best, c[8])
    finally:
        pb.removeBody(probe, physicsClientId=cid)
    return best


def test_cloud_bounds_are_never_above_pybullet(panda):
    rng = np.random.default_rng(4)
    cloud = shelf_cloud(rng, 300)
    with ExactChecker(panda, Scene((), clouds=(cloud,))) as checker:
        pairs = np.flatnonzero(checker.broadphase.kinds == CLOUD)
        states = panda.sample(12, rng=5)
        for q in states:
            gaps = checker.broadphase.gaps_batch(q[None])[0]
            tight = checker.hulls.bounds(q, pairs, np.full(len(pairs), np.inf), np.full(len(pairs), -np.inf))
            checker.world.set_state(q.tolist())
            for p, hull in zip(pairs, tight):
                body = int(checker.broadphase.first[p])
                truth = pybullet_ball_distance(checker, body, cloud.points, cloud.radius)
                assert gaps[p] <= truth + 1e-9, (q, body, gaps[p], truth)
                assert hull <= truth + 1e-9, (q, body, hull, truth)
                if truth < 1.0 and hull > -PATCH_MET:  # pybullet's cap; a patch's hull met reads -PATCH_MET
                    # a patch's hull lies within its diameter of its points: the bound is near
                    assert hull >= truth - 2 * checker.cloud.reach.max() - 0.002, (q, body, hull, truth)


def test_is_valid_agrees_with_the_cloud_as_sphere_obstacles(panda):
    """The reference: the same balls given to the checker as sphere obstacles (each its own pair,
    measured by pybullet), the path the cloud's structure replaces."""
    rng = np.random.default_rng(6)
    cloud = shelf_cloud(rng, 250, radius=0.01)
    spheres = Scene(tuple(Obstacle("sphere", (cloud.radius,), tuple(p)) for p in cloud.points))
    q = panda.sample(400, rng=7)
    with ExactChecker(panda, Scene((), clouds=(cloud,))) as a, ExactChecker(panda, spheres) as b:
        got, want = a.is_valid(q), b.is_valid(q)
    assert 0.05 < 1 - want.mean() < 0.95  # both answers occur
    assert np.array_equal(got, want)


def test_depths_against_a_cloud(panda):
    rng = np.random.default_rng(8)
    cloud = shelf_cloud(rng, 250, radius=0.01)
    q = panda.sample(200, rng=9)
    with ExactChecker(panda, Scene((), clouds=(cloud,))) as checker:
        depths, valid = checker.depths(q), checker.is_valid(q)
    assert np.array_equal(depths.max(axis=1) <= 0, valid)


# ---------------------------------------------------------------------- certified plans
def certified_against_balls(robot, path, cloud) -> float:
    return max_cloud_penetration(robot, densify(path, 0.001), cloud.points, cloud.radius)


def test_plan_on_a_synthetic_cloud_is_certified_ball_by_ball(panda):
    rng = np.random.default_rng(10)
    cloud = shelf_cloud(rng, 1500)
    scene = Scene((), clouds=(cloud,), name="shelf-cloud")
    from planners.demo import demo_problem

    with ExactChecker(panda, scene) as checker:
        start, goal = demo_problem(panda, scene, checker, seed=0)  # free, their tools far apart
    result = planners.plan(panda, scene, start, goal, mode="exact", search=planners.SearchConfig(seed=0), timeout=30)
    assert result.solved and result.dense_check.valid
    assert certified_against_balls(panda, result.path, cloud) <= 0.0


@pytest.mark.skipif(not CLOUDS.is_dir(), reason="shared MotionBenchMaker clouds not present")
@pytest.mark.parametrize("family, number", [("bookshelf_tall", 1), ("box", 2)])
def test_plan_on_motionbenchmaker_clouds_is_certified(panda, family, number):
    from armfilter.scenes import read_request

    cloud = PointCloud.load(CLOUDS / family / f"cloud{number:04d}.npy")
    request = read_request(MBM / family / f"request{number:04d}.yaml", panda.joint_names)
    scene = Scene((), clouds=(cloud,), name=f"{family}{number}")
    result = planners.plan(panda, scene, request.start, request.goal, search=planners.SearchConfig(seed=1), timeout=30)
    assert result.solved and result.dense_check.valid
    assert certified_against_balls(panda, result.path, cloud) <= 0.0


def render_depth(scene, width=160, height=120, fov=70.0, eye=(1.8, 0.0, 1.2), target=(0.5, 0.0, 0.3),
                 up=(0.0, 0.0, 1.0)):
    """A pybullet camera's depth image of a primitive scene (metres along the optical axis), its
    intrinsics and its OpenCV camera pose in the base frame."""
    cid = pb.connect(pb.DIRECT)  # its own client: the checkers' pooled ones keep their robot in place
    try:
        for ob in scene.obstacles:
            if ob.kind == "box":
                shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[v / 2 for v in ob.size], physicsClientId=cid)
                visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[v / 2 for v in ob.size], physicsClientId=cid)
            else:
                radius, length = ob.size[0], (ob.size[1] if ob.kind == "cylinder" else 0.0)
                kind = pb.GEOM_CYLINDER if ob.kind == "cylinder" else pb.GEOM_SPHERE
                shape = pb.createCollisionShape(kind, radius=radius, height=length, physicsClientId=cid)
                visual = pb.createVisualShape(kind, radius=radius, length=length, physicsClientId=cid)
            pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
                               basePosition=ob.position, baseOrientation=ob.orientation, physicsClientId=cid)
        eye, target, up = np.array(eye, float), np.array(target, float), np.array(up, float)
        near, far = 0.1, 5.0
        view = pb.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
        proj = pb.computeProjectionMatrixFOV(fov, width / height, near, far)
        _, _, _, buffer, _ = pb.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER,
                                               physicsClientId=cid)
    finally:
        pb.disconnect(cid)
    buffer = np.reshape(buffer, (height, width))
    depth = far * near / (far - (far - near) * buffer)
    depth[depth > 0.99 * far] = 0.0  # background: no return
    f = height / (2 * np.tan(np.radians(fov) / 2))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], axis=1)
    pose[:3, 3] = eye
    return depth, (f, f, (width - 1) / 2, (height - 1) / 2), pose


def test_depth_image_points_lie_on_the_scene_and_plan_certified(panda, tmp_path):
    from PIL import Image

    from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

    depth, (fx, fy, cx, cy), pose = render_depth(DEMO_SCENE)
    cloud = PointCloud.from_depth_image(depth, fx, fy, cx, cy, pose, radius=0.005)
    assert len(cloud) > 1000 and "without a return" in cloud.notes[0] and "not in this cloud" in cloud.notes[-1]
    # every point lies on an obstacle's surface (within a pixel's footprint)
    from armfilter.network.voxels import _deepest_probes, primitive_arrays

    sd = np.empty(len(cloud))
    _deepest_probes(np.asarray(cloud.points), 0.0, -1.0, *primitive_arrays(DEMO_SCENE), sd)
    assert np.percentile(np.abs(sd), 99) < 0.02, np.percentile(np.abs(sd), [50, 99])
    # a 16-bit PNG in millimetres reads back to the same points (within a millimetre)
    Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    again = PointCloud.from_depth_image(tmp_path / "depth.png", fx, fy, cx, cy, pose, depth_scale=0.001, radius=0.005)
    assert len(again) == len(cloud) and np.abs(again.points - cloud.points).max() < 0.005
    scene = Scene((), clouds=(remove_robot(cloud, panda, DEMO_START, 0.01),), name="depth")
    result = planners.plan(panda, scene, DEMO_START, DEMO_GOAL, search=planners.SearchConfig(seed=0), timeout=30)
    assert result.solved and result.dense_check.valid
    assert certified_against_balls(panda, result.path, scene.clouds[0]) <= 0.0


def test_armfilter_plan_from_a_depth_image(tmp_path):
    import json
    import subprocess
    import sys

    from PIL import Image

    from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

    depth, (fx, fy, cx, cy), pose = render_depth(DEMO_SCENE)
    Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    np.save(tmp_path / "pose.npy", pose)
    out = tmp_path / "path.json"
    command = [sys.executable, "-m", "armfilter.cli", "plan", "--depth", str(tmp_path / "depth.png"),
               "--intrinsics", f"{fx},{fy},{cx},{cy}", "--camera-pose", str(tmp_path / "pose.npy"),
               "--radius", "0.005", "--self-filter", "0.01", "--start=" + ",".join(map(str, DEMO_START)),
               "--goal=" + ",".join(map(str, DEMO_GOAL)), "--out", str(out)]
    # the camera sees the shelf's back: its compartments, where start and goal lie, are unknown space
    refused = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert refused.returncode == 2 and "unknown space" in refused.stderr and not out.exists(), refused.stderr
    done = subprocess.run(command + ["--unknown", "free"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    written = json.loads(out.read_text())
    assert written["certified"] and written["scene"]["points"] > 1000
    assert any("taken as free" in n for n in written["certified_against"]["clouds"][0]["notes"])  # it says so
    path = np.array(written["path"])
    assert np.allclose(path[0], DEMO_START) and np.allclose(path[-1], DEMO_GOAL)
    robot = Robot.load("panda")
    cloud = PointCloud.from_depth_image(tmp_path / "depth.png", fx, fy, cx, cy, pose, depth_scale=0.001, radius=0.005)
    assert certified_against_balls(robot, path, cloud) <= 0.0


@pytest.mark.parametrize("extra, needle", [
    ([], "give the scene"),
    (["--cloud", "x.npy", "--depth", "d.png"], "not both"),
    (["--depth", "d.png"], "needs --intrinsics"),
    (["--cloud", "missing.npy", "--start", "0,0,0,0,0,0,0", "--goal", "0,0,0,0,0,0,0"], "no such file"),
    (["--cloud", "c.npy", "--start", "0,0,0", "--goal", "0,0,0,0,0,0,0"], "--start: expected 7"),
    (["--cloud", "c.npy"], "give the query"),
])
def test_armfilter_plan_refuses_bad_input_in_one_line(tmp_path, extra, needle, capsys, monkeypatch):
    from armfilter.cli import main

    np.save(tmp_path / "c.npy", np.array([[1.0, 1.0, 1.0]]))
    monkeypatch.chdir(tmp_path)
    status = main(["plan", *extra, "--out", str(tmp_path / "p.json")])
    err = capsys.readouterr().err
    assert status == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "p.json").exists()
