"""OMPL glue for armfilter. Importing this package first makes `ompl` safe to import."""
from . import ompl_compat  # noqa: F401  (applies the ompl 1.7.0 import fix before anything else)
from .config import MODES, Mode, SamplerConfig, SearchConfig
from .motion import CertifiedMotionValidator, NetworkMotionValidator, StepMotionValidator
from .sampler import PrefilterSampler
from .setup import PlanningInputError, PlanResult, load_kernels, make_setup, plan
from .validity import ExactValidityChecker

__all__ = ["CertifiedMotionValidator", "ExactValidityChecker", "MODES", "Mode", "NetworkMotionValidator", "PlanResult",
           "PlanningInputError", "PrefilterSampler", "SamplerConfig", "SearchConfig", "StepMotionValidator",
           "load_kernels", "make_setup", "plan"]
