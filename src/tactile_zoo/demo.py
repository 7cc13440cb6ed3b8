"""``tactile-zoo demo``: every registered encoder x fusion pair on a real DIGIT frame.

The tactile input is the MIT-licensed DIGIT background frame shipped in ``tactile_zoo/assets``
(from facebookresearch/tacto, see ``assets/TACTO_LICENSE``), fed to both sensors through each
encoder's own preprocessing pipeline; the two camera images are seeded synthetic frames.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import torch

from .observation import CAMERA_PREFIX, TACTILE_PREFIX, ObservationEncoder
from .registry import create_encoder, create_fusion, list_encoders, list_fusions
from .transforms import for_encoder

DIGIT_BACKGROUND = "tacto_bg_digit_240_320.jpg"
CAMERAS = ("wrist", "side")
SENSORS = ("left", "right")
CAMERA_HW = (240, 320)


def asset_path(name: str) -> Path:
    """Path of a file bundled in ``tactile_zoo/assets``."""
    return Path(str(resources.files("tactile_zoo") / "assets" / name))


def load_digit_frame() -> np.ndarray:
    """The bundled real DIGIT frame as uint8 ``(320, 240, 3)`` BGR (portrait, as digit-interface returns)."""
    frame = cv2.imread(str(asset_path(DIGIT_BACKGROUND)), cv2.IMREAD_COLOR)
    if frame is None:
        raise FileNotFoundError(f"bundled DIGIT frame missing: {asset_path(DIGIT_BACKGROUND)}")
    return frame


def count_parameters(module: torch.nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def median_latency_ms(fn: Callable[[], object], *, warmup: int = 1, repeats: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def format_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        padded = (
            c.rjust(w) if i else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )
        return "  ".join(padded)

    return "\n".join([line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def encoder_fusion_table(write: Callable[[str], None]) -> None:
    """Build every encoder x fusion pair and write a table of shapes, sizes and latency."""
    frame = load_digit_frame()
    gen = torch.Generator().manual_seed(0)
    cameras = {CAMERA_PREFIX + c: torch.rand(1, 3, *CAMERA_HW, generator=gen) for c in CAMERAS}
    header = [
        "encoder",
        "fusion",
        "tactile in",
        "tactile tokens",
        "fused tokens",
        "params",
        "trainable",
        "ms/step",
    ]
    rows = []
    torch.manual_seed(0)
    for enc_name in list_encoders():
        encoder = create_encoder(enc_name)
        tactile = for_encoder(encoder, color_order="BGR")(frame)
        obs = dict(cameras)
        obs.update({TACTILE_PREFIX + s: tactile for s in SENSORS})
        obs["observation.gripper_closed"] = torch.ones(1, dtype=torch.bool)
        with torch.inference_mode():
            tactile_tokens = tuple(encoder(tactile).shape)
        for fusion_name in list_fusions():
            fusion = create_fusion(
                fusion_name,
                dim=512,
                tactile_dim=encoder.embed_dim,
                num_tactile_sensors=len(SENSORS),
            )
            model = ObservationEncoder(
                cameras=CAMERAS,
                tactile_sensors=SENSORS,
                dim=512,
                tactile_encoder=encoder,
                fusion=fusion,
            ).eval()
            with torch.inference_mode():
                tokens, _ = model(obs)
                ms = median_latency_ms(lambda model=model, obs=obs: model(obs))
            rows.append(
                [
                    enc_name,
                    fusion_name,
                    "x".join(str(s) for s in tactile.shape[1:]),
                    "x".join(str(s) for s in tactile_tokens[1:]),
                    "x".join(str(s) for s in tokens.shape[1:]),
                    f"{count_parameters(model) / 1e6:.2f}M",
                    f"{count_parameters(model, trainable_only=True) / 1e6:.2f}M",
                    f"{ms:.1f}",
                ]
            )
    write(
        f"Observation encoders on the bundled DIGIT frame ({DIGIT_BACKGROUND}, MIT, tacto) for "
        f"sensors {SENSORS}, synthetic {CAMERA_HW[0]}x{CAMERA_HW[1]} images for cameras {CAMERAS}; "
        f"batch 1, fp32, {torch.get_num_threads()} CPU threads:\n"
    )
    write(format_table(header, rows) + "\n")


def run(write: Callable[[str], None]) -> None:
    """Run every section of the demo."""
    encoder_fusion_table(write)
