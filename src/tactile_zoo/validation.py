"""Input checks for public entry points.

Every check raises ``TypeError`` (wrong type or dtype) or ``ValueError`` (wrong shape or
value) with a message that says what was expected and what arrived, so a bad input never
surfaces as a shape error from deep inside torch. Two helpers build messages for their callers
instead: :func:`unknown_field_error` (the did-you-mean error of configs and builder arguments),
:func:`close_paths_hint` (the did-you-mean of a missing path) and
:func:`background_contact_message` (a warning text for a contaminated tactile background).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX

if TYPE_CHECKING:
    import torch

# torch and numpy are imported inside the checks that use them: config_files (and through it
# the CLI's parser and a config check) imports this module and must not load torch.


def _fmt_shape(shape: Sequence[object]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def unknown_field_error(
    owner: str, unknown: Iterable[str], known: Iterable[str], prefix: str = ""
) -> ValueError:
    """``<owner>: unknown field 'stepz' (did you mean 'steps'?); known: ...``, for the caller to raise.

    The one message for a misspelt key, whether it is a config file's field, a ``--set``
    override or an ``encoder_kwargs`` / ``fusion_kwargs`` entry. ``prefix`` (``"policy."``)
    is shown before every name; the closest match is found on the names without it, so a
    shared prefix does not make unrelated names look alike.
    """
    known = sorted(known)
    parts = []
    for name in sorted(unknown):
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        hint = f" (did you mean {prefix + close[0]!r}?)" if close else ""
        parts.append(f"{prefix + name!r}{hint}")
    names = ", ".join(prefix + k for k in known)
    return ValueError(f"{owner}: unknown field {', '.join(parts)}; known: {names}")


def close_paths_hint(path: str | Path) -> str:
    """``"; data has 'episodes', 'episodes_old'"``: the names in the deepest existing folder
    above the missing ``path`` that come closest to its missing part, or ``""``."""
    path = Path(path).expanduser()
    parent = next((p for p in path.parents if p.is_dir()), None)
    if parent is None:
        return ""
    names = sorted(p.name for p in parent.iterdir())
    missing = path.parts[len(parent.parts)]
    close = difflib.get_close_matches(missing, names, n=3, cutoff=0.5)
    where = str(parent) if str(parent) != "." else "the current folder"
    return f"; {where} has {', '.join(repr(c) for c in close)}" if close else ""


def check_tensor(x: object, name: str) -> torch.Tensor:
    """``x`` must be a ``torch.Tensor``."""
    import torch

    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    return x


def check_positive_int(value: object, name: str) -> int:
    """``value`` must be an ``int`` (not a bool) above zero; raises ``ValueError`` otherwise."""
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def check_image_size(
    value: int | Sequence[int], name: str, multiple_of: int = 1
) -> tuple[int, int]:
    """An ``int`` or an ``(H, W)`` pair -> ``(H, W)``, both positive multiples of ``multiple_of``."""
    size = (value, value) if isinstance(value, int) else value
    if len(size) != 2:
        raise ValueError(f"{name} must be (H, W), got {value!r}")
    hw = (int(size[0]), int(size[1]))
    if min(hw) <= 0 or hw[0] % multiple_of or hw[1] % multiple_of:
        raise ValueError(f"{name} must be positive multiples of {multiple_of}, got {hw}")
    return hw


def check_float(x: torch.Tensor, name: str) -> None:
    """``x`` must hold floating-point values (uint8 frames must be preprocessed first)."""
    import torch

    if not torch.is_floating_point(x):
        hint = " (raw uint8 frames must go through tactile_zoo.transforms first)"
        hint = hint if x.dtype == torch.uint8 else ""
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}{hint}")


def check_finite(x: torch.Tensor, name: str) -> None:
    """``x`` must contain no NaN or infinity."""
    import torch

    # A finite sum proves every entry finite (a NaN or an infinity makes the sum NaN or
    # infinite) in one reduction, where isfinite() takes several passes over an image batch;
    # only a non-finite sum (possibly an overflow of huge finite values) needs the exact test.
    if x.is_floating_point() and bool(torch.isfinite(x.sum())):
        return
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name}: expected finite values, got {bad} NaN/inf entries")


def check_images(
    x: object,
    name: str,
    *,
    channels: int | None = None,
    size: tuple[int, int] | None = None,
    multiple_of: int | None = None,
    batch: int | None = None,
    finite: bool = True,
) -> torch.Tensor:
    """Validate a non-empty float image batch ``(B, C, H, W)`` named ``name`` in messages.

    ``channels``, ``size`` ``(H, W)`` and ``batch`` are required values when given;
    ``multiple_of`` (a patch size) must divide ``H`` and ``W``; ``finite`` rejects NaN/inf.
    """
    x = check_tensor(x, name)
    if x.dim() != 4:
        raise ValueError(
            f"{name}: expected a 4-D image batch (B, C, H, W), got {x.dim()}-D shape "
            f"{_fmt_shape(x.shape)}"
        )
    check_float(x, name)
    b, c, h, w = x.shape
    if channels is not None and c != channels:
        raise ValueError(
            f"{name}: expected {channels} channels, shape (B, {channels}, H, W), got "
            f"{_fmt_shape(x.shape)}"
        )
    if size is not None and (h, w) != tuple(size):
        raise ValueError(
            f"{name}: expected spatial size (H, W) = {tuple(size)}, got ({h}, {w}) in shape "
            f"{_fmt_shape(x.shape)}"
        )
    if multiple_of is not None and (h % multiple_of or w % multiple_of):
        raise ValueError(
            f"{name}: expected H and W to be multiples of {multiple_of}, got ({h}, {w})"
        )
    if batch is not None and b != batch:
        raise ValueError(
            f"{name}: expected batch size {batch}, got {b} in shape {_fmt_shape(x.shape)}"
        )
    if b == 0:
        raise ValueError(f"{name}: expected a non-empty batch, got shape {_fmt_shape(x.shape)}")
    if finite:
        check_finite(x, name)
    return x


def check_tokens(
    x: object, name: str, *, dim: int | None = None, batch: int | None = None, finite: bool = True
) -> torch.Tensor:
    """Validate a token batch ``(B, N, D)``."""
    x = check_tensor(x, name)
    if x.dim() != 3:
        raise ValueError(
            f"{name}: expected tokens of shape (B, N, D), got {x.dim()}-D shape {_fmt_shape(x.shape)}"
        )
    check_float(x, name)
    if dim is not None and x.shape[-1] != dim:
        raise ValueError(f"{name}: expected token dim D = {dim}, got shape {_fmt_shape(x.shape)}")
    if batch is not None and x.shape[0] != batch:
        raise ValueError(f"{name}: expected batch size {batch}, got shape {_fmt_shape(x.shape)}")
    if finite:
        check_finite(x, name)
    return x


def check_flags(x: object, name: str, *, batch: int) -> torch.Tensor:
    """Validate a per-sample flag vector ``(B,)`` of bools (or 0/1 numbers), returned as bool."""
    import torch

    x = check_tensor(x, name)
    if x.dim() == 2 and x.shape[1] == 1:
        x = x[:, 0]
    if x.dim() != 1 or x.shape[0] != batch:
        raise ValueError(f"{name}: expected shape ({batch},), got {_fmt_shape(x.shape)}")
    if x.dtype == torch.bool:
        return x
    if torch.is_floating_point(x):
        check_finite(x, name)
    return x != 0


def check_vector_batch(x: object, name: str, *, dim: int, batch: int | None = None) -> torch.Tensor:
    """Validate a batch of feature vectors ``(B, dim)`` such as proprioceptive state."""
    x = check_tensor(x, name)
    if x.dim() != 2 or x.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (B, {dim}), got {_fmt_shape(x.shape)}")
    check_float(x, name)
    if batch is not None and x.shape[0] != batch:
        raise ValueError(f"{name}: expected batch size {batch}, got shape {_fmt_shape(x.shape)}")
    check_finite(x, name)
    return x


def check_raw_observation(
    raw_obs: object,
    cameras: Iterable[str],
    tactile_sensors: Iterable[str],
    *,
    gripper: bool,
) -> Mapping[str, Any]:
    """``raw_obs`` if it is a mapping with every key a policy reads from a station: each
    camera's and each tactile sensor's frame, the state and (``gripper``) the gripper flag.
    Torch-free: the PyTorch preprocessor and the exported runtime share it.

    Raises:
        TypeError: not a mapping.
        KeyError: keys missing; the message lists them and the keys that arrived.
    """
    if not isinstance(raw_obs, Mapping):
        raise TypeError(f"observation must be a mapping, got {type(raw_obs).__name__}")
    required = [CAMERA_PREFIX + c for c in cameras]
    required += [TACTILE_PREFIX + s for s in tactile_sensors] + [STATE_KEY]
    if gripper:
        required.append(GRIPPER_CLOSED_KEY)
    missing = [k for k in required if k not in raw_obs]
    if missing:
        raise KeyError(f"raw observation is missing {missing}; got {sorted(raw_obs)}")
    return raw_obs


def background_contact_message(
    gripper_closed: Any, num_frames: int, where: str = "tactile background"
) -> str | None:
    """Why the background of one sensor's episode is contaminated, or ``None`` when it is not.

    :func:`tactile_zoo.transforms.estimate_background` averages the first ``num_frames`` frames
    whatever they show; a frame with the gripper closed among them puts the contact into the
    background, and it is then subtracted from every frame. This is the one check of that, for a ``(T,)`` bool
    ``gripper_closed`` of the same episode; ``where`` (an episode file and a sensor) starts the
    message, which names the ``num_background_frames`` setting.
    """
    import numpy as np

    closed = np.flatnonzero(np.asarray(gripper_closed, dtype=bool).reshape(-1)[:num_frames])
    if len(closed) == 0:
        return None
    return (
        f"{where}: the gripper is closed from frame {int(closed[0])} on, within the first "
        f"num_background_frames={num_frames} frames averaged into the tactile background, so "
        "contact is subtracted from every frame; record blank frames before the grasp or set "
        f"num_background_frames to at most {int(closed[0])}"
    )
