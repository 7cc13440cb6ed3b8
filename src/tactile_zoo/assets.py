"""Files bundled in ``tactile_zoo/assets``: the real DIGIT background frame used by the demo,
the synthetic episodes and the tests.

The frame is from facebookresearch/tacto (MIT, see ``assets/TACTO_LICENSE``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

#: A blank (no-contact) DIGIT frame, landscape 240 x 320 on disk.
DIGIT_BACKGROUND = "tacto_bg_digit_240_320.jpg"


def asset_path(name: str) -> Path:
    """Path of a file bundled in ``tactile_zoo/assets``."""
    return Path(str(resources.files("tactile_zoo") / "assets" / name))


def load_digit_frame() -> np.ndarray:
    """The bundled real DIGIT frame as uint8 ``(320, 240, 3)`` BGR (portrait, as
    digit-interface returns)."""
    import cv2  # only for decoding the JPEG; keeps cv2 out of importing this module

    frame = cv2.imread(str(asset_path(DIGIT_BACKGROUND)), cv2.IMREAD_COLOR)
    if frame is None:
        raise FileNotFoundError(f"bundled DIGIT frame missing: {asset_path(DIGIT_BACKGROUND)}")
    return frame
