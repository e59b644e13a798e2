"""A certificate as true as the cell: inputs that would lose geometry are refused or said, the space a
depth camera could not see is an obstacle, and every result names what it was certified against.
Each case re-checks what is written against the true geometry (pybullet's depths of the primitives
the sensed scene was made of) or checks that the input is refused before any work."""
import json
import sys

import numpy as np
import pytest

import planners  # noqa: F401  (first: makes ompl safe to import)
from armfilter import ArmfilterError, ExactChecker, Obstacle, PointCloud, Robot, Scene
from armfilter.exact.cloud import gap_warnings, remove_robot, thinnest_body
from armfilter.exact.paths import densify
from armfilter.scenes import CloudError, DepthView, depth_clouds
from armfilter.scenes.cloud import robot_reach, write_pcd
from armfilter.trajectory import TrajectoryConfig, TrajectoryError, time_path
from planners import PlanningInputError, SearchConfig, plan
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from test_cloud import render_depth  # the tests' pybullet depth camera

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[1] / "docs" / "examples"


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


def deepest_in(robot, truth: Scene, path) -> float:
    """Metres: the deepest any state 0.01 rad apart along `path` penetrates the true scene (pybullet's
    depths of its primitives; > 0 is a collision)."""
    with ExactChecker(robot, truth) as checker:
        return float(checker.depths(densify(np.asarray(path), 0.01)).max())


def cli(*args) -> tuple[int, str]:
    import io
    from contextlib import redirect_stderr, redirect_stdout

    from armfilter.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            status = main(list(args))
        except SystemExit as e:  # argparse's refusals
            status = e.code
    return status, out.getvalue() + err.getvalue()


# ---------------------------------------------------------------------- certified, yet through the obstacle
def test_a_mesh_file_is_refused_as_a_cloud_naming_its_faces(tmp_path):
    import trimesh

    trimesh.creation.box((0.3, 0.3, 0.3)).export(tmp_path / "box.ply")
    with pytest.raises(CloudError, match="12 faces.*a mesh, not a point cloud"):
        PointCloud.load(tmp_path / "box.ply")
    status, text = cli("plan", "--cloud", str(tmp_path / "box.ply"), "--start=" + ",".join(map(str, DEMO_START)),
                       "--goal=" + ",".join(map(str, DEMO_GOAL)), "--out", str(tmp_path / "p.json"))
    assert status == 2 and "12 faces" in text and not (tmp_path / "p.json").exists()
    trimesh.PointCloud(np.random.default_rng(0).uniform(0.5, 0.6, (50, 3))).export(tmp_path / "points.ply")
    assert len(PointCloud.load(tmp_path / "points.ply")) == 50  # a PLY of vertices alone still reads


@pytest.mark.parametrize("size", [1e-300, 1e-5, 0.0, -0.01, float("nan"), float("inf"), 1e9])
def test_a_voxel_size_that_would_collapse_the_cloud_is_refused(size):
    cloud = PointCloud(np.random.default_rng(0).uniform(0.4, 0.6, (2000, 3)))
    with pytest.raises(CloudError, match="voxel_downsample: size must be a length"):
        cloud.voxel_downsample(size)


def test_a_voxel_that_opens_gaps_a_link_could_pass_warns(panda):
    rng = np.random.default_rng(0)
    wall = np.c_[np.full(20000, -0.7), rng.uniform(-0.3, 0.3, 20000), rng.uniform(0.2, 0.8, 20000)]
    cloud = PointCloud(wall)
    body, width = thinnest_body(panda)
    assert body == "tool" and 0.015 < width < 0.03  # a finger
    fine, coarse = cloud.voxel_downsample(0.005), cloud.voxel_downsample(0.05)
    # the gap is what the kept balls no longer cover, by brute force: the farthest removed point
    far = np.sqrt(((wall[:, None] - coarse.points[None]) ** 2).sum(-1)).min(axis=1).max()
    assert coarse.gap == pytest.approx(2 * (far - cloud.radius), rel=1e-6)
    assert gap_warnings(Scene((), clouds=(fine,)), panda) == []
    [line] = gap_warnings(Scene((), clouds=(coarse,)), panda)
    assert "tool" in line and "thinnest" in line
    with pytest.warns(__import__("armfilter").GeometryWarning, match="gaps up to"):
        result = plan(panda, Scene((), clouds=(coarse,)), DEMO_START, DEMO_START, timeout=5)
    assert result.certified_against["warnings"] == [line]


