"""Opt-in tests on the released weights: ``TACTILE_ZOO_REAL_WEIGHTS=1 pytest -m realweights``.

For each encoder with released weights (``resnet18``, ``sparsh_small``, ``sparsh_base``,
``t3_medium``; ``unit`` and ``sarl`` publish none on a hub) the weights are fetched at the
registry's pinned revision into the Hugging Face cache (``HF_HUB_CACHE``; a cache that already
holds them needs no network), loaded strictly by ``create_encoder(name, pretrained=True)``, and
two generated DIGIT contact frames go through the encoder's own preprocessing pipeline: the
tokens must have the expected shape, be finite, vary (std > 0) and differ between the two
contacts. Downloads: about 45 MB (ResNet-18), 90 MB (Sparsh-S), 350 MB (Sparsh-B) and 350 MB
(T3). Without the variable they skip, naming it.

The same check runs offline on every ``pytest`` run against a hand-laid cache of random weights
in the released layouts (:func:`test_the_check_runs_on_a_hand_laid_cache`), so the code path of
the opt-in tests is exercised even where the hub is out of reach.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

import tactile_zoo as tz
from tactile_zoo.data.synthetic import digit_contact_frames
from tactile_zoo.encoders.resnet import RESNET18_WEIGHTS
from tactile_zoo.encoders.sparsh import PE_TEMPERATURE, SPARSH_SMALL_WEIGHTS
from tactile_zoo.registry import ENCODERS
from tactile_zoo.transforms import for_encoder

from .hf_cache import lay_hf_cache

OPT_IN = "TACTILE_ZOO_REAL_WEIGHTS"
RELEASED = ("resnet18", "sparsh_small", "sparsh_base", "t3_medium")


def check_released_encoder(name: str, cache_dir: str | Path | None = None) -> torch.Tensor:
    """Load ``name`` with ``pretrained=True`` and check its tokens on two generated contacts.

    Returns the tokens ``(2, N, D)`` so a caller can look further.
    """
    encoder = tz.create_encoder(name, pretrained=True, cache_dir=cache_dir).eval()
    assert encoder.weights_source is not None, f"{name}: nothing was loaded"
    contacts, background = digit_contact_frames(2, seed=1)
    x = for_encoder(encoder, color_order="BGR")(contacts, background=background)
    with torch.no_grad():
        tokens = encoder(x)
    spec = encoder.input_spec
    grid = encoder.token_grid(tuple(x.shape[-2:]))
    expected = None if grid is None else grid[0] * grid[1] + encoder.num_prefix_tokens
    assert tokens.ndim == 3 and tokens.shape[0] == 2 and tokens.shape[2] == encoder.embed_dim
    assert expected is None or tokens.shape[1] == expected, (tokens.shape, grid, spec)
    assert torch.isfinite(tokens).all()
    assert float(tokens.std()) > 0
    # Two contacts at different places must not look the same to a loaded encoder.
    difference = float((tokens[0] - tokens[1]).abs().mean())
    assert difference > 1e-3 * float(tokens.abs().mean()), difference
    return tokens


@pytest.fixture()
def hub_online(monkeypatch: pytest.MonkeyPatch) -> None:
    """Undo the suite's forced offline mode for the opt-in tests (downloads allowed)."""
    if os.environ.get(OPT_IN) != "1":
        pytest.skip(f"downloads released weights: set {OPT_IN}=1 to run")
    import huggingface_hub.constants as hf_constants

    monkeypatch.setenv("HF_HUB_OFFLINE", "0")
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", False, raising=False)


@pytest.mark.realweights
@pytest.mark.slow
@pytest.mark.usefixtures("hub_online")
@pytest.mark.parametrize("name", RELEASED)
def test_released_weights_load_strictly_and_see_contacts(name: str) -> None:
    check_released_encoder(name)


def test_every_encoder_with_hub_weights_is_checked() -> None:
    with_weights = {n for n in ENCODERS.names() if ENCODERS.get(n).weights is not None}
    # Aliases (sparsh = sparsh_base, t3 = t3_medium) share their target's source.
    sources = {ENCODERS.get(n).weights for n in with_weights}
    assert sources == {ENCODERS.get(n).weights for n in RELEASED}
    assert {"unit", "sarl"}.isdisjoint(with_weights)


@pytest.mark.parametrize("name", RELEASED)
def test_every_release_is_pinned_to_a_commit(name: str) -> None:
    revision = ENCODERS.get(name).weights.revision
    if name == "sparsh_small":
        # The registry follows main for facebook/sparsh-dino-small: its commit sha could not be
        # confirmed (encoders/sparsh.py). Strict, so pinning it makes this test fail loudly.
        pytest.xfail("facebook/sparsh-dino-small is not pinned (revision=None)")
    assert revision is not None and re.fullmatch(r"[0-9a-f]{40}", revision), revision


def _random_released_resnet18() -> dict[str, torch.Tensor]:
    # timm/torchvision layout: bare keys and a 1000-way classifier.
    state = {
        k.removeprefix("backbone."): v.clone()
        for k, v in tz.create_encoder("resnet18").state_dict().items()
    }
    return {**state, "fc.weight": torch.randn(1000, 512), "fc.bias": torch.zeros(1000)}


def _random_released_sparsh_small() -> dict[str, torch.Tensor]:
    # The released key layout: bare keys, register_tokens, upstream's frequency-band buffer.
    state = {}
    for key, value in tz.create_encoder("sparsh_small").state_dict().items():
        key = key.removeprefix("backbone.").replace("reg_token", "register_tokens")
        state[key] = value + 0.02 * torch.randn_like(value) if value.is_floating_point() else value
    bands = math.ceil(384 / 4)
    state["pos_embed.frequency_bands"] = (
        PE_TEMPERATURE ** -(torch.arange(bands, dtype=torch.float32) / bands)
    ).expand(2, bands)
    return state


@pytest.mark.usefixtures("one_thread")
def test_the_check_runs_on_a_hand_laid_cache(hf_offline_cache: Path) -> None:
    # The opt-in tests' code path, offline: random weights in the released layouts at the
    # pinned revisions, resolved from the cache, loaded strictly, checked on contacts.
    for source, state in (
        (RESNET18_WEIGHTS, _random_released_resnet18()),
        (SPARSH_SMALL_WEIGHTS, _random_released_sparsh_small()),
    ):
        blob = hf_offline_cache / f"{source.files[0]}.blob"
        save_file({k: v.contiguous() for k, v in state.items()}, str(blob))
        revision = {"revision": source.revision} if source.revision else {}
        lay_hf_cache(hf_offline_cache, source.repo_id, {source.files[0]: blob}, **revision)
    tokens = check_released_encoder("resnet18", cache_dir=hf_offline_cache)
    assert tokens.shape == (2, 7 * 7, 512)  # resized to 224 x 224, stride 32
    tokens = check_released_encoder("sparsh_small", cache_dir=hf_offline_cache)
    assert tokens.shape == (2, 1 + 20 * 15, 384)
    # Weights that make every token the same fail it: the check looks at what was loaded.
    zero_cache = hf_offline_cache.parent / "zero_cache"
    blob = zero_cache / "zero.safetensors"
    blob.parent.mkdir()
    save_file({k: torch.zeros_like(v) for k, v in _random_released_resnet18().items()}, str(blob))
    lay_hf_cache(zero_cache, RESNET18_WEIGHTS.repo_id, {"model.safetensors": blob},
                 revision=RESNET18_WEIGHTS.revision)  # fmt: skip
    with pytest.raises(AssertionError):
        check_released_encoder("resnet18", cache_dir=zero_cache)
