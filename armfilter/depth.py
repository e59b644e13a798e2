"""The depth convention that labels, voxel values and the exact checker share."""

FREE_DEPTH = -0.01
"""The depth of a body that is at least 1 cm away from everything."""

DEFAULT_CLEARANCE = -FREE_DEPTH
"""The voxel values' default floor (VoxelGrid): probe depths below -0.01 m read -0.01, as the labels."""