def depth_case():
    """A board the camera sees, a board hidden behind it, a camera at the side; start and goal whose
    straight motion is free of the seen board and goes through the hidden one."""
    front = Obstacle("box", (0.4, 0.02, 0.45), (0.55, -0.3, 0.5), name="front")
    hidden = Obstacle("box", (0.3, 0.02, 0.35), (0.55, 0.1, 0.5), name="hidden")
    truth = Scene((front, hidden), name="truth")
    depth, intrinsics, pose = render_depth(truth, eye=(0.55, -1.6, 0.9), target=(0.55, 0.0, 0.5))
    start = np.array([-2.232, 1.6965, 1.4719, -1.7916, 0.9684, 1.4376, 2.3564])
    goal = np.array([2.2042, 1.5197, -2.5503, -0.1966, -0.2974, 2.9677, -0.0522])
    return truth, DepthView.from_image(depth, *intrinsics, pose), start, goal


def test_a_depth_image_plans_around_what_the_camera_could_not_see(panda):
    truth, view, start, goal = depth_case()
    points_only = depth_clouds(view, unknown="free")
    assert len(points_only) == 1 and "taken as free" in points_only[0].notes[-1]
    seen = Scene((), clouds=points_only, name="points only")
    assert deepest_in(panda, truth, np.stack([start, goal])) > 0.02  # the straight motion meets the hidden board
    blind = plan(panda, seen, start, goal, search=SearchConfig(seed=0), timeout=30)
    assert blind.solved and blind.dense_check.valid and deepest_in(panda, truth, blind.path) > 0.01  # can fail
    clouds = depth_clouds(view, reach=robot_reach(panda) + 0.1)
    assert clouds[0].kind == "points" and len(clouds) > 2 and {c.kind for c in clouds[1:]} == {"unknown"}
    scene = Scene((), clouds=clouds, name="with unknown space")
    result = plan(panda, scene, start, goal, search=SearchConfig(seed=0), timeout=30)
    assert result.solved and result.dense_check.valid
    assert deepest_in(panda, truth, result.path) <= 0.0  # around the hidden board, by the true geometry
    against = result.certified_against
    assert [c["points"] for c in against["unknown_space"]] == [len(c) for c in clouds[1:]]
    assert against["clouds"][0]["points"] == len(clouds[0])
    # the camera's background had no return: taken as outside the view, and the result warns of it
    assert any("without a return" in w for w in against["warnings"])
    strict = depth_clouds(view, reach=robot_reach(panda) + 0.1, outside_view="unknown")
    assert not any("without a return" in w for w in Scene((), clouds=strict).describe()["warnings"])


def inside_any(points, clouds) -> np.ndarray:
    """(N,) bool: which points lie in a ball of any of the clouds."""
    from scipy.spatial import cKDTree

    inside = np.zeros(len(points), dtype=bool)
    for c in clouds:
        inside |= cKDTree(c.points).query(points)[0] <= c.radius
    return inside


