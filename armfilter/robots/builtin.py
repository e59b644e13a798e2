"""The built-in robots: the Franka Panda and the KUKA LBR iiwa (pybullet_data, so every install
has them) and the xArm7 (example-robot-data)."""
from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

import numpy as np
import pybullet_data

from armfilter.errors import ArmfilterError
from armfilter.robots.model import BUILTIN_ROBOTS, Robot
from armfilter.robots.urdf import from_urdf
from armfilter.util.io import cache_dir, write_atomic

PANDA_FINGER_OPENING = 0.065
"""Each finger joint's value, as in MotionBenchMaker's Panda problems (past the URDF's 0.04)."""


class MissingExtraError(ArmfilterError, ImportError):
    """A built-in robot whose model ships in an optional extra that is not installed."""


PANDA_ACCELERATION = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
"""rad/s^2: Franka's published joint acceleration limits (FCI documentation, "Robot and interface
specifications"); its velocity limits are the URDF's (2.175 rad/s, 2.61 for joints 5-7)."""
PANDA_JERK = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
"""rad/s^3: Franka's published joint jerk limits (the same page)."""
IIWA_VELOCITY = (1.483, 1.483, 1.745, 1.309, 2.269, 2.356, 2.356)
"""rad/s: the LBR iiwa 14 R820's rated joint speeds (85, 85, 100, 75, 130, 135, 135 deg/s, KUKA's
data sheet); pybullet_data's URDF says 10 rad/s for every joint, a placeholder."""
IIWA_ACCELERATION = (5.0,) * 7
"""rad/s^2: KUKA publishes no joint acceleration limits; a conservative default of ours (a
rest-to-rest motion of 1 rad takes ~0.9 s), to be replaced by the cell's own."""
IIWA_JERK = (50.0,) * 7
"""rad/s^3: as IIWA_ACCELERATION, ours."""
XARM7_ACCELERATION = (10.0,) * 7
"""rad/s^2: a conservative default of ours for the xArm7 (its velocity limit, 3.14 rad/s, is the
URDF's and UFACTORY's rated 180 deg/s); set the controller's own."""
XARM7_JERK = (100.0,) * 7
"""rad/s^3: as XARM7_ACCELERATION, ours."""


def _with_timing(robot: Robot, acceleration, jerk, sources: dict, velocity=None) -> Robot:
    if velocity is not None:
        robot.velocity_limits = np.array(velocity, dtype=np.float64)
    robot.acceleration_limits = np.array(acceleration, dtype=np.float64)
    robot.jerk_limits = np.array(jerk, dtype=np.float64)
    robot.limit_sources = dict(sources)
    return robot


PANDA_LOWER = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
PANDA_UPPER = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
"""rad: Franka's published joint position limits (FCI documentation, "Robot and interface
specifications"), the range the built-in Panda plans in. pybullet_data's URDF is wider (joint 1
+-2.9671, joint 4 up to 0): a goal with joint 4 = 0 passed and the real arm would refuse the
trajectory. The robot's identity keeps the URDF's limits: the shipped model was trained on states
within them, a superset of these, and sees states, not limits (docs/design.md)."""


def panda() -> Robot:
    robot = _panda()
    lower, upper = np.array(PANDA_LOWER), np.array(PANDA_UPPER)
    assert (lower >= robot.lower).all() and (upper <= robot.upper).all(), "Franka's limits lie inside the URDF's"
    robot.lower, robot.upper = lower, upper
    return _with_timing(robot, PANDA_ACCELERATION, PANDA_JERK, {
        "position": "Franka's published limits (inside the URDF's, which the robot's identity keeps)",
        "velocity": "URDF (= Franka's published limits)", "acceleration": "Franka's published limits",
        "jerk": "Franka's published limits"})


def _panda() -> Robot:
    urdf = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    return from_urdf(
        urdf,
        name="panda",
        tip_link="panda_link7",
        joint_values={"panda_finger_joint1": PANDA_FINGER_OPENING, "panda_finger_joint2": PANDA_FINGER_OPENING},
        # The hand, both fingers and panda_link7 are rigidly attached (the fingers are held),
        # so the pairs among them that touch by design are allowed automatically.
    )


