"""Where the runtime's metrics rows go: ``metrics.jsonl``, ``logging``, TensorBoard, W&B."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from ..constants import METRICS_FILE
from .config import RunConfig

# The rows are logged as the runtime's (one logger for a run's progress, as before the split).
logger = logging.getLogger(__name__.rpartition(".")[0] + ".runtime")


class MetricSinks:
    """``metrics.jsonl`` + ``logging`` (+ TensorBoard / W&B when asked for), rank 0 only."""

    def __init__(self, run: RunConfig, output_dir: Path, settings: dict[str, Any]) -> None:
        self.path = output_dir / METRICS_FILE
        self.tb: Any = None
        self.wandb: Any = None
        if "tensorboard" in run.loggers:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as err:
                raise ImportError(
                    "loggers: tensorboard needs the extra: pip install 'tactile-zoo[tensorboard]'"
                ) from err
            self.tb = SummaryWriter(str(output_dir / "tensorboard"))
        if "wandb" in run.loggers:
            try:
                import wandb
            except ImportError as err:
                raise ImportError(
                    "loggers: wandb needs the extra: pip install 'tactile-zoo[wandb]'"
                ) from err
            self.wandb = wandb.init(
                project=run.wandb_project, dir=str(output_dir), config=settings, resume="allow"
            )

    def write(self, rows: list[dict[str, float]]) -> None:
        with self.path.open("a") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
        for row in rows:
            step = int(row["step"])
            if self.tb is not None:
                for k, v in row.items():
                    if k != "step":
                        self.tb.add_scalar(k, v, step)
            if self.wandb is not None:
                self.wandb.log({k: v for k, v in row.items() if k != "step"}, step=step)
        last = rows[-1]
        logger.info(
            "step %d: %s",
            int(last["step"]),
            " ".join(f"{k} {v:.5g}" for k, v in last.items() if k != "step"),
        )

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
        if self.wandb is not None:
            self.wandb.finish()
