"""The network modes' per-motion costs, measured once per machine and stored.

At the hand-over (SearchConfig.network_after motions) a network mode decides whether its network
phase starts by the two phases' seconds per motion on this machine: measured once (at
load_kernels, before any plan's clock; planners.setup.measure_network_costs), stored in
armfilter's cache folder under a key of the CPU, the core count, torch's version, the robot's
fingerprint (a model's cost is its architecture's, the same for any weights), and read back by every later process. The choice is then a
function of the stored numbers and of counted work, so a seeded run repeats its path and counts
on a machine (delete the file, or set $ARMFILTER_CACHE, to measure again).
"""
from __future__ import annotations

import json

from armfilter.util.io import cache_dir, write_json

COSTS_FILE = "network-costs.json"
COSTS_VERSION = 1
"""Bumped when what is measured changes: an older file's entries are measured again."""

_MEMORY: dict[str, dict] = {}


def cost_key(robot) -> str:
    import torch

    from armfilter.util.machine import this_machine

    machine = this_machine()
    return f"v{COSTS_VERSION}|{machine.cpu_model}|{machine.cores} cores|torch {torch.__version__}|{robot.fingerprint}"


def read_costs(key: str) -> dict | None:
    """The stored costs under `key` ({mode: {"exact_s_per_motion", "network_s_per_motion"}}), or None."""
    if key in _MEMORY:
        return _MEMORY[key]
    path = cache_dir() / COSTS_FILE
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    entry = stored.get(key) if isinstance(stored, dict) else None
    if isinstance(entry, dict) and all(isinstance(v, dict) and {"exact_s_per_motion", "network_s_per_motion"} <= set(v)
                                       for v in entry.values()):
        _MEMORY[key] = entry
        return entry
    return None


def store_costs(key: str, costs: dict) -> None:
    """Keep `costs` under `key` (beside other machines' and robots' entries), atomically."""
    path = cache_dir() / COSTS_FILE
    try:
        stored = json.loads(path.read_text())
        stored = stored if isinstance(stored, dict) else {}
    except (OSError, ValueError):
        stored = {}
    stored[key] = costs
    write_json(path, stored)
    _MEMORY[key] = costs
