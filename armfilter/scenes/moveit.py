"""Readers for MoveIt planning-scene and motion-plan-request YAML (as MotionBenchMaker writes)."""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from armfilter.scenes.scene import Obstacle, Scene, SceneFormatError

_PRIMITIVES = {"box": "box", "sphere": "sphere", "cylinder": "cylinder"}


@dataclass(frozen=True)
class MotionRequest:
    """Start and goal joint values of a request, ordered as the robot's arm joints."""

    start: np.ndarray
    goal: np.ndarray
    start_other: dict[str, float]
    """Values the start state gives to joints that are not arm joints (e.g. fingers)."""
    velocity_scale: float = 1.0
    """max_velocity_scaling_factor in (0, 1] (MoveIt: absent or 0 means 1)."""
    acceleration_scale: float = 1.0
    """max_acceleration_scaling_factor in (0, 1] (as velocity_scale)."""


class _UntaggedLoader(getattr(yaml, "CBaseLoader", yaml.BaseLoader)):
    """PyYAML's base loader (in C where PyYAML was built with libyaml) whose resolver gives every
    untagged node its kind's default tag at once: what the base resolver, which has no implicit
    types, answers too, after walking its (empty) path resolvers per node in Python (a fifth of a
    MotionBenchMaker scene's read)."""

    _DEFAULT_TAGS = {yaml.ScalarNode: yaml.resolver.BaseResolver.DEFAULT_SCALAR_TAG,
                     yaml.SequenceNode: yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG,
                     yaml.MappingNode: yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG}

    def resolve(self, kind, value, implicit):
        return self._DEFAULT_TAGS[kind]

    def descend_resolver(self, current_node, current_index):
        pass

    def ascend_resolver(self):
        pass


LOADER = _UntaggedLoader
"""The base loader: every scalar comes back a string, and the readers convert and check the
fields they use (_number, _flag), so a value of the wrong kind is an error naming its field (the
safe loader took any string as a true entry of the allowed-collision matrix). The same scenes as
the safe loader's (tested), read faster: the document composed in C, its nodes made plain here
(_plain), MotionBenchMaker box / bookshelf_tall scene 1 1.63 / 2.60 -> 1.01 / 1.54 ms, a request
0.54 -> 0.29 ms (2-core EPYC; the pure-Python safe loader took 22 ms a scene); with the resolver
cut short, MBM 1-25's scene and request 1.61 -> ~1.3 ms."""

_FLAGS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False}
"""YAML 1.1's booleans, by their lower-case spelling."""

_NULLS = ("", "~", "null", "Null", "NULL")
"""YAML's spellings of an empty value, as the base loader hands them over."""


def _number(value, path: Path, where: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise SceneFormatError(f"{path}: {where} must be a number, got {value!r}") from None


def _flag(value, path: Path, where: str) -> bool:
    flag = _FLAGS.get(value.lower()) if isinstance(value, str) else None
    if flag is None:
        raise SceneFormatError(f"{path}: {where} must be true or false, got {value!r}")
    return flag


def _items(value) -> list:
    """A list field, [] where the file leaves it empty or null."""
    return [] if value is None or (isinstance(value, str) and value in _NULLS) else value


def _plain(node):
    """A composed YAML node as plain Python: strings, lists and dicts (what the base loader's
    constructor makes, in a third of its time)."""
    if isinstance(node, yaml.ScalarNode):
        return node.value
    if isinstance(node, yaml.SequenceNode):
        return [_plain(item) for item in node.value]
    return {_plain(key): _plain(value) for key, value in node.value}


def _load_yaml(path: Path) -> dict:
    try:
        node = yaml.compose(path.read_text(), Loader=LOADER)
        data = None if node is None else _plain(node)
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError, TypeError) as e:
        raise SceneFormatError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise SceneFormatError(f"{path}: expected a mapping at the top level")
    return data


def _get(data, keys: list, path: Path, where: str):
    for k in keys:
        if not isinstance(data, (dict, list)) or (isinstance(data, dict) and k not in data) or (
            isinstance(data, list) and not (isinstance(k, int) and k < len(data))
        ):
            raise SceneFormatError(f"{path}: missing field {where}")
        data = data[k]
    return data


def _primitive(kind: str, dims, path: Path, where: str) -> tuple[float, ...]:
    values = None
    if isinstance(dims, list):
        try:
            values = [float(d) for d in dims]
        except (TypeError, ValueError):
            pass
    if values is None:
        raise SceneFormatError(f"{path}: {where}.dimensions must be numbers, got {dims!r}")
    dims = values
    expected = {"box": 3, "sphere": 1, "cylinder": 2}[kind]
    if len(dims) < expected:
        raise SceneFormatError(f"{path}: {where}.dimensions needs {expected} values for a {kind}, got {dims}")
    if kind == "cylinder":  # MoveIt: [height, radius]; ours: (radius, height)
        return (dims[1], dims[0])
    return tuple(dims[:expected])


def _as_format_errors(what: str):
    """Turn what a malformed file makes the reader trip over (a list where a mapping belongs, a
    string where numbers do) into a SceneFormatError naming the file; our own messages pass."""
    def wrap(read):
        @functools.wraps(read)
        def reader(path, *args):
            try:
                return read(Path(path), *args)
            except SceneFormatError:
                raise
            except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
                raise SceneFormatError(f"{path}: malformed {what} ({type(e).__name__}: {e})") from None
        return reader
    return wrap


