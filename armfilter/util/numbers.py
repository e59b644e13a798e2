"""What counts as a number where armfilter takes one, and the seed range every search takes."""
from __future__ import annotations

import numpy as np

MAX_SEED = 2**32 - 2
"""The largest seed: OMPL's generator takes seed + 1 as a 32-bit number (0 is its "no seed"), so a
larger one would plan as another seed (18446744073709551617 planned as 1)."""


def is_real(value) -> bool:
    """Whether `value` is one real number: a Python or numpy int or float, not a bool (True is no
    length) and not an array."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
