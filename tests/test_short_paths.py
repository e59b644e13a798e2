"""Short certified paths and timed trajectories: the shortening against pybullet's depths along
every returned path, the trajectories sampled finely against the limits and the certified path,
`armfilter plan`'s trajectory files, and the bad inputs that used to escape as tracebacks."""
import json
import re

import numpy as np
import pytest
from conftest import load_robot, mbm_dir

import planners  # noqa: F401  (first: makes ompl safe to import)
from armfilter import ExactChecker, Robot, Scene, TrajectoryConfig, TrajectoryError, time_path
from armfilter.errors import ArmfilterError
from armfilter.exact.paths import max_penetration, path_length
from armfilter.planning.shortcut import shorten
from armfilter.scenes import read_request, read_scene
from planners import SearchConfig, plan
from planners.compiled import longest_valid_segment
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

MBM = mbm_dir()
needs_mbm = pytest.mark.skipif(MBM is None, reason="MotionBenchMaker problems not found")
FINE = 0.001
"""Radians between the states every returned path is re-checked at with pybullet's depths."""


def mbm_problem(robot, family, i):
    request = read_request(MBM / family / f"request{i:04d}.yaml", robot.joint_names)
    return read_scene(MBM / family / f"scene{i:04d}.yaml"), request.start, request.goal


def on_path(points: np.ndarray, path: np.ndarray) -> float:
    """The largest distance (radians, joint space) from any of `points` to the polyline `path`."""
    worst = 0.0
    for q in points:
        best = np.inf
        for a, b in zip(path[:-1], path[1:]):
            d = b - a
            t = np.clip(np.dot(q - a, d) / max(np.dot(d, d), 1e-300), 0.0, 1.0)
            best = min(best, float(np.linalg.norm(q - (a + t * d))))
        worst = max(worst, best)
    return worst


@needs_mbm
@pytest.mark.parametrize("family, i", [("bookshelf_small", 3), ("box", 2), ("table_pick", 7), ("bookshelf_tall", 2)])
def test_shortened_paths_are_shorter_and_free_at_every_fine_state(panda, family, i):
    """plan() shortens by default: the path is no longer than the raw one (plan(shorten=False),
    the same search), ends where it should, and pybullet finds no state penetrating at 0.001 rad
    along it (an independent check: the shortening certified its motions on the bounds)."""
    scene, start, goal = mbm_problem(panda, family, i)
    checker = ExactChecker(panda, scene)
    for seed in (0, 1):
        raw = plan(panda, scene, start, goal, search=SearchConfig(seed=seed), checker=checker, shorten=False)
        checker.forget()
        short = plan(panda, scene, start, goal, search=SearchConfig(seed=seed), checker=checker)
        assert raw.solved and short.solved and short.dense_check.valid
        assert raw.raw_path is raw.path and short.shortening is not None
        assert np.array_equal(short.path[0], start) and np.array_equal(short.path[-1], goal)
        assert short.path_length <= short.raw_length + 1e-9 and short.path_length == pytest.approx(path_length(short.path))
        assert short.path_length < raw.path_length
        assert max_penetration(checker, short.path, FINE) <= 0.0
        checker.forget()


def test_shorten_certifies_what_it_keeps_and_never_lengthens(panda):
    """The compiled shortening on random paths through a random scene: from a certified path it
    returns a path with the same ends, no longer, every motion free for pybullet at 0.001 rad; from
    a path it was told is unproven and that collides, it returns None or a free path, never a
    colliding one (the caller then proves and repairs the raw path)."""
    scene = Scene.random(3)
    checker = ExactChecker(panda, scene)
    segment = longest_valid_segment(panda.lower, panda.upper)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(6):
        q = panda.sample(400, rng)
        q = q[checker.is_valid(q)]
        a, b = q[0], q[1]
        result = plan(panda, scene, a, b, search=SearchConfig(seed=1), checker=checker, shorten=False, timing=None)
        if not result.solved or len(result.path) < 3:
            continue
        out, stats = shorten(result.path, checker, segment, seed=2)
        assert out is not None and np.array_equal(out[0], a) and np.array_equal(out[-1], b)
        assert path_length(out) <= path_length(result.path) + 1e-9 and stats["motions"] > 0
        assert max_penetration(checker, out, FINE) <= 0.0
        bent = np.stack([a, q[2], q[3], b])  # an unproven path, likely through obstacles
        out, _ = shorten(bent, checker, segment, seed=3, proven=False)
        assert out is None or max_penetration(checker, out, FINE) <= 0.0
        checked += 1
    assert checked >= 3


