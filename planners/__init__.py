"""OMPL glue for armfilter. Importing this package first makes `ompl` safe to import."""
from . import ompl_compat  # noqa: F401  (applies the ompl 1.7.0 import fix before anything else)
