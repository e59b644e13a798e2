"""The one place that knows which OMPL release armfilter runs on (ompl 1.7.0 from PyPI).

ompl 1.7.0 is the only published release whose Python bindings accept a Python StateSampler
allocator that RRT-Connect then draws from. Its wheel has one defect we work around here:
`ompl.util` calls `ompl.dll_loader("ompl", ...)`, which loads `site-packages/libompl.so` with
RTLD_GLOBAL, while the extension modules already link their own bundled copy
(`ompl.libs/libompl-*.so`). Two copies of the library then free the same static objects when
the interpreter exits, and every process that imported OMPL dies with SIGSEGV or SIGABRT
instead of its own exit status. The extension modules find their bundled copy by themselves,
so importing OMPL through this module skips that extra load: one copy, a clean exit.

Import `planners` (or this module) before anything imports `ompl.util`, `ompl.base` or
`ompl.geometric`.
"""
from __future__ import annotations

import sys
import warnings


def _import_ompl():
    if "ompl.util" in sys.modules:
        import ompl

        if getattr(ompl, "dll_loader", None) is not _skip_second_copy:
            warnings.warn(
                "ompl was imported before armfilter's planners: its wheel has loaded a second copy "
                "of libompl, and this process will crash when it exits. Import planners first.",
                RuntimeWarning,
                stacklevel=3,
            )
    else:
        import ompl

        ompl.dll_loader = _skip_second_copy
    from ompl import base, geometric, util

    return base, geometric, util


def _skip_second_copy(lib: str, path: str) -> None:
    """Replaces ompl.dll_loader: the extension modules already link their own libompl."""


ob, og, ou = _import_ompl()
