"""Scenes: primitive obstacles in the robot's base frame, their JSON files, the paper's random
generator and the structured families, and MoveIt planning-scene YAML (read above Scene)."""
from armfilter.scenes.cloud import POINT_RADIUS, CloudError, DepthView, PointCloud, read_depth_image
from armfilter.scenes.depth import depth_clouds, unknown_space
from armfilter.scenes.moveit import MotionRequest, read_request, read_scene
from armfilter.scenes.scene import Obstacle, Scene, SceneFormatError

__all__ = ["DepthView", "depth_clouds", "unknown_space", "POINT_RADIUS", "CloudError", "PointCloud", "read_depth_image", "MotionRequest", "Obstacle", "Scene", "SceneFormatError", "read_request", "read_scene"]
