"""pybullet, imported without its `pybullet build time: ...` banner (printed to the process's
stderr by the C extension on import), so a user's stderr carries only armfilter's messages; and
PybulletWorld, one DIRECT client holding a robot and a scene's obstacles."""
from __future__ import annotations

import os
import sys
import threading
from dataclasses import dataclass

from armfilter.exact.depth import FREE_DEPTH
from armfilter.robots.model import Robot
from armfilter.scenes.scene import Obstacle, Scene


def _import_quietly():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


pb = _import_quietly()


IDLE_CLIENTS = 4
"""Closed worlds' clients (robot loaded, no obstacles) kept per robot for the next PybulletWorld:
loading the Panda's URDF and meshes takes 110 ms of a new world's 140 ms (AMD EPYC), so a new
ExactChecker for a new scene costs a scene switch instead."""
_idle: dict[tuple, list[_Client]] = {}
_idle_lock = threading.Lock()


@dataclass
class _Client:
    """A pybullet DIRECT client with one robot loaded (fixed base, held joints set)."""

    client: int
    robot_id: int
    link_index: dict[str, int]
    arm_joints: list[int]


class PybulletWorld:
    """A pybullet DIRECT client holding one robot (fixed base) and a scene's obstacles. `close`
    removes the obstacles and keeps the client for the next world of the same robot
    (IDLE_CLIENTS), or disconnects it."""

    def __init__(self, robot: Robot, scene: Scene, contact_threshold: float = -FREE_DEPTH):
        self.robot = robot
        self._key = (robot.fingerprint, str(robot.urdf_path), contact_threshold)
        with _idle_lock:
            idle = _idle.get(self._key)
            loaded = idle.pop() if idle else None
        self._loaded = loaded or self._load(robot, contact_threshold)
        self.client, self.robot_id = self._loaded.client, self._loaded.robot_id
        self.link_index, self.arm_joints = self._loaded.link_index, self._loaded.arm_joints
        self.scene, self._made = Scene(()), {}
        if loaded is None:  # a kept client has its robot's allowed pairs filtered already
            self._filter_pairs(robot.allowed_pairs, enable=False)
        self.set_scene(scene)

    @staticmethod
    def _load(robot: Robot, contact_threshold: float) -> _Client:
        cid = pb.connect(pb.DIRECT)
        pb.setPhysicsEngineParameter(contactBreakingThreshold=contact_threshold, physicsClientId=cid)
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        robot_id = pb.loadURDF(str(robot.urdf_path), useFixedBase=True, flags=flags, physicsClientId=cid)
        link_index = {pb.getBodyInfo(robot_id, physicsClientId=cid)[0].decode(): -1}
        joint_index = {}
        for j in range(pb.getNumJoints(robot_id, physicsClientId=cid)):
            info = pb.getJointInfo(robot_id, j, physicsClientId=cid)
            joint_index[info[1].decode()] = j
            link_index[info[12].decode()] = j
        for name, value in robot.fixed_joint_values.items():
            pb.resetJointState(robot_id, joint_index[name], value, physicsClientId=cid)
        return _Client(cid, robot_id, link_index, [joint_index[name] for name in robot.joint_names])

    def set_scene(self, scene: Scene) -> None:
        """Replace the obstacles and the scene's allowed pairs; the robot stays loaded. An
        obstacle's pybullet body is made when it is first asked for (obstacle_id): most queries
        in a new scene measure few obstacles or none, and making a body costs ~0.3 ms."""
        cid = self.client
        for oid in self._made.values():  # their filters go with them
            pb.removeBody(oid, physicsClientId=cid)
        old, self._made = self.scene.allowed_pairs, {}
        # only the link pairs whose filter changes (MotionBenchMaker scenes share one matrix)
        self._filter_pairs(old - scene.allowed_pairs - self.robot.allowed_pairs, enable=True)
        self.scene = scene
        self._filter_pairs(scene.allowed_pairs - old, enable=False)

    def obstacle_id(self, m: int) -> int:
        """The pybullet body of the scene's obstacle m (made now if it was not yet)."""
        oid = self._made.get(m)
        if oid is None:
            obstacle = self.scene.obstacles[m]
            oid = self._made[m] = self._add_obstacle(obstacle)
            if obstacle.name:
                self._filter_pairs([p for p in self.scene.allowed_pairs if obstacle.name in p], enable=False)
        return oid

    @property
    def obstacle_ids(self) -> list[int]:
        """The pybullet bodies of all the scene's obstacles, in its order."""
        return [self.obstacle_id(m) for m in range(len(self.scene.obstacles))]

    def _filter_pairs(self, pairs, enable: bool) -> None:
        named = {name: (self.robot_id, idx) for name, idx in self.link_index.items()}
        named.update({self.scene.obstacles[m].name: (oid, -1) for m, oid in self._made.items()
                      if self.scene.obstacles[m].name})
        for pair in pairs:
            a, b = sorted(pair)
            if a in named and b in named:
                pb.setCollisionFilterPair(named[a][0], named[b][0], named[a][1], named[b][1],
                                          enableCollision=int(enable), physicsClientId=self.client)

    def _add_obstacle(self, ob: Obstacle) -> int:
        cid = self.client
        if ob.kind == "box":
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in ob.size], physicsClientId=cid)
        elif ob.kind == "sphere":
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=ob.size[0], physicsClientId=cid)
        else:
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=ob.size[0], height=ob.size[1], physicsClientId=cid)
        return pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, basePosition=ob.position,
                                  baseOrientation=ob.orientation, physicsClientId=cid)

    def set_state(self, q) -> None:
        pb.resetJointStatesMultiDof(self.robot_id, self.arm_joints, [[v] for v in q], physicsClientId=self.client)

    def close(self) -> None:
        loaded, self._loaded = getattr(self, "_loaded", None), None
        alive = loaded is not None and pb.isConnected(loaded.client)
        if alive:
            self.set_scene(Scene(()))  # the robot alone, its own allowed pairs still filtered
        self.client = None
        if not alive:
            return
        with _idle_lock:
            idle = _idle.setdefault(self._key, [])
            if len(idle) < IDLE_CLIENTS:
                idle.append(loaded)
                return
        pb.disconnect(loaded.client)

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may already be gone
            pass
