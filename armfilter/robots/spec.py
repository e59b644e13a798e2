"""RobotSpec: how a robot is built, as data: a built-in robot's name, or a URDF with the
options `from_urdf` takes. Command lines take one (`--robot` or `--urdf`), and what is made for a
robot records one, so another process can build the same robot again (its content fingerprint
says whether it did)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from armfilter.errors import ArmfilterError
from armfilter.robots.model import Robot
from armfilter.robots.urdf import from_urdf


@dataclass(frozen=True)
class RobotSpec:
    """builtin: a name Robot.load knows; or urdf: a URDF file, with tip_link (the last arm link;
    default: the child of the deepest revolute joint), joint_values ((joint, value) of the
    non-arm joints, e.g. fingers) and allowed_pairs ((link, link) pairs that touch by design)."""

    builtin: str | None = None
    urdf: str | None = None
    tip_link: str | None = None
    joint_values: tuple[tuple[str, float], ...] = ()
    allowed_pairs: tuple[tuple[str, str], ...] = ()

    def __post_init__(self):
        if (self.builtin is None) == (self.urdf is None):
            raise ArmfilterError("a robot is either a built-in robot's name or a URDF file, not both or neither")
        if self.builtin is not None and (self.tip_link or self.joint_values or self.allowed_pairs):
            raise ArmfilterError(f"the built-in robot {self.builtin!r} takes no tip link, joint values or allowed "
                                 f"pairs (those are options of a URDF)")
        for name, value in self.joint_values:
            if not (isinstance(name, str) and isinstance(value, (int, float)) and math.isfinite(value)):
                raise ArmfilterError(f"joint values must be (joint name, finite number) pairs, got {(name, value)!r}")
        for pair in self.allowed_pairs:
            if not (len(pair) == 2 and all(isinstance(p, str) and p for p in pair)):
                raise ArmfilterError(f"allowed pairs must be pairs of link names, got {pair!r}")

    @classmethod
    def parse(cls, robot: str | None = None, urdf: str | None = None, tip_link: str | None = None,
              joint_values: str | None = None, allowed_pairs: str | None = None) -> RobotSpec:
        """From command-line text: joint_values "joint=value,joint=value", allowed_pairs
        "link:link,link:link"."""
        values = []
        for item in filter(None, (joint_values or "").split(",")):
            name, sep, value = item.partition("=")
            try:
                values.append((name.strip(), float(value)))
            except ValueError:
                sep = ""
            if not sep or not name.strip():
                raise ArmfilterError(f"--joint-values: {item!r} is not joint=value")
        pairs = []
        for item in filter(None, (allowed_pairs or "").split(",")):
            a, sep, b = item.partition(":")
            if not sep or not a.strip() or not b.strip():
                raise ArmfilterError(f"--allowed-pairs: {item!r} is not link:link")
            pairs.append((a.strip(), b.strip()))
        if urdf is not None:
            robot = None
        return cls(builtin=robot, urdf=urdf, tip_link=tip_link, joint_values=tuple(values), allowed_pairs=tuple(pairs))

    def build(self) -> Robot:
        """The robot (UnknownRobotError, FileNotFoundError or the URDF parser's error naming what is wrong)."""
        if self.builtin is not None:
            return Robot.load(self.builtin)
        return from_urdf(Path(self.urdf), tip_link=self.tip_link, joint_values=dict(self.joint_values),
                         allowed_pairs=self.allowed_pairs)

    def to_dict(self) -> dict:
        return {"builtin": self.builtin, "urdf": self.urdf, "tip_link": self.tip_link,
                "joint_values": [list(v) for v in self.joint_values], "allowed_pairs": [list(p) for p in self.allowed_pairs]}

    @classmethod
    def from_dict(cls, data: dict) -> RobotSpec:
        return cls(builtin=data.get("builtin"), urdf=data.get("urdf"), tip_link=data.get("tip_link"),
                   joint_values=tuple((str(n), float(v)) for n, v in data.get("joint_values", ())),
                   allowed_pairs=tuple((str(a), str(b)) for a, b in data.get("allowed_pairs", ())))


def robot_for(record: dict, robot: Robot | None, what: str) -> Robot:
    """The robot a dataset's or model's `record` (Robot.record) was made for: `robot` when given,
    else built again from the record's source (a built-in's name for records made before sources
    were recorded). A URDF that is not where it was: an error naming it and what to do."""
    if robot is not None:
        return robot
    source = record.get("source") or {"builtin": record.get("name")}
    spec = RobotSpec.from_dict(source)
    if spec.urdf is not None and not Path(spec.urdf).is_file():
        raise ArmfilterError(f"{what} was made for the robot of {spec.urdf}, which is not there: pass that robot "
                             f"(its URDF moved: --urdf NEW_PATH, or robot=...)")
    return spec.build()
