"""The gel model and the DIGIT response over each task's force range (issue 22).

The forces are the tasks' own constants. In the in-hand tasks the grip (the normal load on the
gels) stays put while pressing: the press shows up as shear along the finger, per gel
``-m g / 2 + F / 2`` (measured in the sim on the touch experts' episodes: PressHold grip
26.55 N, shear -0.98 N + F / 2; Wipe grip 25.5 N, shear -0.25 N + F / 2).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tactile_zoo.sim.catalog import SIM_TASKS
from tactile_zoo.sim.digit import DigitShader
from tactile_zoo.sim.gel import GelModel
from tactile_zoo.sim.insertion import Insertion
from tactile_zoo.sim.scene import GEL_HALF
from tactile_zoo.sim.tasks import PressHold, TouchSqueeze, Wipe

#: A plate over the whole gel: ``<tactile>`` reports a uniform overlap.
PLATE = np.full((32, 24), 1e-4, np.float32)
NOISE = DigitShader().noise


@pytest.fixture(scope="module")
def shader() -> DigitShader:
    return DigitShader()


def peak_change(shader: DigitShader, depth: np.ndarray) -> float:
    """The statistic: mean of the top 1% of the background-subtracted change (grey levels,
    largest channel), the imprint's peak without the jitter of a single pixel."""
    shader.reseed(0)
    change = np.abs(shader.render(depth).astype(np.float32) - shader.background).max(axis=2)
    flat = change.ravel()
    n = flat.size // 100
    return float(np.partition(flat, -n)[-n:].mean())


def _squeeze(shader: DigitShader, gel: GelModel, force: float) -> float:
    return peak_change(shader, gel.indentation(PLATE, force))


def test_touch_squeeze_response_is_monotone_and_separates_window_and_crush(
    shader: DigitShader,
) -> None:
    task, gel = TouchSqueeze(), GelModel()
    forces = np.linspace(1.0, 12.0, 12)
    curve = [_squeeze(shader, gel, f) for f in forces]
    assert np.all(np.diff(curve) > 0), curve
    lo, hi = (_squeeze(shader, gel, f) for f in task.window)
    crush = _squeeze(shader, gel, task.crush)
    assert hi - lo >= 5 * NOISE, (lo, hi)
    assert crush - hi >= 5 * NOISE, (hi, crush)
    plate = [gel.indentation(PLATE, f) for f in (*task.window, task.crush)]
    assert pixel_difference(plate[0], plate[1]) >= 5 * NOISE
    assert pixel_difference(plate[1], plate[2]) >= 5 * NOISE


def centroid_row(shader: DigitShader, depth: np.ndarray) -> float:
    """The imprint's position along the finger: the |change|-weighted mean row (pixels)."""
    shader.reseed(0)
    change = np.abs(shader.render(depth).astype(np.float32) - shader.background).mean(axis=2)
    return float((change * np.arange(change.shape[0])[:, None]).sum() / change.sum())


def pixel_difference(depth_a: np.ndarray, depth_b: np.ndarray) -> float:
    """How far two noiseless frames differ where they differ: the 99th percentile over the
    frame (about a 28 x 28 pixel patch) of the largest channel's |difference|."""
    shader = DigitShader(noise=0.0)
    a, b = (shader.render(d).astype(np.float32) for d in (depth_a, depth_b))
    return float(np.percentile(np.abs(a - b).max(axis=2), 99))


@pytest.mark.parametrize(
    ("task", "grip", "weight"), [(PressHold(), 26.55, 0.98), (Wipe(), 25.5, 0.25)]
)
def test_press_response_through_shear_is_monotone_and_separates(
    shader: DigitShader, task: PressHold | Wipe, grip: float, weight: float
) -> None:
    # The press drags the imprint along the finger: its position is monotone in the press
    # force, and frames at the window's edges (and at the window's top and the crush limit)
    # differ by far more than the noise over a whole patch of pixels.
    gel = GelModel()

    def depth(f: float) -> np.ndarray:
        return gel.indentation(PLATE, grip, (-weight + f / 2, 0.0))

    forces = np.linspace(task.window[0] - 2.0, task.crush, 8)
    curve = [centroid_row(shader, depth(f)) for f in forces]
    assert np.all(np.diff(curve) > 0), curve
    lo, hi = task.window
    assert pixel_difference(depth(lo), depth(hi)) >= 5 * NOISE
    assert centroid_row(shader, depth(hi)) - centroid_row(shader, depth(lo)) >= 5
    assert pixel_difference(depth(hi), depth(task.crush)) >= 5 * NOISE
    assert centroid_row(shader, depth(task.crush)) - centroid_row(shader, depth(hi)) >= 5


def test_flat_plate_patch_grows_with_force_and_never_covers_at_task_forces() -> None:
    gel = GelModel()
    areas = [(gel.indentation(PLATE, f) > 0).mean() for f in (2.0, 6.0, 9.0)]
    depths = [gel.indentation(PLATE, f).max() for f in (2.0, 6.0, 9.0)]
    assert areas[0] < areas[1] < areas[2] < 1.0
    assert depths[0] < depths[1] < depths[2] < 2e-3


def test_foundation_carries_the_force() -> None:
    gel = GelModel()
    for force in (0.5, 6.0, 30.0):
        depth = gel.indentation(PLATE, force)
        assert float(
            np.clip(depth, 0, None).sum()
        ) * gel.stiffness * gel.taxel_area == pytest.approx(force, 1e-4)
    assert not gel.indentation(PLATE, 0.0).any()
    assert not gel.indentation(np.zeros_like(PLATE), 5.0).any()