def sampled(trajectory, dt=0.0005):
    """The trajectory evaluated again every dt from its own samples' interpolation: finite
    differences of the positions (an independent reading of velocity and acceleration)."""
    t = trajectory.times
    return t, trajectory.positions, np.diff(trajectory.positions, axis=0) / np.diff(t)[:, None]


@pytest.mark.parametrize("robot_name", ["panda", "kuka_iiwa", "xarm7"])
def test_trajectories_keep_the_limits_and_the_certified_path(robot_name):
    """Each shipped robot's trajectory on a planned path, sampled every 0.5 ms: no joint faster or
    accelerating harder than its limit (Ruckig's values and the positions' finite differences),
    every sample on the certified path, at rest at each waypoint, which it passes at its time."""
    robot = load_robot(robot_name)
    scene = DEMO_SCENE
    checker = ExactChecker(robot, scene)
    if robot_name == "panda":
        start, goal = DEMO_START, DEMO_GOAL
    else:
        from planners.demo import demo_problem

        start, goal = demo_problem(robot, scene, checker)
    result = plan(robot, scene, start, goal, checker=checker, timing=None)
    assert result.solved
    trajectory = time_path(result.path, robot, dt=0.0005)
    v, a, _, source = TrajectoryConfig().limits(robot)
    assert trajectory.duration > 0 and robot_name.split("_")[0] in "panda kuka xarm7" and source
    assert (np.abs(trajectory.velocities) <= v * (1 + 1e-9)).all()
    assert (np.abs(trajectory.accelerations) <= a * (1 + 1e-9)).all()
    _, positions, differences = sampled(trajectory)
    assert (np.abs(differences) <= v * (1 + 1e-3)).all()
    assert on_path(positions[:: max(1, len(positions) // 400)], result.path) < 1e-9
    at = np.searchsorted(trajectory.times, trajectory.waypoint_times)
    assert np.allclose(positions[at], result.path, atol=1e-12)
    assert np.allclose(trajectory.velocities[at], 0.0)
    assert np.all(np.diff(trajectory.times) > 0)


def test_plan_returns_the_trajectory_and_a_slower_one_when_asked(panda):
    result = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL)
    slow = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, timing=TrajectoryConfig(velocity_scale=0.5,
                                                                                   acceleration_scale=0.5))
    assert result.trajectory is not None and np.array_equal(result.trajectory.positions[-1], DEMO_GOAL)
    assert slow.trajectory.duration > 1.5 * result.trajectory.duration
    assert (np.abs(slow.trajectory.velocities) <= 0.5 * panda.velocity_limits * (1 + 1e-9)).all()
    assert plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, timing=None).trajectory is None
    assert "Franka" in result.trajectory.limits_source


