"""pybullet, imported without its `pybullet build time: ...` banner (printed to the process's
stderr by the C extension on import), so a user's stderr carries only armfilter's messages; and
PybulletWorld, one DIRECT client holding a robot and a scene's obstacles."""
from __future__ import annotations

import os
import sys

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


class PybulletWorld:
    """A pybullet DIRECT client holding one robot (fixed base) and a scene's obstacles."""

    def __init__(self, robot: Robot, scene: Scene, contact_threshold: float = -FREE_DEPTH):
        self.robot = robot
        self.client = pb.connect(pb.DIRECT)
        cid = self.client
        pb.setPhysicsEngineParameter(contactBreakingThreshold=contact_threshold, physicsClientId=cid)
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        self.robot_id = pb.loadURDF(str(robot.urdf_path), useFixedBase=True, flags=flags, physicsClientId=cid)
        self.link_index = {pb.getBodyInfo(self.robot_id, physicsClientId=cid)[0].decode(): -1}
        joint_index = {}
        for j in range(pb.getNumJoints(self.robot_id, physicsClientId=cid)):
            info = pb.getJointInfo(self.robot_id, j, physicsClientId=cid)
            joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        self.arm_joints = [joint_index[name] for name in robot.joint_names]
        for name, value in robot.fixed_joint_values.items():
            pb.resetJointState(self.robot_id, joint_index[name], value, physicsClientId=cid)
        self.scene, self.obstacle_ids = Scene(()), []
        self._filter_pairs(robot.allowed_pairs, enable=False)
        self.set_scene(scene)

    def set_scene(self, scene: Scene) -> None:
        """Replace the obstacles and the scene's allowed pairs; the robot stays loaded."""
        cid = self.client
        self._filter_pairs(self.scene.allowed_pairs - self.robot.allowed_pairs, enable=True)
        for oid in self.obstacle_ids:
            pb.removeBody(oid, physicsClientId=cid)
        self.scene = scene
        self.obstacle_ids = [self._add_obstacle(o) for o in scene.obstacles]
        self._filter_pairs(scene.allowed_pairs, enable=False)

    def _filter_pairs(self, pairs, enable: bool) -> None:
        named = {name: (self.robot_id, idx) for name, idx in self.link_index.items()}
        named.update({o.name: (oid, -1) for o, oid in zip(self.scene.obstacles, self.obstacle_ids) if o.name})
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
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may already be gone
            pass
