"""Ways to damage a real episode file, as crashes, copies and foreign writers do (test helpers).

Each takes a file written by ``write_episode`` and changes it in place on disk, so the readers
meet the damage exactly as they would after a torn write or an interrupted copy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np


def object_addresses(path: Path) -> dict[str, int]:
    """Every group and dataset of the file -> the byte offset of its object header."""
    with h5py.File(path, "r") as f:
        keys: list[str] = []
        f.visit(keys.append)
        return {k: int(h5py.h5o.get_info(f[k].id).addr) for k in keys}


def damage_object_header(path: Path, key: str) -> None:
    """Zero the first bytes (version / ``OHDR`` signature) of ``key``'s object header: what a
    torn metadata write leaves, and what h5py reports as ``KeyError: 'Unable to synchronously
    open object (bad object header version number)'``."""
    address = object_addresses(path)[key]
    with path.open("r+b") as fh:
        fh.seek(address)
        fh.write(b"\x00" * 4)
    with h5py.File(path, "r") as f:  # the damage is the one meant, or the test proves nothing
        try:
            f[key]
        except KeyError as err:
            assert "bad object header" in str(err), err
        else:
            raise AssertionError(f"{path}: {key} still opens after damaging its header")


def flip_byte(path: Path, offset: int, mask: int) -> None:
    """XOR the byte at ``offset`` with ``mask`` (a bit flip of the storage)."""
    with path.open("r+b") as fh:
        fh.seek(offset)
        byte = fh.read(1)[0]
        fh.seek(offset)
        fh.write(bytes([byte ^ mask]))


def truncate(path: Path, fraction: float) -> None:
    """Keep only the first ``fraction`` of the file's bytes (an interrupted copy)."""
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


def set_root_attr(path: Path, name: str, value: Any) -> None:
    with h5py.File(path, "a") as f:
        f.attrs[name] = value


def delete(path: Path, key: str) -> None:
    with h5py.File(path, "a") as f:
        del f[key]


def replace_dataset(path: Path, key: str, data: np.ndarray) -> None:
    """Rewrite ``key`` with ``data`` (e.g. float frames a foreign writer stored)."""
    with h5py.File(path, "a") as f:
        del f[key]
        f.create_dataset(key, data=data)


def as_group(path: Path, key: str) -> None:
    """Replace dataset ``key`` by an empty group of the same name."""
    with h5py.File(path, "a") as f:
        del f[key]
        f.create_group(key)
