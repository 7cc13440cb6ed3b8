"""Action Chunking with Transformers (ACT) policy and temporal ensembling."""

from .config import ACTConfig
from .ensemble import TemporalEnsembler
from .policy import ACTPolicy
from .train import TrainConfig, train

__all__ = ["ACTConfig", "ACTPolicy", "TemporalEnsembler", "TrainConfig", "train"]