def test_armfilter_plan_on_a_depth_image_goes_around_the_hidden_board_by_default(panda, tmp_path):
    from PIL import Image

    truth, view, start, goal = depth_case()
    Image.fromarray(np.round(view.depth * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    np.save(tmp_path / "pose.npy", view.pose)
    query = ["plan", "--depth", str(tmp_path / "depth.png"), "--intrinsics", f"{view.fx},{view.fy},{view.cx},{view.cy}",
             "--camera-pose", str(tmp_path / "pose.npy"), "--start=" + ",".join(map(str, start)),
             "--goal=" + ",".join(map(str, goal))]
    status, text = cli(*query, "--out", str(tmp_path / "p.json"))
    assert status == 0 and "unknown space" in text, text
    written = json.loads((tmp_path / "p.json").read_text())
    assert written["certified"] and written["certified_against"]["unknown_space"]
    assert deepest_in(panda, truth, written["path"]) <= 0.0  # the true board, hidden from the camera
    status, _ = cli(*query, "--unknown", "free", "--out", str(tmp_path / "blind.json"))
    blind = json.loads((tmp_path / "blind.json").read_text())
    assert status == 0 and not blind["certified_against"]["unknown_space"]
    assert any("taken as free" in n for n in blind["certified_against"]["clouds"][0]["notes"])


def test_unknown_space_holds_every_hidden_cube_and_no_seen_free_one(panda):
    truth, view, _, _ = depth_case()
    space = depth_clouds(view, reach=1.2)[1:]
    rng = np.random.default_rng(0)
    # the hidden board is unknown: every point of it lies in a ball of unknown space
    hidden = truth.obstacles[1]
    samples = np.asarray(hidden.position) + (rng.uniform(-0.5, 0.5, (2000, 3)) * np.asarray(hidden.size))
    assert inside_any(samples, space).all()
    # space between the camera and the front board, more than a cube's ball from it, is seen free
    between = np.c_[rng.uniform(0.4, 0.7, 500), rng.uniform(-1.2, -0.36, 500), rng.uniform(0.35, 0.65, 500)]
    assert not inside_any(between, space).any()
    # several views carve it: a second camera that sees behind the front board frees much of it (and
    # what it sees hidden that the first never saw is unknown too), the hidden board stays unknown
    depth2, intrinsics2, pose2 = render_depth(truth, eye=(1.8, 0.0, 0.9), target=(0.55, -0.1, 0.5))
    both = depth_clouds([view, DepthView.from_image(depth2, *intrinsics2, pose2)], reach=1.2)[1:]
    probe = rng.uniform(-1.2, 1.2, (20000, 3))
    once, twice = inside_any(probe, space), inside_any(probe, both)
    assert (once & ~twice).sum() > 0.5 * once.sum() and inside_any(samples, both).all()


def test_a_footprints_least_depth_is_exact():
    from armfilter.scenes.depth import _footprint_min, _window_mins

    rng = np.random.default_rng(0)
    image = rng.uniform(0, 10, (37, 53))
    image[rng.uniform(size=image.shape) < 0.1] = np.inf
    u0, v0 = rng.integers(0, 53, 3000), rng.integers(0, 37, 3000)
    u1, v1 = np.minimum(u0 + rng.integers(0, 30, 3000), 52), np.minimum(v0 + rng.integers(0, 30, 3000), 36)
    want = [image[a:b + 1, c:d + 1].min() for a, b, c, d in zip(v0, v1, u0, u1)]
    assert np.array_equal(_footprint_min(_window_mins(image), u0, u1, v0, v1), want)


def test_unknown_space_levels_hold_every_cube_and_stay_inside_the_cubes_balls():
    """The coarse balls (blocks of cubes) against brute force: every unknown cube's points lie in a
    ball, and every ball's points lie in the one-cube balls of unknown cubes (never larger)."""
    from armfilter.scenes.depth import _levels

    rng = np.random.default_rng(1)
    grid = np.zeros((40, 40, 40), dtype=bool)
    grid[3:37, 5:30, 2:39] = True  # a solid block with a notch and holes
    grid[10:20, 10:12, :] = False
    grid[tuple(rng.integers(0, 40, (20, 3)).T)] = False
    cell, origin = 0.02, np.array([-0.4, -0.4, -0.4])
    clouds = _levels(grid, origin, cell, "u", "test")
    assert max(c.radius for c in clouds) > cell  # coarse levels were used
    assert sum(len(c) for c in clouds) < grid.sum() / 2  # the outer layers stay cubes
    cubes = origin + (np.argwhere(grid) + 0.5) * cell
    corners = (cubes[:, None, :] + cell / 2 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1)
                                                        for z in (-1, 1)])).reshape(-1, 3)
    assert inside_any(np.concatenate([cubes, corners]), clouds).all()
    # points in each coarse ball lie within the one-cube ball of some unknown cube
    from scipy.spatial import cKDTree

    tree = cKDTree(cubes)
    for c in clouds:
        direction = rng.normal(size=(len(c) * 20, 3))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        pts = np.repeat(c.points, 20, axis=0) + direction * c.radius * rng.uniform(0, 1, (len(direction), 1)) ** (1 / 3)
        assert (tree.query(pts)[0] <= cell * np.sqrt(3) / 2 + 2e-7).all(), c.name


def test_the_self_filter_sees_through_the_arm(panda):
    from armfilter.exact.cloud import remove_robot_from_view

    depth, intrinsics, pose = render_depth(DEMO_SCENE)
    view = DepthView.from_image(depth, *intrinsics, pose)
    filtered = remove_robot_from_view(view, panda, DEMO_START, 0.01)
    assert "seen through" in filtered.notes[-1]
    with pytest.raises(CloudError, match="margin"):
        remove_robot_from_view(view, panda, DEMO_START, -1)


