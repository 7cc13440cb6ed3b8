"""Action Chunking with Transformers (ACT) policy and temporal ensembling.

Training lives in :mod:`tactile_zoo.training` (task ``act``).
"""

from .config import ACTConfig
from .ensemble import TemporalEnsembler
from .policy import ACTPolicy

__all__ = ["ACTConfig", "ACTPolicy", "TemporalEnsembler"]