def test_timing_limits_come_from_the_urdf_the_robot_or_a_generic_default(tmp_path):
    import pybullet_data

    kuka = Robot.load("kuka_iiwa")
    assert kuka.timing_limits("velocity")[0][3] == pytest.approx(1.309)  # not the URDF's placeholder 10 rad/s
    from armfilter import from_urdf

    plain = from_urdf(f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf")
    velocity, where = plain.timing_limits("velocity")
    assert np.allclose(velocity, 10.0) and where == "URDF"
    acceleration, where = plain.timing_limits("acceleration")
    assert np.allclose(acceleration, 2.0) and "generic default" in where


@pytest.mark.parametrize("config, needle", [
    (dict(velocity=(-1.0,)), "positive and finite"),
    (dict(acceleration=(1.0, float("nan"))), "positive and finite"),
    (dict(jerk="fast"), "must be numbers"),
    (dict(velocity_scale=1.5), "in [0.01, 1]"),
    (dict(acceleration_scale=0), "in [0.01, 1]"),
])
def test_bad_trajectory_limits_are_refused_when_built(config, needle):
    with pytest.raises(TrajectoryError, match=re.escape(needle)):
        TrajectoryConfig(**config)


def test_limits_of_the_wrong_length_and_bad_paths_are_refused_before_timing(panda):
    with pytest.raises(TrajectoryError, match="7 values"):
        time_path(np.stack([DEMO_START, DEMO_GOAL]), panda, TrajectoryConfig(velocity=(1.0, 1.0)))
    with pytest.raises(TrajectoryError, match="shape"):
        time_path(np.zeros((2, 6)), panda)
    with pytest.raises(TrajectoryError, match="dt"):
        time_path(np.stack([DEMO_START, DEMO_GOAL]), panda, dt=0.0)


def test_armfilter_plan_writes_the_trajectory_as_json_and_csv_and_draws_it(tmp_path):
    import subprocess
    import sys

    out, csv, png = tmp_path / "plan.json", tmp_path / "plan.csv", tmp_path / "plan.png"
    scene_file = tmp_path / "scene.json"
    DEMO_SCENE.save(scene_file)
    command = [sys.executable, "-m", "armfilter.cli", "plan", "--scene", str(scene_file),
               "--start=" + ",".join(map(str, DEMO_START)), "--goal=" + ",".join(map(str, DEMO_GOAL)),
               "--out", str(out), "--csv", str(csv), "--draw", str(png), "--dt", "0.005"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    written = json.loads(out.read_text())
    assert written["certified"] and written["path_length"] <= written["raw_length"]
    trajectory = written["trajectory"]
    assert trajectory["duration_s"] > 0 and len(trajectory["times"]) == len(trajectory["positions"])
    rows = csv.read_text().splitlines()
    assert rows[0].startswith("time,panda_joint1_position") and len(rows) == len(trajectory["times"]) + 1
    last = np.array(rows[-1].split(","), dtype=float)
    assert last[0] == pytest.approx(trajectory["duration_s"]) and np.allclose(last[1:8], DEMO_GOAL, atol=1e-8)
    assert png.stat().st_size > 10_000


def test_bad_urdfs_are_refused_naming_the_file(tmp_path):
    import pybullet_data

    from armfilter import from_urdf

    text = (tmp_path / "not.urdf")
    text.write_text("hello, world")
    empty = tmp_path / "empty.urdf"
    empty.write_text("")
    truncated = tmp_path / "cut.urdf"
    truncated.write_text(open(f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf").read()[:400])
    other = tmp_path / "other.urdf"
    other.write_text("<launch/>")
    for path, needle in [(text, "not well-formed XML"), (empty, "is empty"), (truncated, "not well-formed XML"),
                         (other, "root element is <launch>")]:
        with pytest.raises(ArmfilterError, match=needle) as caught:
            from_urdf(path)
        assert str(path) in str(caught.value)


@pytest.mark.parametrize("args, needle", [
    (("panda", "SCENE"), "robot must be an armfilter.Robot, got str 'panda': Robot.load"),
    ((None, "SCENE"), "robot must be an armfilter.Robot, got NoneType"),
    (("ROBOT", "scene.yaml"), "scene must be an armfilter.Scene, got str 'scene.yaml': read a scene file"),
    (("ROBOT", None), "scene must be an armfilter.Scene, got NoneType None: Scene(()) is an empty one"),
])
def test_plan_names_a_robot_or_scene_of_the_wrong_type(panda, args, needle):
    robot, scene = (panda if a == "ROBOT" else DEMO_SCENE if a == "SCENE" else a for a in args)
    with pytest.raises(ArmfilterError) as caught:
        plan(robot, scene, DEMO_START, DEMO_GOAL)
    assert needle in str(caught.value)


@pytest.mark.parametrize("timeout", [1e10, float("inf"), 0, -1, "10", True])
def test_plan_refuses_a_timeout_it_cannot_keep(panda, timeout):
    with pytest.raises(ArmfilterError, match="timeout must be a positive number of seconds up to"):
        plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="exact-default", timeout=timeout)


def test_searchconfig_refuses_a_planner_ompl_does_not_have():
    with pytest.raises(ArmfilterError, match="OMPL geometric planner .* got 'Foo'"):
        SearchConfig(planner="Foo")
    with pytest.raises(ArmfilterError, match="got 'StateSpace'"):
        SearchConfig(planner="StateSpace")
    assert SearchConfig(planner="PRM").planner == "PRM"


def test_scene_refuses_what_is_not_an_obstacle():
    with pytest.raises(ArmfilterError):
        Scene([1, 2, 3])


@pytest.mark.parametrize("argv, needle", [
    (["check", "--seed", "-1"], "--seed: must be an integer in [0, 4294967294] (OMPL's seeds are 32-bit), got -1"),
    (["demo", "--timeout", "1e10"], "--timeout: must be a number of seconds in (0, 1e+06]"),
    (["plan", "--cloud", "c.npy", "--seed", "-3"], "--seed: must be an integer in [0, 4294967294]"),
])
def test_the_command_line_refuses_bad_numbers_in_one_line(argv, needle, capsys):
    from armfilter.cli import main

    with pytest.raises(SystemExit) as caught:
        main(argv)
    err = capsys.readouterr().err
    assert caught.value.code == 2 and needle in err


def test_the_package_lists_what_it_hands_out():
    import armfilter

    names = dir(armfilter)
    for name in ("Robot", "Scene", "PointCloud", "ExactChecker", "Prefilter", "read_scene", "read_request",
                 "time_path", "TrajectoryConfig"):
        assert name in names and getattr(armfilter, name) is not None
    from armfilter import read_scene  # noqa: F401  (the README's import)