@pytest.mark.parametrize("make, needle", [
    (lambda: "ply\nformat ascii 1.0\nelement vertex 100\nproperty float x\nproperty float y\nproperty float z\n"
             "end_header\n0 0 0\n1 1 1\n", "header says 100"),
    (lambda: "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000\nHEIGHT 1\n"
             "POINTS 1000\nDATA ascii\n" + "0.5 0.5 0.5\n" * 10, "truncated"),
    (lambda: "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"
             "POINTS 2\nDATA ascii\n" + "0.5 0.5 0.5\n" * 5, "extended"),
    (lambda: "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
             "POINTS 2\nDATA ascii\n" + "0.5 0.5 0.5\n" * 2, "WIDTH x HEIGHT"),
])
def test_files_are_read_whole_or_refused(tmp_path, make, needle):
    text = make()
    path = tmp_path / ("c.ply" if text.startswith("ply") else "c.pcd")
    path.write_text(text)
    with pytest.raises(CloudError, match=needle):
        PointCloud.load(path)


def test_binary_pcd_with_extra_bytes_is_refused(tmp_path):
    write_pcd(tmp_path / "c.pcd", np.full((4, 3), 0.5))
    (tmp_path / "c.pcd").write_bytes((tmp_path / "c.pcd").read_bytes() + b"\0" * 12)
    with pytest.raises(CloudError, match="extended"):
        PointCloud.load(tmp_path / "c.pcd")


def test_nan_placeholders_are_dropped_on_request(tmp_path):
    points = np.full((6, 3), 0.5)
    points[::2] = np.nan  # an organized cloud's pixels without depth
    write_pcd(tmp_path / "organized.pcd", points)
    with pytest.raises(CloudError, match="drop_nonfinite=True"):
        PointCloud.load(tmp_path / "organized.pcd")
    cloud = PointCloud.load(tmp_path / "organized.pcd", drop_nonfinite=True)
    assert len(cloud) == 3 and "dropped 3 points" in cloud.notes[-1]


@pytest.mark.parametrize("array, needle", [
    (np.ones((3, 3), dtype=bool), "booleans"), (np.ones((3, 3), dtype=complex), "complex"),
    (np.array([["a", "b", "c"]]), "strings")])
def test_arrays_that_are_not_real_coordinates_are_refused(tmp_path, array, needle):
    np.save(tmp_path / "c.npy", array)
    with pytest.raises(CloudError, match=needle):
        PointCloud.load(tmp_path / "c.npy")
    with pytest.raises(CloudError, match=needle):
        PointCloud(array)


def test_bad_depth_images_are_refused(tmp_path):
    from PIL import Image

    depth = np.full((20, 30), 1.0)
    depth[:10] = -1.0
    with pytest.raises(CloudError, match="300 of 600 pixels have a negative depth"):
        DepthView.from_image(depth, 20, 20, 15, 10)
    Image.fromarray(np.full((20, 30), 100, dtype=np.uint8)).save(tmp_path / "d8.png")
    with pytest.raises(CloudError, match="8-bit"):
        PointCloud.from_depth_image(tmp_path / "d8.png", 20, 20, 15, 10)
    np.save(tmp_path / "dc.npy", np.ones((20, 30), dtype=complex))
    with pytest.raises(CloudError, match="complex"):
        PointCloud.from_depth_image(tmp_path / "dc.npy", 20, 20, 15, 10)


# ---------------------------------------------------------------------- wrong in other ways
def test_outputs_that_collide_or_cannot_be_written_are_refused_before_planning(tmp_path):
    start, goal = "--start=" + ",".join(map(str, DEMO_START)), "--goal=" + ",".join(map(str, DEMO_GOAL))
    scene = ["--scene", str(EXAMPLES / "shelf-scene.yaml")]
    for extra, needle in ((["--out", str(tmp_path / "p.json"), "--csv", str(tmp_path / "p.json")], "same file"),
                          (["--out", ""], "empty file name"), (["--out", "x.json", "--csv", "-"], "standard output"),
                          (["--out", str(tmp_path / "p.json"), "--draw", str(tmp_path / "f.gif")], "a figure is"),
                          (["--seed", str(2**64 + 1)], "32-bit"), (["--dt", "1e-7"], "--dt"),
                          (["--velocity-scale", "1e-9"], "--velocity-scale")):
        status, text = cli("plan", *scene, start, goal, *extra)
        assert status == 2 and needle in text, (extra, text)
    assert not list(tmp_path.iterdir())


