"""Scenes: primitive obstacles in the robot's base frame, their JSON files, the paper's random
generator and the structured families, and MoveIt planning-scene YAML (read above Scene)."""
from armfilter.scenes.moveit import MotionRequest, read_request, read_scene
from armfilter.scenes.scene import Obstacle, Scene, SceneFormatError

__all__ = ["MotionRequest", "Obstacle", "Scene", "SceneFormatError", "read_request", "read_scene"]
