from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_zoo.sim.digit import DIGIT_SHAPE, DigitShader

ROWS, COLS = DigitShader().grid


@pytest.fixture(scope="module")
def shader() -> DigitShader:
    return DigitShader()


def _press(r0: int, r1: int, c0: int, c1: int, depth: float = 2e-4) -> np.ndarray:
    grid = np.zeros((ROWS, COLS), np.float32)
    grid[r0:r1, c0:c1] = depth
    return grid


def _whole_frame(shader: DigitShader, depth: np.ndarray, pick: int) -> np.ndarray:
    # The shading over the whole frame, without render()'s cut to the contact's window: the
    # window must change nothing but the cost.
    d = np.where(np.abs(depth) > 1e-9, depth, np.float32(0.0))
    gx = (shader._ay @ d) @ shader._dax.T
    gy = (shader._day @ d) @ shader._ax.T
    flat = (shader._ay @ np.tanh(np.maximum(d, 0) / np.float32(shader.flat_depth))) @ shader._ax.T
    inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
    terms = np.stack([-gx * inv, -gy * inv, inv - 1.0, flat], axis=-1)
    change = terms @ shader._mix
    change = cv2.resize(change, DIGIT_SHAPE[1::-1], interpolation=cv2.INTER_LINEAR)
    return np.clip(np.round(change + shader._bank_f32[pick]), 0, 255).astype(np.uint8)


def test_no_contact_is_the_noisy_real_background(shader: DigitShader) -> None:
    frame = shader.render(np.zeros((ROWS, COLS), np.float32))
    assert frame.shape == DIGIT_SHAPE and frame.dtype == np.uint8
    noise = frame.astype(np.float32) - shader.background
    assert abs(float(noise.mean())) < 0.2
    assert 0.5 * shader.noise < float(noise.std()) < 2 * shader.noise


def test_contact_changes_its_own_window_only() -> None:
    # Same seed, same noise draw: only the pressed top-left corner may differ.
    quiet = DigitShader(seed=1).render(np.zeros((ROWS, COLS), np.float32))
    pressed = DigitShader(seed=1).render(_press(2, 8, 2, 8))
    diff = np.abs(pressed.astype(int) - quiet.astype(int)).max(axis=2)
    changed_rows, changed_cols = np.nonzero(diff)
    assert diff.max() > 40
    # Row 0 of the grid is the image's top; taxel 8 ends at pixel 8 * 320 / 32 = 80, and the
    # blur reaches a few taxels further.
    assert changed_rows.max() < 130 and changed_cols.max() < 130
    assert diff[200:, :].max() == 0 and diff[:, 160:].max() == 0


def test_deeper_press_is_brighter(shader: DigitShader) -> None:
    means = [float(shader.render(_press(4, 28, 4, 20, d)).mean()) for d in (2e-5, 2e-4, 8e-4)]
    assert means[0] < means[1] < means[2]


@settings(max_examples=25, deadline=None)
@given(
    r0=st.integers(0, ROWS - 1),
    c0=st.integers(0, COLS - 1),
    h=st.integers(1, ROWS),
    w=st.integers(1, COLS),
    depth=st.floats(1e-7, 1e-4),
)
def test_window_matches_whole_frame_shading(
    shader: DigitShader, r0: int, c0: int, h: int, w: int, depth: float
) -> None:
    grid = _press(r0, min(r0 + h, ROWS), c0, min(c0 + w, COLS), depth)
    # Which noise frame the first draw after a reseed picks: the one a quiet frame returns.
    shader.reseed(7)
    quiet = shader.render(np.zeros_like(grid))
    (pick,) = [i for i in range(shader.noise_bank) if np.array_equal(shader._bank_u8[i], quiet)]
    shader.reseed(7)
    frame = shader.render(grid)
    expected = _whole_frame(shader, grid, pick)
    # Bilinear upsampling of the window alone clamps at its edge, where the change is within
    # the matrices' 1e-3 cut of zero: at most one grey level of rounding.
    assert np.abs(frame.astype(int) - expected.astype(int)).max() <= 1


@pytest.mark.parametrize("box", [(0, 32, 0, 24), (12, 20, 9, 15), (0, 3, 20, 24)])
@pytest.mark.parametrize(("depth", "grey_levels"), [(3e-5, 1), (2e-4, 3), (5e-4, 7)])
def test_coarse_shading_grid_matches_a_finer_one(
    box: tuple[int, ...], depth: float, grey_levels: int
) -> None:
    # The default stride is a speed choice that must not show much: the blur leaves little
    # finer. A sharp-edged box is the hardest case; the tasks' crowned contacts (0.1-0.8 mm)
    # differ by 1 grey level (squeeze) to 15 at one pixel of the sheared in-hand imprint.
    grid = _press(*box, depth=depth)
    coarse, fine = DigitShader(seed=2).render(grid), DigitShader(seed=2, stride=2).render(grid)
    assert np.abs(coarse.astype(int) - fine.astype(int)).max() <= grey_levels


@pytest.mark.parametrize("stride", [0, 3, 7])
def test_stride_must_divide_the_frame(stride: int) -> None:
    with pytest.raises(ValueError, match=f"divisor of both 320 and 240, got {stride}"):
        DigitShader(stride=stride)


def test_seeded_noise_is_reproducible() -> None:
    grid = _press(10, 20, 5, 15)
    a, b = DigitShader(seed=3), DigitShader(seed=3)
    frames_a = [a.render(grid) for _ in range(4)]
    assert all(np.array_equal(x, b.render(grid)) for x in frames_a)
    a.reseed(3)
    assert np.array_equal(a.render(grid), frames_a[0])
    assert not np.array_equal(DigitShader(seed=4).render(grid), frames_a[0])


def test_render_rejects_a_wrong_grid(shader: DigitShader) -> None:
    with pytest.raises(ValueError, match=r"expected depth \(32, 24\), got \(24, 32\)"):
        shader.render(np.zeros((COLS, ROWS)))