def test_plan_writes_json_to_standard_output_and_figures_by_suffix(tmp_path, capsys):
    from armfilter.cli import main

    request = ["--scene", str(EXAMPLES / "shelf-scene.yaml"), "--request", str(EXAMPLES / "shelf-request.yaml")]
    assert main(["plan", *request, "--out", "-", "--draw", str(tmp_path / "f.jpg"), "--csv",
                 str(tmp_path / "t.csv")]) == 0
    captured = capsys.readouterr()
    written = json.loads(captured.out)  # the messages went to standard error
    assert written["certified"] and "solved in" in captured.err
    assert (tmp_path / "f.jpg").read_bytes()[:3] == b"\xff\xd8\xff"  # a JPEG, not PNG bytes
    # MoveIt's scaling factors (0.5 in the example request) are honoured
    assert written["trajectory"]["velocity_scale"] == 0.5 == written["trajectory"]["acceleration_scale"]
    panda = Robot.load("panda")
    full = time_path(np.array(written["path"]), panda, TrajectoryConfig())
    assert written["trajectory"]["duration_s"] > 1.5 * full.duration
    assert written["certified_against"]["primitives"] == {"box": 6, "cylinder": 1}
    assert deepest_in(panda, DEMO_SCENE, written["path"]) <= 0.0


def test_start_at_goal_needs_no_search(panda):
    result = plan(panda, DEMO_SCENE, DEMO_START, DEMO_START.copy(), timeout=5)
    assert result.solved and result.path_length == 0.0 and result.raw_length == 0.0
    assert np.array_equal(result.raw_path, result.path) and result.dense_check.valid


def test_the_panda_plans_within_frankas_limits(panda):
    from armfilter.robots.builtin import PANDA_LOWER, PANDA_UPPER

    assert np.array_equal(panda.lower, PANDA_LOWER) and np.array_equal(panda.upper, PANDA_UPPER)
    goal = DEMO_GOAL.copy()
    goal[3] = 0.0  # inside pybullet_data's URDF, past Franka's -0.0698
    with pytest.raises(PlanningInputError, match="panda_joint4"):
        plan(panda, DEMO_SCENE, DEMO_START, goal, timeout=5)
    samples = panda.sample(10000, np.random.default_rng(0))
    assert (samples >= np.array(PANDA_LOWER)).all() and (samples <= np.array(PANDA_UPPER)).all()
    from armfilter.network import Prefilter

    Prefilter.load("panda", robot=panda)  # the shipped model is still this robot's


def test_plan_benchmark_without_problems_says_so(tmp_path, capsys):
    from experiments import plan_benchmark

    with pytest.raises(SystemExit):
        plan_benchmark.main(["--problems", str(tmp_path / "none"), "--ids", "1-50", "--out", str(tmp_path / "b")])
    assert "no such folder" in capsys.readouterr().err


# ---------------------------------------------------------------------- tracebacks, hangs and memory
def test_inputs_that_were_tracebacks_are_one_line_errors(tmp_path, panda):
    start, goal = "--start=" + ",".join(map(str, DEMO_START)), "--goal=" + ",".join(map(str, DEMO_GOAL))
    (tmp_path / "pose.json").write_text(json.dumps({"x": 1}))
    np.save(tmp_path / "d.npy", np.ones((20, 30)))
    depth = ["--depth", str(tmp_path / "d.npy"), "--intrinsics", "20,20,15,10"]
    for extra, needle in ((["--camera-pose", str(tmp_path / "pose.json")], "4x4 matrix"),
                          (["--camera-pose", "0,0,0,0,0,0,0"], "not a unit one"),
                          (["--camera-pose", "nan,0,0,0,0,0,1"], "expected finite numbers"),
                          (["--camera-pose", "0,0,0,0,0,0,1", "--intrinsics", "0,20,15,10"],
                           "fx must be a positive number, got 0.0")):
        status, text = cli("plan", *depth, *extra, start, goal, "--out", str(tmp_path / "p.json"))
        assert status == 2 and needle in text and len(text.strip().splitlines()) == 1, (extra, text)
    (tmp_path / "folder.npy").mkdir()
    status, text = cli("plan", "--cloud", str(tmp_path / "folder.npy"), start, goal, "--out", str(tmp_path / "p.json"))
    assert status == 2 and "is a folder" in text
    for bad in (123, None):
        with pytest.raises(CloudError, match="must be a file name"):
            PointCloud.load(bad)
    cloud = PointCloud(np.full((3, 3), 0.5))
    with pytest.raises(CloudError, match="radius a positive number"):
        cloud.crop(radius="1")
    with pytest.raises(ArmfilterError, match="got a PointCloud"):
        ExactChecker(panda, cloud)
    for margin in (-1, float("nan")):
        with pytest.raises(CloudError, match="margin"):
            remove_robot(cloud, panda, DEMO_START, margin=margin)
    kuka = Robot.load("kuka_iiwa")
    with ExactChecker(kuka, DEMO_SCENE) as other, pytest.raises(ArmfilterError, match="made for robot 'kuka_iiwa'"):
        plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, checker=other, timeout=5)


