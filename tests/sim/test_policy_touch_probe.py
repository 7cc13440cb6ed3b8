"""benchmarks/sim_policy_touch_probe.py: how it joins the sensors' embeddings to the labels,
and its random-weights baseline (issue 22's measured limit of the learned Wipe policy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from benchmarks import sim_policy_touch_probe as probe

import tactile_zoo as tz
from tactile_zoo.analysis.embeddings import FrameEmbeddings, load_encoder


def _embeddings() -> FrameEmbeddings:
    # Two episodes, three frames, two sensors; frame 2 of "b" seen by the left sensor only.
    rows = [(e, s, f) for e in ("a", "b") for f in range(3) for s in ("left", "right")]
    rows.remove(("b", "right", 2))
    pooled = np.array([[ord(e), f, 0.0 if s == "left" else 1.0] for e, s, f in rows])
    return FrameEmbeddings(
        episode=[r[0] for r in rows],
        sensor=[r[1] for r in rows],
        frame=np.array([r[2] for r in rows]),
        pooled=pooled,
        projected=None,
        contact=np.zeros(len(rows)),
    )


def test_frames_join_both_sensors_and_their_label() -> None:
    force = {("a", 0): 1.0, ("a", 1): 2.0, ("a", 2): 3.0, ("b", 0): 4.0, ("b", 2): 6.0}
    x, y, groups = probe._per_frame(_embeddings(), force)
    # ("b", 1) has no label and ("b", 2) lacks a sensor: both are dropped.
    assert y.tolist() == [1.0, 2.0, 3.0, 4.0]
    assert groups.tolist() == [0, 0, 0, 1]
    assert x.shape == (4, 6)
    # left's features first, then right's, of the same frame.
    assert x[1].tolist() == [ord("a"), 1, 0.0, ord("a"), 1, 1.0]


def test_random_baseline_keeps_the_architecture_not_the_weights(tmp_path: Path) -> None:
    torch.manual_seed(123)
    trained = tz.create_encoder("resnet18", img_size=(16, 16))
    before = {k: v.clone() for k, v in trained.state_dict().items()}
    fresh = probe._random_like(trained, 0)
    assert fresh.pretrained_config() == trained.pretrained_config()
    assert fresh.state_dict().keys() == trained.state_dict().keys()
    conv = next(k for k, v in before.items() if v.ndim == 4)
    assert not torch.equal(fresh.state_dict()[conv], before[conv])
    # The trained encoder is left as it was, and the baseline is reproducible.
    assert all(torch.equal(trained.state_dict()[k], v) for k, v in before.items())
    again = probe._random_like(trained, 0)
    assert torch.equal(again.state_dict()[conv], fresh.state_dict()[conv])
    # The analysis commands' baseline of the same encoder saved to a folder.
    trained.save_pretrained(tmp_path / "enc")
    theirs = load_encoder(tmp_path / "enc", seed=0)
    assert torch.equal(fresh.state_dict()[conv], theirs.state_dict()[conv])


def test_random_baseline_needs_a_saved_component() -> None:
    with pytest.raises(TypeError, match="no config to rebuild"):
        probe._random_like(torch.nn.Conv2d(3, 4, 3), 0)