@_as_format_errors("MoveIt planning scene")
def read_scene(path: Path) -> Scene:
    data = _load_yaml(path)
    objects = _get(data, ["world", "collision_objects"], path, "world.collision_objects")
    obstacles = []
    for i, obj in enumerate(_items(objects)):
        where = f"world.collision_objects[{i}]"
        name = str(obj.get("id", f"object{i}")) if isinstance(obj, dict) else f"object{i}"
        if not isinstance(obj, dict):
            raise SceneFormatError(f"{path}: {where} must be a mapping")
        if obj.get("meshes"):
            raise SceneFormatError(f"{path}: {where} ({name}) has meshes; only primitives are supported")
        if "pose" in obj:
            raise SceneFormatError(f"{path}: {where} ({name}) has an object pose; only primitive_poses are supported")
        prims, poses = _items(obj.get("primitives")), _items(obj.get("primitive_poses"))
        if len(prims) != len(poses):
            raise SceneFormatError(f"{path}: {where} ({name}) has {len(prims)} primitives but {len(poses)} poses")
        for k, (prim, pose) in enumerate(zip(prims, poses)):
            pw = f"{where}.primitives[{k}]"
            kind = _PRIMITIVES.get(str(_get(prim, ["type"], path, pw + ".type")).lower())
            if kind is None:
                raise SceneFormatError(f"{path}: {pw}.type {prim['type']!r} is not box, sphere or cylinder")
            size = _primitive(kind, _get(prim, ["dimensions"], path, pw + ".dimensions"), path, pw)
            at = f"{where}.primitive_poses[{k}]"
            position = _vector(_get(pose, ["position"], path, at + ".position"), "xyz", path, at + ".position")
            orientation = _vector(_get(pose, ["orientation"], path, at + ".orientation"), "xyzw", path,
                                  at + ".orientation")
            label = name if len(prims) == 1 else f"{name}/{k}"
            try:
                obstacles.append(Obstacle(kind, size, position, orientation, label))
            except SceneFormatError as e:
                raise SceneFormatError(f"{path}: {where}: {e}") from None
    pairs = _read_acm(data.get("allowed_collision_matrix"), path)
    return Scene(tuple(obstacles), allowed_pairs=pairs, name=path.stem)


def _vector(v, axes: str, path: Path, where: str) -> tuple[float, ...]:
    """A position or quaternion, as a list or a mapping of its axes (x, y, z[, w]), as floats."""
    values = [v[k] for k in axes] if isinstance(v, dict) else v
    if not isinstance(values, list):
        raise SceneFormatError(f"{path}: {where} must be a list of {len(axes)} numbers, got {v!r}")
    return tuple(_number(x, path, where) for x in values)


def _read_acm(acm, path: Path) -> frozenset:
    if not _items(acm):
        return frozenset()
    names = _get(acm, ["entry_names"], path, "allowed_collision_matrix.entry_names")
    values = _get(acm, ["entry_values"], path, "allowed_collision_matrix.entry_values")
    if len(values) != len(names) or any(len(row) != len(names) for row in values):
        raise SceneFormatError(f"{path}: allowed_collision_matrix.entry_values must be {len(names)} x {len(names)}")
    where = "allowed_collision_matrix.entry_values"
    return frozenset(
        frozenset((names[i], names[j]))
        for i in range(len(names)) for j in range(i + 1, len(names)) if _flag(values[i][j], path, f"{where}[{i}][{j}]")
    )


@_as_format_errors("MoveIt motion plan request")
def read_request(path: Path, joint_names: tuple[str, ...]) -> MotionRequest:
    """Start (start_state.joint_state) and goal (goal_constraints[0].joint_constraints) values."""
    data = _load_yaml(path)
    names = _get(data, ["start_state", "joint_state", "name"], path, "start_state.joint_state.name")
    positions = _get(data, ["start_state", "joint_state", "position"], path, "start_state.joint_state.position")
    if len(names) != len(positions):
        raise SceneFormatError(f"{path}: start_state.joint_state has {len(names)} names but {len(positions)} positions")
    start_map = {str(n): _number(p, path, "start_state.joint_state.position") for n, p in zip(names, positions)}
    constraints = _get(data, ["goal_constraints", 0, "joint_constraints"], path, "goal_constraints[0].joint_constraints")
    goal_map = {}
    for i, c in enumerate(constraints):
        where = f"goal_constraints[0].joint_constraints[{i}]"
        goal_map[str(_get(c, ["joint_name"], path, where + ".joint_name"))] = _number(
            _get(c, ["position"], path, where + ".position"), path, where + ".position")
    for label, values in (("start_state.joint_state", start_map), ("goal_constraints[0].joint_constraints", goal_map)):
        missing = [j for j in joint_names if j not in values]
        if missing:
            raise SceneFormatError(f"{path}: {label} lacks joints {missing}")
    scales = {}
    for key in ("max_velocity_scaling_factor", "max_acceleration_scaling_factor"):
        value = _number(data[key], path, key) if isinstance(data, dict) and key in data else 0.0
        if not 0 <= value <= 1:
            raise SceneFormatError(f"{path}: {key} must be in [0, 1] (0: MoveIt's default, 1), got {value!r}")
        scales[key] = value or 1.0
    return MotionRequest(
        start=np.array([start_map[j] for j in joint_names]),
        goal=np.array([goal_map[j] for j in joint_names]),
        start_other={k: v for k, v in start_map.items() if k not in joint_names},
        velocity_scale=scales["max_velocity_scaling_factor"],
        acceleration_scale=scales["max_acceleration_scaling_factor"],
    )
