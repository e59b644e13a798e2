"""The base of armfilter's own errors: each names the file, field, joint or value at fault.

Every error armfilter raises for bad input derives from ArmfilterError (a ValueError), so a
caller can tell a refused input from a bug: the command line prints these as one line and
lets anything else show its traceback.
"""


class ArmfilterError(ValueError):
    """Bad input refused by armfilter, with a message that says what and where."""


class GeometryWarning(UserWarning):
    """What a plan was certified against may hold less than the cell: a filter opened gaps wider than
    the robot's thinnest body, or a depth image's points came without the space behind them."""
