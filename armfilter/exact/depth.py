"""The depth convention that labels, voxel values and the exact checker share."""
from armfilter.errors import ArmfilterError

FREE_DEPTH = -0.01
"""The depth of a body that is at least 1 cm away from everything."""

DEFAULT_CLEARANCE = -FREE_DEPTH
"""The voxel values' default floor (VoxelGrid): probe depths below -0.01 m read -0.01, as the labels."""


def checked_clearance(clearance: float) -> float:
    """`clearance` as a float; ArmfilterError unless it is a distance in (0, 1] metres."""
    if not 0 < clearance <= 1:
        raise ArmfilterError(f"clearance must be in (0, 1] metres, got {clearance}")
    return float(clearance)
