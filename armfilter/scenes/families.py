"""Structured scene families for training data, beside the paper's random scenes: shelves with
compartments, tables with objects on and under them, open bins. Each is drawn from a seed with
randomised dimensions, pose and clutter, placed in front of the robot at a random bearing, and
never intersects the base keep-out box. These are our own generators, made to resemble the
structures a planner meets (MotionBenchMaker's families are the evaluation set, never drawn
from here).

    scene = family_scene("shelf", seed)          # or "table", "bin", "paper" (Scene.random)
    FAMILIES                                      # the names
"""
from __future__ import annotations

import math

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.scenes.scene import BASE_KEEP_OUT, Obstacle, Scene, obstacle_overlaps_box


def _yaw(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


class _Frame:
    """A structure's own frame: x towards the robot's side away from the base, yaw about z."""

    def __init__(self, centre_xy, yaw: float):
        self.c, self.yaw = np.asarray(centre_xy, dtype=np.float64), float(yaw)
        self.cos, self.sin = math.cos(yaw), math.sin(yaw)

    def box(self, size, local_xyz, name: str, yaw: float = 0.0) -> Obstacle:
        x, y, z = local_xyz
        wx = self.c[0] + self.cos * x - self.sin * y
        wy = self.c[1] + self.sin * x + self.cos * y
        return Obstacle("box", tuple(float(s) for s in size), (wx, wy, float(z)), _yaw(self.yaw + yaw), name)

    def cylinder(self, radius: float, height: float, local_xyz, name: str) -> Obstacle:
        x, y, z = local_xyz
        return Obstacle("cylinder", (float(radius), float(height)),
                        (self.c[0] + self.cos * x - self.sin * y, self.c[1] + self.sin * x + self.cos * y, float(z)),
                        name=name)


def _frame(rng, near: float, far: float) -> _Frame:
    """A structure centred `near`..`far` metres from the base at a random bearing, facing it."""
    bearing = rng.uniform(-math.pi, math.pi)
    distance = rng.uniform(near, far)
    return _Frame((distance * math.cos(bearing), distance * math.sin(bearing)), bearing)


def _clutter(rng, frame: _Frame, n: int, x_range, y_range, z_surface: float, prefix: str) -> list[Obstacle]:
    """n small boxes and cylinders standing on a surface at height z_surface."""
    out = []
    for i in range(n):
        x, y = rng.uniform(*x_range), rng.uniform(*y_range)
        if rng.random() < 0.5:
            size = rng.uniform(0.03, 0.12, 3)
            out.append(frame.box(size, (x, y, z_surface + size[2] / 2), f"{prefix}{i}", rng.uniform(0, math.pi)))
        else:
            radius, height = rng.uniform(0.015, 0.05), rng.uniform(0.05, 0.2)
            out.append(frame.cylinder(radius, height, (x, y, z_surface + height / 2), f"{prefix}{i}"))
    return out


def shelf(rng) -> list[Obstacle]:
    """A bookshelf: back, two sides, 2-4 boards (so 1-3 compartments plus the top), objects on the boards."""
    frame = _frame(rng, 0.55, 0.95)
    width, depth, thick = rng.uniform(0.5, 1.1), rng.uniform(0.25, 0.45), rng.uniform(0.015, 0.04)
    base, height = rng.uniform(0.0, 0.3), rng.uniform(0.7, 1.4)
    back = depth / 2
    parts = [frame.box((thick, width, height), (back, 0.0, base + height / 2), "shelf_back")]
    for side, name in ((-1, "shelf_left"), (1, "shelf_right")):
        parts.append(frame.box((depth, thick, height), (0.0, side * width / 2, base + height / 2), name))
    boards = np.sort(rng.uniform(base, base + height, int(rng.integers(2, 5))))
    for i, z in enumerate(np.concatenate([boards, [base + height]])):
        parts.append(frame.box((depth, width, thick), (0.0, 0.0, z), f"shelf_board{i}"))
        if z < base + height - 0.1:
            parts += _clutter(rng, frame, int(rng.integers(0, 3)), (-depth / 3, depth / 3),
                              (-width / 2.5, width / 2.5), z + thick / 2, f"shelf_item{i}_")
    return parts


def table(rng) -> list[Obstacle]:
    """A table (top and four legs) with objects on it and under it."""
    frame = _frame(rng, 0.45, 0.9)
    length, width, thick = rng.uniform(0.5, 1.2), rng.uniform(0.4, 0.9), rng.uniform(0.02, 0.06)
    height = rng.uniform(0.2, 0.9)
    parts = [frame.box((width, length, thick), (0.0, 0.0, height - thick / 2), "table_top")]
    leg = rng.uniform(0.03, 0.07)
    for i, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
        parts.append(frame.box((leg, leg, height - thick), (sx * (width / 2 - leg), sy * (length / 2 - leg),
                                                            (height - thick) / 2), f"table_leg{i}"))
    parts += _clutter(rng, frame, int(rng.integers(1, 6)), (-width / 2.5, width / 2.5), (-length / 2.5, length / 2.5),
                      height, "table_item")
    if height > 0.35:
        parts += _clutter(rng, frame, int(rng.integers(0, 3)), (-width / 3, width / 3), (-length / 3, length / 3),
                          0.0, "under_item")
    return parts


def open_bin(rng) -> list[Obstacle]:
    """An open box (bottom and four walls) on a stand, with objects inside."""
    frame = _frame(rng, 0.45, 0.85)
    length, width, depth = rng.uniform(0.3, 0.7), rng.uniform(0.25, 0.6), rng.uniform(0.1, 0.35)
    thick, floor = rng.uniform(0.01, 0.03), rng.uniform(0.0, 0.6)
    parts = [frame.box((width, length, thick), (0.0, 0.0, floor + thick / 2), "bin_bottom")]
    if floor > 0.05:
        parts.append(frame.box((width * 0.8, length * 0.8, floor), (0.0, 0.0, floor / 2), "bin_stand"))
    for i, (size, xy) in enumerate((((thick, length, depth), (-width / 2, 0.0)), ((thick, length, depth), (width / 2, 0.0)),
                                    ((width, thick, depth), (0.0, -length / 2)), ((width, thick, depth), (0.0, length / 2)))):
        parts.append(frame.box(size, (xy[0], xy[1], floor + depth / 2), f"bin_wall{i}"))
    parts += _clutter(rng, frame, int(rng.integers(1, 5)), (-width / 3, width / 3), (-length / 3, length / 3),
                      floor + thick, "bin_item")
    return parts


_STRUCTURES = {"shelf": shelf, "table": table, "bin": open_bin}
FAMILIES = ("paper",) + tuple(_STRUCTURES)
"""Scene families: "paper" is the paper's generator (Scene.random), the rest are structures."""


def family_scene(family: str, seed: int) -> Scene:
    """A scene of `family`, deterministic in `seed`; a structure that would intersect the base
    keep-out box is drawn again."""
    if family not in FAMILIES:
        raise ArmfilterError(f"scene family must be one of {FAMILIES}, got {family!r}")
    if family == "paper":
        return Scene.random(seed)
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    for _ in range(100):
        parts = _STRUCTURES[family](rng)
        if not any(obstacle_overlaps_box(o, *BASE_KEEP_OUT) for o in parts):
            return Scene(tuple(parts), name=f"{family}-{seed}")
    raise ArmfilterError(f"could not place a {family} outside the base keep-out box")


def parse_mix(text: str) -> tuple[tuple[str, float], ...]:
    """'paper=0.5,shelf=0.3,table=0.2' -> (("paper", 0.5), ...), weights normalised to sum 1."""
    pairs = []
    for part in text.split(","):
        name, _, weight = part.partition("=")
        name = name.strip()
        try:
            value = float(weight) if weight else 1.0
        except ValueError:
            raise ArmfilterError(f"scene mix {text!r}: weight of {name!r} is not a number: {weight!r}") from None
        if name not in FAMILIES:
            raise ArmfilterError(f"scene mix {text!r}: {name!r} is not one of {FAMILIES}")
        if not value > 0:
            raise ArmfilterError(f"scene mix {text!r}: weight of {name!r} must be positive, got {value}")
        pairs.append((name, value))
    names = [n for n, _ in pairs]
    if len(set(names)) != len(names):
        raise ArmfilterError(f"scene mix {text!r} names a family twice")
    total = sum(w for _, w in pairs)
    return tuple((n, w / total) for n, w in pairs)


def family_of_shard(mix: tuple[tuple[str, float], ...], seed: int, k: int) -> str:
    """The family shard k draws from (deterministic in seed and k)."""
    if len(mix) == 1:
        return mix[0][0]
    u = np.random.default_rng([seed, k, 2]).random()
    edges = np.cumsum([w for _, w in mix])
    return mix[int(min(np.searchsorted(edges, u, side="right"), len(mix) - 1))][0]
