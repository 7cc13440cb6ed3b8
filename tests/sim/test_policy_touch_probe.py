"""benchmarks/sim_policy_touch_probe.py: how it joins the sensors' embeddings to the labels,
and its random-weights baseline (issue 22's measured limit of the learned Wipe policy)."""

from __future__ import annotations

import numpy as np
import torch
from benchmarks import sim_policy_touch_probe as probe

from tactile_zoo.analysis.embeddings import FrameEmbeddings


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


def test_random_baseline_keeps_the_architecture_not_the_weights() -> None:
    trained = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    with torch.no_grad():
        trained[0].weight.fill_(0.5)
        trained[1].weight.fill_(2.0)
    fresh = probe._randomised(trained, 0)
    assert [type(m) for m in fresh.modules()] == [type(m) for m in trained.modules()]
    assert not torch.equal(fresh[0].weight, trained[0].weight)
    assert torch.equal(fresh[1].weight, torch.ones(4))
    assert torch.equal(trained[0].weight, torch.full_like(trained[0].weight, 0.5))
    again = probe._randomised(trained, 0)
    assert torch.equal(again[0].weight, fresh[0].weight)
