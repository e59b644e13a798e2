"""Training data: generation of labelled shards (local processes or Ray), the shard format, and
datasets read back as batches or in the paper's raw layout."""
from armfilter.data.dataset import Dataset, export_raw, read_raw
from armfilter.data.generation import DatasetError, GenerationConfig, generate

__all__ = ["Dataset", "DatasetError", "GenerationConfig", "export_raw", "generate", "read_raw"]