def test_trajectories_have_bounds_and_a_cap_on_samples(panda, monkeypatch):
    from armfilter.trajectory import timing

    path = np.stack([DEMO_START, DEMO_GOAL])
    for dt in (1e-9, 0.0, 100.0, float("nan")):
        with pytest.raises(TrajectoryError, match="dt must be"):
            time_path(path, panda, dt=dt)
    with pytest.raises(TrajectoryError, match="velocity_scale"):
        TrajectoryConfig(velocity_scale=1e-9)
    assert time_path(path, panda, dt=np.float32(0.01)).duration == time_path(path, panda, dt=0.01).duration
    monkeypatch.setattr(timing, "MAX_SAMPLES", 100)
    with pytest.raises(TrajectoryError, match="more than MAX_SAMPLES"):
        time_path(path, panda, dt=0.001)
    outside = path.copy()
    outside[1, 3] = 0.0
    with pytest.raises(TrajectoryError, match="panda_joint4"):
        time_path(outside, panda)


def test_the_point_limit_is_the_scenes_so_a_large_scan_can_be_downsampled_first(monkeypatch):
    from armfilter.scenes import cloud as cloud_module

    monkeypatch.setattr(cloud_module, "MAX_CLOUD_POINTS", 100)
    big = PointCloud(np.random.default_rng(0).uniform(0.4, 0.6, (5000, 3)))
    with pytest.raises(CloudError, match="downsample it first"):
        Scene((), clouds=(big,))
    small = big.voxel_downsample(0.05)
    assert len(Scene((), clouds=(small,)).clouds[0]) == len(small) <= 100


# ---------------------------------------------------------------------- the network modes' hand-over
def test_network_modes_hand_over_by_stored_costs_and_repeat(panda, tmp_path, monkeypatch):
    from planners import costs, setup

    monkeypatch.setenv("ARMFILTER_CACHE", str(tmp_path))
    monkeypatch.setattr(costs, "_MEMORY", {})
    key = costs.cost_key(panda)
    search = SearchConfig(seed=0, network_after=20)
    exact = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, search=search, timeout=10)
    costs.store_costs(key, {m: {"exact_s_per_motion": 1e-5, "network_s_per_motion": 1e-3} for m in ("lazy", "prefilter")})
    lazy = [plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="lazy", search=search, timeout=10) for _ in range(2)]
    for r in lazy:
        assert r.network_choice == "exact" and r.network_states == 0
        assert np.array_equal(r.path, exact.path) and r.search.motions == exact.search.motions
    costs.store_costs(key, {m: {"exact_s_per_motion": 1e-3, "network_s_per_motion": 1e-5} for m in ("lazy", "prefilter")})
    cheap = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="lazy", search=search, timeout=10)
    assert cheap.network_choice == "network" and cheap.network_states > 0 and cheap.dense_check.valid
    always = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="prefilter", timeout=10,
                  search=SearchConfig(seed=0, network_after=20, network_choice="always"))
    assert always.network_choice is None and always.dense_check.valid
    # measured on this machine, once, and stored where the next process reads it
    monkeypatch.setattr(costs, "_MEMORY", {})
    measured = setup.measure_network_costs(panda, __import__("armfilter").Prefilter.load("panda", robot=panda))
    assert all(v["exact_s_per_motion"] > 0 and v["network_s_per_motion"] > 0 for v in measured.values())


# ---------------------------------------------------------------------- friction
def test_progress_in_a_log_is_whole_lines_and_the_version_prints(capsys):
    import io

    from armfilter.util.progress import Progress, progress

    log = io.StringIO()  # not a terminal
    progress("problem 1/2", log)
    bar = Progress(10, label="x ", stream=log)
    bar.update(10)
    bar.close()
    assert "\r" not in log.getvalue() and log.getvalue().startswith("problem 1/2\n")
    status, text = cli("--version")
    assert status == 0 and text.startswith("armfilter ")