def test_footprint_limits_the_contact() -> None:
    # A small object: only the taxels it overlaps can carry load, deepest where it is nearest.
    pen = np.zeros_like(PLATE)
    rr, cc = np.mgrid[:32, :24]
    bump = 3e-4 - ((rr - 8) ** 2 + (cc - 16) ** 2) * 3e-5
    pen[bump > 0] = bump[bump > 0]
    depth = GelModel().indentation(pen, 3.0)
    assert not (depth[pen == 0] > 0).any()
    assert np.unravel_index(depth.argmax(), depth.shape) == (8, 16)


def _sphere(radius: float = 4e-3, depth: float = 6e-4) -> np.ndarray:
    # <tactile>'s overlap of a sphere pressed off-centre (what the real samples show).
    z = np.linspace(-GEL_HALF[2], GEL_HALF[2], 32)[:, None] + 3e-3
    y = np.linspace(-GEL_HALF[1], GEL_HALF[1], 24)[None, :] - 2e-3
    return np.clip(depth - (z**2 + y**2) / (2 * radius), 0.0, None).astype(np.float32)


def _rim_and_core(depth: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The change of a noiseless frame, and its mean gradient magnitude on the contact's
    boundary (a 15-pixel band) and inside it (eroded by 21 pixels)."""
    shader = DigitShader(noise=0.0)
    change = shader.render(depth).astype(np.float32) - shader.background
    grad = np.hypot(*np.gradient(change, axis=(0, 1))).max(axis=2)
    contact = cv2.resize((depth > 0).astype(np.uint8), (240, 320), interpolation=cv2.INTER_NEAREST)
    band = np.ones((15, 15), np.uint8)
    rim = (cv2.dilate(contact, band) > 0) & ~(cv2.erode(contact, band) > 0)
    core = cv2.erode(contact, np.ones((21, 21), np.uint8)) > 0
    assert rim.any() and core.any()
    return change, float(grad[rim].mean()), float(grad[core].mean())


def test_sphere_imprint_has_a_lip_and_a_sharp_edge() -> None:
    depth = GelModel().indentation(_sphere(), 1.0)
    # The volume pressed out rises around the contact (negative indentation) ...
    assert depth.min() < -1e-5 and (depth > 0).any()
    change, rim, core = _rim_and_core(depth)
    # ... and the edge of the imprint is as steep as its inside (the real frames' rim/inside
    # gradient ratio is 0.4-1.6 by the same measure), with the background flat beyond.
    far = np.abs(change[-40:, :]).max()
    assert rim > 0.5 * core and rim > 20 * max(float(far), 0.05), (rim, core, far)


def test_plate_imprint_ends_inside_the_gel_with_an_edge() -> None:
    depth = GelModel().indentation(PLATE, 6.0)
    assert 0.2 < (depth > 0).mean() < 0.8
    change, rim, core = _rim_and_core(depth)
    assert rim > 1.2 * core, (rim, core)
    # Away from the imprint the frame is the background: not a uniform brightening.
    corners = np.abs(change[:20, :20]).max(), np.abs(change[-20:, -20:]).max()
    assert max(corners) < 1.0


def test_sphere_imprint_statistics_are_near_the_real_frames() -> None:
    # Real DIGIT frames (vocdex/digit-depth qt_images, 6 frames of a sphere pressed at
    # different places; not redistributable, so their numbers only, docs/sim.md): with the
    # per-pixel median of the six as the background, the change's mean |change| is 2.85-4.09
    # grey levels and the imprint (|change| > 8 after a 2-pixel blur) covers 4.4-9.2% of the
    # frame. The simulated sphere (4 mm radius, 1 N) lands in that range.
    depth = GelModel().indentation(_sphere(), 1.0)
    shader = DigitShader()
    shader.reseed(0)
    change = np.abs(shader.render(depth).astype(np.float32) - shader.background).mean(axis=2)
    extent = float((cv2.GaussianBlur(change, (0, 0), 2) > 8).mean())
    assert 0.044 <= extent <= 0.092, extent
    assert 2.85 <= float(change.mean()) <= 2 * 4.09, float(change.mean())


def test_shear_moves_the_imprint_along_the_drag() -> None:
    gel = GelModel()
    rows = np.arange(32)[:, None]
    still, dragged = gel.indentation(PLATE, 20.0), gel.indentation(PLATE, 20.0, (3.0, 0.0))
    centre = [float((d * rows).sum() / d.sum()) for d in (still, dragged)]
    assert centre[1] > centre[0] + 0.5


@pytest.mark.parametrize(
    ("name", "value"), [("stiffness", 0.0), ("crown_radius", -1.0), ("shear_stiffness", 0.0)]
)
def test_gel_rejects_non_positive_parameters(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"{name} must be > 0"):
        GelModel(**{name: value})


def test_indentation_rejects_a_wrong_grid() -> None:
    with pytest.raises(ValueError, match=r"expected penetration \(32, 24\), got \(24, 32\)"):
        GelModel().indentation(np.zeros((24, 32)), 1.0)


#: The tasks with a force window (Insertion has none: its force limit is the jam on the
#: socket's face, ``Insertion.jam``, not a squeeze of the gels).
WINDOW_TASKS = sorted(n for n in SIM_TASKS if SIM_TASKS[n] is not Insertion)


@pytest.mark.parametrize("name", WINDOW_TASKS)
def test_every_task_bounds_its_force_range_with_a_crush_limit(name: str) -> None:
    # The DIGIT response is checked over each task's whole force range: up to the window and
    # from its top to the crush limit, which every task with a window must therefore have.
    task = SIM_TASKS[name]()
    crush = float(task.crush)  # type: ignore[attr-defined]
    assert crush > task.window[1] > task.window[0] > 0
