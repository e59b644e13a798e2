"""Searches compiled whole, over the exact checker's bounds (no Python between states)."""
from armfilter.planning.rrt_connect import ConnectSearch

__all__ = ["ConnectSearch"]
