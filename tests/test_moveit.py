import numpy as np
import pytest
from conftest import mbm_dir

from armfilter import InvalidStateError
from armfilter.exact import ExactChecker
from armfilter.scenes import SceneFormatError, read_request, read_scene

MBM = mbm_dir()
needs_mbm = pytest.mark.skipif(MBM is None, reason="MotionBenchMaker problems not found (set ARMFILTER_MBM)")


def problems():
    if MBM is None:
        return []
    return sorted((fam.name, p.name[len("scene"):-len(".yaml")]) for fam in MBM.iterdir() if fam.is_dir()
                  for p in fam.glob("scene*.yaml"))


@needs_mbm
@pytest.mark.parametrize("family", sorted({f for f, _ in problems()}))
def test_every_mbm_start_and_goal_is_valid(panda, family):
    ids = [i for f, i in problems() if f == family]
    assert ids
    for i in ids:
        scene = read_scene(MBM / family / f"scene{i}.yaml")
        request = read_request(MBM / family / f"request{i}.yaml", panda.joint_names)
        assert request.start_other["panda_finger_joint1"] == pytest.approx(0.065)
        states = np.stack([request.start, request.goal])
        within = (states >= panda.lower).all(axis=1) & (states <= panda.upper).all(axis=1)
        with ExactChecker(panda, scene) as checker:
            valid = checker.is_valid(states, check_limits=False)
            if not within.all():  # a problem past the URDF's limits is reported, not taken silently
                with pytest.raises(InvalidStateError, match="outside its limits"):
                    checker.is_valid(states)
        assert valid.all(), f"{family} {i}: start/goal collision-free = {valid}"


@needs_mbm
def test_moveit_scene_contents():
    scene = read_scene(MBM / "box" / "scene0001.yaml")
    kinds = sorted(o.kind for o in scene.obstacles)
    assert kinds == ["box"] * 6 + ["cylinder"]
    can = next(o for o in scene.obstacles if o.name == "Can1")
    assert can.size == (0.03, 0.14)  # MoveIt's [height, radius] as our (radius, height)
    assert frozenset(("panda_hand", "panda_link7")) in scene.allowed_pairs
    assert frozenset(("panda_link0", "panda_link5")) not in scene.allowed_pairs


@needs_mbm
def test_mbm_scene_without_its_acm_is_still_a_scene(panda):
    """A colliding state is found: the start with the arm folded down into the box base."""
    scene = read_scene(MBM / "box" / "scene0001.yaml")
    request = read_request(MBM / "box" / "request0001.yaml", panda.joint_names)
    with ExactChecker(panda, scene) as checker:
        q = panda.sample(500, 0)
        assert not checker.is_valid(q).all()
        assert checker.is_valid(request.goal)[0]


SCENE = """
world:
  collision_objects:
    - id: thing
      primitives:
        - type: {kind}
          dimensions: {dims}
      primitive_poses:
        - position: [0.5, 0, 0.2]
          orientation: [0, 0, 0, 1]
"""


ACM = """
allowed_collision_matrix:
  entry_names: [a, b]
  entry_values:
    - [false, {flag}]
    - [{flag}, false]
"""


@pytest.mark.parametrize(
    "text, message",
    [
        ("world: [unclosed", "not valid YAML"),
        ("? [a, b]\n: 1\n", "not valid YAML"),  # a list as a key
        ("name: x", "missing field world.collision_objects"),
        (SCENE.format(kind="cone", dims="[1]"), r"primitives\[0\].type 'cone'"),
        (SCENE.format(kind="box", dims="[1, 2]"), "needs 3 values for a box"),
        (SCENE.format(kind="sphere", dims="[a]"), "must be numbers"),
        (SCENE.format(kind="sphere", dims="[-0.1]"), "positive"),
        (SCENE.format(kind="sphere", dims="0.1"), "must be numbers"),
        (SCENE.format(kind="sphere", dims="[0.1]").replace("[0.5, 0, 0.2]", "[0.5, zero, 0.2]"),
         r"primitive_poses\[0\].position must be a number, got 'zero'"),
        (SCENE.format(kind="sphere", dims="[0.1]") + ACM.format(flag="maybe"),
         r"entry_values\[0\]\[1\] must be true or false, got 'maybe'"),
    ],
)
def test_malformed_moveit_scene(tmp_path, text, message):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    with pytest.raises(SceneFormatError, match=message) as err:
        read_scene(path)
    assert "scene.yaml" in str(err.value)


def test_malformed_request_names_the_missing_joint(tmp_path, panda):
    path = tmp_path / "request.yaml"
    path.write_text("""
start_state:
  joint_state:
    name: [panda_joint1]
    position: [0.0]
goal_constraints:
  - joint_constraints:
      - {joint_name: panda_joint1, position: 0.1}
""")
    with pytest.raises(SceneFormatError, match=r"request.yaml.*start_state.joint_state lacks joints \['panda_joint2'"):
        read_request(path, panda.joint_names)
    path.write_text("start_state: {}\n")
    with pytest.raises(SceneFormatError, match="missing field start_state.joint_state.name"):
        read_request(path, panda.joint_names)


@needs_mbm
def test_the_readers_typed_fields_equal_yamls_own_typing(monkeypatch, panda):
    """read_scene reads with libyaml's base loader (strings) and types the fields itself: the
    obstacles' sizes, positions and orientations, the allowed pairs and the request's joints equal
    what PyYAML's safe loader makes of the same files (every family, two problems each), and the
    pure-Python base loader reads the same scenes."""
    import yaml

    from armfilter.scenes import moveit

    files = [(MBM / family / f"scene{i:04d}.yaml", MBM / family / f"request{i:04d}.yaml")
             for family in sorted(p.name for p in MBM.iterdir() if p.is_dir()) for i in (1, 2)]
    fast = [read_scene(s) for s, _ in files]
    for (scene_path, request_path), scene in zip(files, fast):
        request = read_request(request_path, panda.joint_names)
        typed = yaml.safe_load(scene_path.read_text())
        objects = [(p, q) for o in typed["world"]["collision_objects"]
                   for p, q in zip(o["primitives"], o["primitive_poses"])]
        assert len(objects) == len(scene.obstacles)
        for (prim, pose), ob in zip(objects, scene.obstacles):
            dims = [float(d) for d in prim["dimensions"]]
            assert ob.size == ((dims[1], dims[0]) if ob.kind == "cylinder" else tuple(dims[:len(ob.size)]))
            assert ob.position == tuple(float(v) for v in pose["position"])
            assert ob.orientation == tuple(float(v) for v in pose["orientation"])
        acm = typed["allowed_collision_matrix"]
        names, values = acm["entry_names"], acm["entry_values"]
        assert scene.allowed_pairs == {frozenset((names[i], names[j])) for i in range(len(names))
                                       for j in range(len(names)) if i != j and values[i][j]}
        typed = yaml.safe_load(request_path.read_text())
        start = dict(zip(typed["start_state"]["joint_state"]["name"], typed["start_state"]["joint_state"]["position"]))
        goal = {c["joint_name"]: c["position"] for c in typed["goal_constraints"][0]["joint_constraints"]}
        assert request.start.tolist() == [float(start[j]) for j in panda.joint_names]
        assert request.goal.tolist() == [float(goal[j]) for j in panda.joint_names]
    monkeypatch.setattr(moveit, "LOADER", yaml.BaseLoader)
    assert [read_scene(s) for s, _ in files] == fast
