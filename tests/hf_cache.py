"""Lay out a Hugging Face hub cache by hand, as `hf_hub_download` leaves it, for offline tests."""

from __future__ import annotations

import shutil
from pathlib import Path


def lay_hf_cache(
    cache_dir: Path,
    repo_id: str,
    files: dict[str, Path | bytes],
    *,
    revision: str = "0123456789abcdef0123456789abcdef01234567",
    repo_type: str = "model",
) -> Path:
    """Place ``files`` (repo path -> source file or bytes) in ``cache_dir`` under ``revision``.

    ``refs/main`` points at ``revision``; returns the snapshot folder.
    """
    folder = cache_dir / f"{repo_type}s--{repo_id.replace('/', '--')}"
    snapshot = folder / "snapshots" / revision
    for name, content in files.items():
        target = snapshot / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            target.write_bytes(content)
        else:
            shutil.copyfile(content, target)
    (folder / "refs").mkdir(parents=True, exist_ok=True)
    (folder / "refs" / "main").write_text(revision)
    return snapshot