def kuka_iiwa() -> Robot:
    """pybullet_data's KUKA LBR iiwa 14 (kuka_iiwa/model.urdf): 7 joints, 7 bodies, no tool."""
    robot = from_urdf(Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf", name="kuka_iiwa")
    return _with_timing(robot, IIWA_ACCELERATION, IIWA_JERK, {
        "velocity": "KUKA's rated joint speeds (the URDF's 10 rad/s is a placeholder)",
        "acceleration": "armfilter's conservative default (KUKA publishes none)",
        "jerk": "armfilter's conservative default"}, velocity=IIWA_VELOCITY)


def xarm7() -> Robot:
    """The xArm7 of example-robot-data with pybullet_data's xArm gripper (open) as its tool."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise MissingExtraError(
            "the xarm7 robot needs the package example-robot-data: pip install 'armfilter[xarm7]'"
        ) from None
    share = Path(dist.locate_file("cmeel.prefix/share"))
    arm_urdf = share / "example-robot-data" / "robots" / "xarm_description" / "urdf" / "xarm7.urdf"
    if not arm_urdf.is_file():
        raise MissingExtraError(f"example-robot-data is installed but has no xArm7 at {arm_urdf}")
    robot = from_urdf(_compose_xarm7(arm_urdf, share), name="xarm7", tip_link="link7")
    return _with_timing(robot, XARM7_ACCELERATION, XARM7_JERK, {
        "velocity": "URDF (UFACTORY's rated 180 deg/s)", "acceleration": "armfilter's conservative default",
        "jerk": "armfilter's conservative default"})


def _compose_xarm7(arm_urdf: Path, share: Path) -> Path:
    """Write (once) a URDF of the arm plus gripper, with absolute mesh paths, to the cache."""
    gripper_dir = Path(pybullet_data.getDataPath()) / "xarm"
    arm = ET.parse(arm_urdf).getroot()
    gripper_src = ET.parse(gripper_dir / "xarm6_with_gripper.urdf").getroot()
    for mesh in arm.iter("mesh"):
        mesh.set("filename", mesh.get("filename").replace("package://", str(share) + "/"))

    gripper_links = _subtree_links(gripper_src, "xarm_gripper_base_link")
    for element in gripper_src:
        if element.tag == "link" and element.get("name") in gripper_links:
            for mesh in element.iter("mesh"):
                mesh.set("filename", mesh.get("filename").replace("package://", str(gripper_dir) + "/"))
            arm.append(element)
        elif element.tag == "joint" and element.find("child").get("link") in gripper_links:
            if element.get("name") == "gripper_fix":
                element.find("parent").set("link", "link7")
            else:
                # The gripper is held open (all its joints at 0): a rigid tool.
                element.set("type", "fixed")
                for tag in ("axis", "limit", "mimic"):
                    for child in element.findall(tag):
                        element.remove(child)
            arm.append(element)
    for link in arm.iter("link"):  # pybullet warns about links without inertia
        if link.find("inertial") is None:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "mass", value="0.001")
            ET.SubElement(inertial, "inertia", ixx="1e-6", ixy="0", ixz="0", iyy="1e-6", iyz="0", izz="1e-6")
    text = ET.tostring(arm, encoding="unicode")
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    out = cache_dir() / f"xarm7_with_gripper_{digest}.urdf"
    if not out.is_file():
        write_atomic(out, text.encode())
    return out


def _subtree_links(root: ET.Element, link: str) -> set[str]:
    children: dict[str, list[str]] = {}
    for joint in root.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            children.setdefault(parent.get("link"), []).append(child.get("link"))
    out, queue = set(), [link]
    while queue:
        current = queue.pop()
        out.add(current)
        queue.extend(children.get(current, []))
    return out


BUILTIN_ROBOTS.update(panda=panda, kuka_iiwa=kuka_iiwa, xarm7=xarm7)
