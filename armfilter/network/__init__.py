"""The network: voxel grid, 1854-value features, the depth network (KAN or MLP head), its compiled
fast path, checkpoints, and the Prefilter that planners use."""
from armfilter.network.checkpoint import CheckpointError
from armfilter.network.features import FeatureBuilder, FeatureLayout, LayoutMismatchError
from armfilter.network.model import CollisionDepthNet, NetConfig
from armfilter.network.prefilter import Prefilter
from armfilter.network.voxels import VoxelGrid

__all__ = ["CheckpointError", "CollisionDepthNet", "FeatureBuilder", "FeatureLayout", "LayoutMismatchError",
           "NetConfig", "Prefilter", "VoxelGrid"]
