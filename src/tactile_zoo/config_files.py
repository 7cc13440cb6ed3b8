"""Reading run configurations (training, pretraining) from ``.yaml``/``.yml`` or ``.json`` files."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def read_mapping_file(path: str | Path, what: str) -> Mapping[str, Any]:
    """Parse ``path`` (``.yaml``, ``.yml`` or ``.json``) and return its top-level mapping.

    Args:
        path: The file to read.
        what: What the file holds, for error messages (e.g. ``"training config"``).

    Raises:
        FileNotFoundError: ``path`` is not a file.
        ValueError: an unsupported suffix, or a top level that is not a mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        values = yaml.safe_load(text)
    elif path.suffix == ".json":
        values = json.loads(text)
    else:
        raise ValueError(f"{what} must be a .yaml, .yml or .json file, got {path.name}")
    if not isinstance(values, Mapping):
        raise ValueError(f"{path}: expected a mapping of {what} keys, got {type(values).__name__}")
    return values
