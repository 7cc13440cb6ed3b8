"""Generated DIGIT contact frames: the stand-in for real sensor frames in tests and the demo."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.assets import load_digit_frame
from tactile_zoo.data.synthetic import SyntheticScene, contact_shading, digit_contact_frames


def test_frames_are_the_bundled_background_plus_one_local_contact() -> None:
    frames, background = digit_contact_frames(6, seed=0)
    assert frames.shape == (6, 320, 240, 3) and frames.dtype == np.uint8
    np.testing.assert_array_equal(background, load_digit_frame())
    diff = np.abs(frames.astype(np.int16) - background.astype(np.int16)).max(axis=-1)
    for d in diff:
        # A real contact's size: a clear indentation (tens of levels) over a minority of the gel,
        # and the rest is the background up to the +-2 levels of sensor noise.
        assert 60 <= d.max() <= 200
        assert 0.01 < float((d > 10).mean()) < 0.4
        assert float((d <= 2).mean()) > 0.4
    # Each frame's contact sits elsewhere.
    centres = [np.unravel_index(np.argmax(d), d.shape) for d in diff]
    assert len(set(centres)) == len(centres)


def test_seeded_and_sized() -> None:
    a, _ = digit_contact_frames(2, seed=3)
    b, _ = digit_contact_frames(2, seed=3)
    c, _ = digit_contact_frames(2, seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    small, bg = digit_contact_frames(1, seed=0, hw=(80, 60))
    assert small.shape == (1, 80, 60, 3) and bg.shape == (80, 60, 3)
    with pytest.raises(ValueError, match="count must be an int >= 1"):
        digit_contact_frames(0)


def test_the_scene_renders_its_contacts_with_the_same_shading() -> None:
    # One renderer: SyntheticScene's contact is contact_shading with round radii.
    scene = SyntheticScene(tactile_sensors=("left",), tactile_hw=(80, 60), seed=1)
    h, w = scene.background.shape[:2]
    frame = scene.tactile(0.8)["left"].astype(np.float32)
    sigma = min(h, w) * (0.04 + 0.12 * 0.8)
    expected = scene.background + contact_shading(
        scene._grid, scene._centres["left"], (sigma, sigma), 0.8
    )
    # Noise of +-2 levels and the cast to uint8 (a floor) leave at most 3 levels.
    np.testing.assert_allclose(frame, np.clip(expected, 0, 255), atol=3.001)
