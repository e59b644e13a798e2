from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import torch

from armfilter import InvalidStateError, Robot, UnknownRobotError
from armfilter.exact import PybulletWorld
from armfilter.robots import builtin as builtin_robots
from armfilter.robots import from_urdf
from armfilter.scenes import Scene


def pybullet_poses(robot: Robot, q: np.ndarray):
    """Link frames and reference points of the bodies, as pybullet computes them."""
    world = PybulletWorld(robot, Scene(()))
    frames, refs = [], []
    for state in q:
        world.set_state(state)
        row_f, row_r = [], []
        for body in robot.bodies:
            ls = pb.getLinkState(world.robot_id, world.link_index[body.links[0]], computeForwardKinematics=True,
                                 physicsClientId=world.client)
            pos, orn = ls[4], ls[5]
            ref, _ = pb.multiplyTransforms(pos, orn, body.reference_offset.tolist(), [0, 0, 0, 1])
            row_f.append(list(pos) + list(orn))
            row_r.append(ref)
        frames.append(row_f)
        refs.append(row_r)
    world.close()
    return np.array(frames), np.array(refs)


def same_rotation_error(qa: np.ndarray, qb: np.ndarray) -> float:
    """Largest component difference of two quaternion arrays, up to the sign q ~ -q."""
    sign = np.where(np.sum(qa * qb, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return float(np.abs(qa - sign * qb).max())


def test_fk_matches_pybullet(any_robot):
    robot = any_robot
    q = np.concatenate([robot.sample(150, 0), robot.lower[None], robot.upper[None], np.zeros((1, robot.dof))])
    q = np.clip(q, robot.lower, robot.upper)
    frames, refs = pybullet_poses(robot, q)
    ours = robot.fk(q, reference=False)
    assert np.abs(ours[..., :3] - frames[..., :3]).max() < 1e-6
    assert same_rotation_error(ours[..., 3:], frames[..., 3:]) < 1e-6
    ref = robot.fk(q)
    assert np.abs(ref[..., :3] - refs).max() < 1e-6
    assert np.allclose(ref[..., 3:], ours[..., 3:])


def test_fk_quaternions_are_canonical_and_unit(panda):
    out = panda.fk(panda.sample(500, 1))
    assert out.shape == (500, 8, 7)
    assert (out[..., 6] >= 0).all()
    assert np.allclose(np.linalg.norm(out[..., 3:], axis=-1), 1.0)


def test_fk_torch_equals_numpy(panda):
    q = panda.sample(64, 2)
    out_t = panda.fk(torch.as_tensor(q, dtype=torch.float32))
    assert torch.is_tensor(out_t) and out_t.dtype == torch.float64
    assert np.allclose(out_t.numpy(), panda.fk(q.astype(np.float32)), atol=1e-12)


def test_panda_bodies_and_allowed_pairs(panda):
    assert panda.dof == 7 and len(panda.bodies) == 8
    assert panda.body_names[-1] == "tool"
    assert set(panda.bodies[-1].links) == {"panda_hand", "panda_leftfinger", "panda_rightfinger"}
    assert panda.fixed_joint_values["panda_finger_joint1"] == pytest.approx(0.065)
    assert panda.fixed_joint_values["panda_finger_joint2"] == pytest.approx(0.065)
    for pair in [("panda_hand", "panda_link7"), ("panda_leftfinger", "panda_rightfinger"), ("panda_link3", "panda_link4")]:
        assert frozenset(pair) in panda.allowed_pairs
    assert frozenset(("panda_link5", "panda_link7")) not in panda.allowed_pairs
    assert panda.base_links == ("panda_link0",)


def test_xarm7_has_eight_bodies_with_a_gripper(xarm7):
    assert xarm7.dof == 7 and len(xarm7.bodies) == 8
    assert "xarm_gripper_base_link" in xarm7.bodies[-1].links
    assert frozenset(("link7", "left_finger")) in xarm7.allowed_pairs  # rigidly attached


def test_unknown_robot_lists_builtins():
    with pytest.raises(UnknownRobotError, match="panda.*xarm7"):
        Robot.load("ur5")


def test_missing_xarm7_extra_names_the_extra(monkeypatch):
    def missing(name):
        raise builtin_robots.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(builtin_robots.metadata, "distribution", missing)
    with pytest.raises(builtin_robots.MissingExtraError, match=r"armfilter\[xarm7\]"):
        Robot.load("xarm7")


@pytest.mark.parametrize(
    "q, message",
    [
        (np.zeros((3, 6)), "shape"),
        (np.zeros((2, 3, 7)), "shape"),
        (np.array([[0, 0, 0, -1, 0, 1, np.nan]]), "non-finite.*panda_joint7"),
        (np.array([[0, 0, 0, -1, 0, 1, 3.5]]), "panda_joint7 = 3.5 is outside"),
        (np.array([["a"] * 7]), "numeric"),
    ],
)
def test_validate_rejects_bad_states(panda, q, message):
    with pytest.raises(InvalidStateError, match=message):
        panda.validate(q)


def test_from_urdf_reads_a_custom_arm(tmp_path):
    """A two-joint arm with primitive geometry: bodies, limits and FK against pybullet."""
    link = lambda name, geom: (f'<link name="{name}"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" '  # noqa: E731
                               f'iyy="1" iyz="0" izz="1"/></inertial><collision><origin xyz="0 0 0.1"/>'
                               f'<geometry>{geom}</geometry></collision></link>')
    joint = lambda name, parent, child, xyz, axis, kind="revolute": (  # noqa: E731
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="0.3 0 0.2"/><axis xyz="{axis}"/><limit lower="-2" upper="2.5" effort="1" velocity="1"/></joint>')
    urdf = (
        '<robot name="two">' + link("base", '<box size="0.2 0.2 0.1"/>') + link("a", '<cylinder radius="0.05" length="0.3"/>')
        + link("b", '<box size="0.05 0.05 0.3"/>') + link("grip", '<sphere radius="0.04"/>')
        + joint("j1", "base", "a", "0 0 0.1", "0 0 1") + joint("j2", "a", "b", "0 0 0.3", "0 1 1")
        + joint("g", "b", "grip", "0 0 0.3", "1 0 0", kind="prismatic") + "</robot>"
    )
    path = tmp_path / "two.urdf"
    path.write_text(urdf)
    robot = from_urdf(path, joint_values={"g": 0.02})
    assert robot.joint_names == ("j1", "j2")
    assert robot.body_names == ("a", "b", "tool")
    assert np.allclose(robot.upper, 2.5)
    assert np.allclose(robot.bodies[-1].extent, 0.08)
    q = robot.sample(40, 3)
    frames, refs = pybullet_poses(robot, q)
    assert np.abs(robot.fk(q, reference=False)[..., :3] - frames[..., :3]).max() < 1e-6
    assert same_rotation_error(robot.fk(q, reference=False)[..., 3:], frames[..., 3:]) < 1e-6
    assert np.abs(robot.fk(q)[..., :3] - refs).max() < 1e-6


def test_from_urdf_missing_file():
    with pytest.raises(FileNotFoundError, match="nowhere.urdf"):
        from_urdf("nowhere.urdf")


# ----------------------------------------------------------------- fingerprints: content, never paths
def copied_panda(tmp_path, edit_urdf=lambda text: text, edit_link5=False) -> Robot:
    """The built-in Panda built from a copy of its files in another folder, optionally edited."""
    import shutil

    import pybullet_data

    folder = tmp_path / "elsewhere" / "franka_panda"
    shutil.copytree(Path(pybullet_data.getDataPath()) / "franka_panda", folder)
    urdf = folder / "panda.urdf"
    urdf.write_text(edit_urdf(urdf.read_text()))
    if edit_link5:
        mesh = folder / "meshes" / "collision" / "link5.obj"
        lines = mesh.read_text().splitlines()
        first = next(i for i, line in enumerate(lines) if line.startswith("v "))
        x, y, z = map(float, lines[first].split()[1:4])
        lines[first] = f"v {x + 0.002} {y} {z}"
        mesh.write_text("\n".join(lines) + "\n")
    return from_urdf(urdf, name="panda", tip_link="panda_link7", joint_values={
        "panda_finger_joint1": builtin_robots.PANDA_FINGER_OPENING,
        "panda_finger_joint2": builtin_robots.PANDA_FINGER_OPENING})


def test_the_fingerprint_is_the_same_for_a_copy_of_the_files_elsewhere(panda, tmp_path):
    copy = copied_panda(tmp_path)
    assert copy.urdf_path != panda.urdf_path
    assert copy.fingerprint == panda.fingerprint
    assert copy.differences(panda.record) == []


def test_a_changed_mesh_or_limit_changes_the_fingerprint_and_is_named(panda, tmp_path):
    moved = copied_panda(tmp_path / "a", edit_link5=True)
    assert moved.fingerprint != panda.fingerprint
    assert moved.differences(panda.record) == ["collision geometry of panda_link5 differs"]
    limited = copied_panda(tmp_path / "b", lambda t: t.replace('lower="-2.9671" upper="2.9671" velocity="2.1750"',
                                                              'lower="-2.9" upper="2.9671" velocity="2.1750"', 1))
    assert limited.differences(panda.record) == ["limits of panda_joint1 differs"]


def test_a_model_for_another_geometry_is_refused_naming_the_part(panda, tmp_path):
    from armfilter.network import LayoutMismatchError, Prefilter

    with pytest.raises(LayoutMismatchError, match="collision geometry of panda_link5 differs"):
        Prefilter.load("panda", robot=copied_panda(tmp_path, edit_link5=True))


def test_xarm7_fingerprint_does_not_depend_on_the_install_folder(xarm7, tmp_path):
    """The reported bug: the composed xArm7 URDF holds absolute mesh paths of the installing
    machine; a copy of example-robot-data's xArm files in another folder is the same robot."""
    import shutil
    from importlib import metadata

    share = Path(metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share"))
    source = share / "example-robot-data" / "robots" / "xarm_description"
    other_share = tmp_path / "other" / "share"
    shutil.copytree(source, other_share / "example-robot-data" / "robots" / "xarm_description")
    composed = builtin_robots._compose_xarm7(other_share / "example-robot-data" / "robots" / "xarm_description"
                                             / "urdf" / "xarm7.urdf", other_share)
    assert str(other_share) in composed.read_text() and composed != xarm7.urdf_path
    assert from_urdf(composed, name="xarm7", tip_link="link7").fingerprint == xarm7.fingerprint
