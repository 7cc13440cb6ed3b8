"""Files from the Hugging Face hub: released weight sources, hub ids, downloads that fail at once.

A download looks in the cache first; a pinned commit found there is used without any request.
A file that is not cached is fetched only when the hub can be reached: with ``HF_HUB_OFFLINE``
set, or when one metadata request (no retries) cannot reach the endpoint, it fails at once with
a :class:`FileNotFoundError` that names the repository, the file and the revision and says how
to place the file in the cache, instead of huggingface_hub's ~25 s of retries.

Hub ids are explicit (:func:`hub_repo_id`): ``"hf-hub:org/name"`` (timm's prefix) always means
the hub; ``"org/name"`` means the hub only when it is not a local path and ``org`` is not a local
folder, so a mistyped run folder (``runs/obs``) is a missing path, not a download attempt.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..validation import close_paths_hint

logger = logging.getLogger(__name__)

#: timm's prefix for an explicit hub id: ``"hf-hub:org/name"``.
HUB_PREFIX = "hf-hub:"
# One path component of a hub repository id (huggingface_hub's rule, without the length limit).
_REPO_PART = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
_COMMIT_SHA = re.compile(r"[0-9a-f]{40}")
# Names with these endings are files, never repositories.
_FILE_SUFFIXES = (".safetensors", ".json", ".pth", ".pt", ".ckpt", ".bin")
# One metadata request decides whether the hub is reachable (huggingface_hub's etag timeout).
_PROBE_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class WeightSource:
    """Where a component's released weights live on the Hugging Face hub.

    Attributes:
        repo_id: ``"org/name"``.
        files: Files to fetch, relative to the repository root.
        revision: Commit sha the files are pinned to (``None`` follows ``main``).
        repo_type: ``"model"`` or ``"dataset"``.
        entry: Path, relative to the repository root, handed to the component's checkpoint
            reader (a file, or a folder for multi-file layouts); defaults to ``files[0]``.
        licence: Licence of the weights (SPDX-like id).
    """

    repo_id: str
    files: tuple[str, ...]
    revision: str | None = None
    repo_type: str = "model"
    entry: str | None = None
    licence: str = "unknown"

    def describe(self) -> str:
        rev = f"@{self.revision[:12]}" if self.revision else "@main"
        kind = "" if self.repo_type == "model" else f"{self.repo_type}:"
        return f"hf://{kind}{self.repo_id}{rev}/{self.entry or self.files[0]}"


# --------------------------------------------------------------------------- hub ids


def _looks_like_repo_id(text: str) -> bool:
    parts = text.split("/")
    return (
        len(parts) == 2
        and all(_REPO_PART.fullmatch(p) for p in parts)
        and not parts[1].endswith(_FILE_SUFFIXES)
    )


def hub_repo_id(path_or_id: str | Path) -> str | None:
    """The hub repository a ``from_pretrained`` argument names, or ``None`` for a local path.

    - a :class:`~pathlib.Path` is always local;
    - ``"hf-hub:org/name"`` is always the hub (``ValueError`` when the rest is no ``org/name``);
    - a string naming an existing file or folder is local;
    - ``"org/name"`` (two name parts, no leading ``.``/``~``/``/``, no file suffix) is the hub
      unless ``org`` is an existing local folder: then it is a (missing) local path;
    - anything else (``./x``, ``~/x``, ``/abs/x``, ``a/b/c``, a backslash) is a local path.
    """
    if isinstance(path_or_id, Path):
        return None
    if not isinstance(path_or_id, str):
        raise TypeError(
            f"expected a local path or a hub id 'org/name', got {type(path_or_id).__name__}"
        )
    if path_or_id.startswith(HUB_PREFIX):
        repo = path_or_id.removeprefix(HUB_PREFIX)
        if not _looks_like_repo_id(repo):
            raise ValueError(f"{path_or_id!r}: expected 'hf-hub:org/name' after the prefix")
        return repo
    if Path(path_or_id).expanduser().exists() or not _looks_like_repo_id(path_or_id):
        return None
    return None if Path(path_or_id.split("/")[0]).is_dir() else path_or_id


def missing_path_message(path_or_id: str | Path) -> str:
    """Why ``path_or_id`` (read as a local path, see :func:`hub_repo_id`) was not found, with
    the names next to it that come closest and how to ask for the hub instead."""
    hint = close_paths_hint(path_or_id)
    text = str(path_or_id)
    if isinstance(path_or_id, str) and _looks_like_repo_id(text):
        org = text.split("/")[0]
        hint += (
            f"; {org!r} is a local folder, so {text!r} is read as a path: write "
            f"'{HUB_PREFIX}{text}' for the hub repository"
        )
    else:
        hint += f" (a hub repository is 'org/name' or '{HUB_PREFIX}org/name')"
    return f"no such local folder or file: {text!r}{hint}"


# --------------------------------------------------------------------------- downloads


def hub_offline() -> bool:
    """Whether hub access is switched off: huggingface_hub's offline mode, or ``HF_HUB_OFFLINE``
    set in the environment after huggingface_hub was imported (which it reads only once)."""
    from huggingface_hub import constants

    env = os.environ.get("HF_HUB_OFFLINE", "").strip().upper()
    return bool(constants.HF_HUB_OFFLINE) or env in {"1", "ON", "YES", "TRUE"}


def _cache_root(cache_dir: str | Path | None) -> Path:
    from huggingface_hub import constants

    return Path(cache_dir) if cache_dir is not None else Path(constants.HF_HUB_CACHE)


def not_cached_message(
    repo_id: str,
    filename: str,
    *,
    revision: str | None,
    repo_type: str,
    cache_dir: str | Path | None,
    reason: str,
) -> str:
    """The error text for a hub file that is not in the cache and cannot be fetched now."""
    rev = revision or "main"
    cache = _cache_root(cache_dir)
    folder = f"{repo_type}s--{repo_id.replace('/', '--')}"
    type_flag = "" if repo_type == "model" else f" --repo-type {repo_type}"
    return (
        f"{filename!r} of the hub {repo_type} repository {repo_id!r} (revision {rev}) is not in "
        f"the Hugging Face cache {cache}, and {reason}. To place it there, run on a machine with "
        f"access `hf download {repo_id} {filename} --revision {rev}{type_flag}` (huggingface-cli "
        f"download with huggingface_hub < 1.0) and copy the cache folder {folder} it fills "
        f"(under $HF_HUB_CACHE, by default ~/.cache/huggingface/hub) to {cache / folder}, or "
        "point cache_dir= / HF_HUB_CACHE at a cache that has it."
    )


def _unreachable(repo_id: str, filename: str, revision: str | None, repo_type: str) -> str | None:
    """``None`` when the hub answers one metadata request for the file (whatever the answer),
    else the connection error; the request is not retried."""
    from huggingface_hub import get_hf_file_metadata, hf_hub_url
    from huggingface_hub.utils import HfHubHTTPError

    url = hf_hub_url(repo_id, filename, revision=revision, repo_type=repo_type)
    try:
        get_hf_file_metadata(url, timeout=_PROBE_TIMEOUT_S)
    except HfHubHTTPError:
        return None  # the hub answered (404, 401, ...): hf_hub_download reports it precisely
    except Exception as err:  # connection errors are httpx's or requests' types by version
        return f"{type(err).__name__}: {err}"
    return None


def hub_download(
    repo_id: str,
    filename: str,
    *,
    revision: str | None,
    repo_type: str = "model",
    cache_dir: str | Path | None = None,
) -> Path:
    """The local path of one hub file: from the cache, or downloaded when the hub is reachable.

    Raises:
        FileNotFoundError: not cached and offline or unreachable (at once, see the module
            docstring), or the hub refused the request (no such repository, file or revision).
    """
    from huggingface_hub import hf_hub_download, try_to_load_from_cache

    cache = str(cache_dir) if cache_dir is not None else None
    cached = try_to_load_from_cache(
        repo_id, filename, cache_dir=cache, revision=revision, repo_type=repo_type
    )
    if isinstance(cached, str):
        if revision is not None and _COMMIT_SHA.fullmatch(revision):
            return Path(cached)  # a pinned commit cannot change: no request needed
    else:
        reason = "HF_HUB_OFFLINE is set" if hub_offline() else None
        if reason is None and (err := _unreachable(repo_id, filename, revision, repo_type)):
            reason = f"the hub cannot be reached ({err})"
        if reason is not None:
            raise FileNotFoundError(
                not_cached_message(
                    repo_id,
                    filename,
                    revision=revision,
                    repo_type=repo_type,
                    cache_dir=cache_dir,
                    reason=reason,
                )
            )
    try:
        local = hf_hub_download(
            repo_id,
            filename,
            revision=revision,
            repo_type=repo_type,
            cache_dir=cache,
            library_name="tactile-zoo",
        )
    except Exception as err:  # huggingface_hub raises several unrelated error types here
        raise FileNotFoundError(
            f"could not get {filename!r} from the hub {repo_type} repository {repo_id!r} "
            f"(revision {revision or 'main'}). Underlying error: {type(err).__name__}: {err}"
        ) from err
    return Path(str(local))


def resolve_weight_source(source: WeightSource, *, cache_dir: str | Path | None = None) -> Path:
    """Fetch (or find in the cache) every file of ``source``; return the local ``entry`` path.

    Raises:
        FileNotFoundError: a file is not cached and the hub is offline or unreachable (at once,
            naming the repository, file and revision and how to place the file in the cache).
    """
    local_files = [
        hub_download(
            source.repo_id,
            f,
            revision=source.revision,
            repo_type=source.repo_type,
            cache_dir=cache_dir,
        )
        for f in source.files
    ]
    entry = source.entry or source.files[0]
    # hf_hub_download returns <snapshot>/<file>; the snapshot root is shared by all files.
    snapshot_root = Path(str(local_files[0])[: -len(source.files[0])])
    return snapshot_root / entry
