"""Training and evaluation of the depth network: the training loop and its config, and the
paper's metrics (confusion matrices, threshold sweep, the planner's threshold rule)."""
from armfilter.training.evaluate import choose_threshold, report
from armfilter.training.train import TrainConfig, train

__all__ = ["TrainConfig", "choose_threshold", "report", "train"]
