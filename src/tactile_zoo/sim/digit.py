"""A simulated DIGIT: gel indentation -> a raw DIGIT frame, in numpy.

The footprint comes from MuJoCo's ``<tactile>`` sensor (penetration at each taxel of the gel's
taxel grid), the magnitude from the solver's contact force on the gel (normal and shear):
:class:`tactile_zoo.sim.gel.GelModel` turns them into the indentation of a crowned gel on a
Winkler foundation, whose contact patch, depth and rim grow with force.

:class:`DigitShader` turns the ``(32, 24)`` depth grid into a ``(320, 240, 3)`` uint8 BGR
frame, the shape and colour order digit-interface returns, so the library's own preprocessing
applies unchanged:

1. upsample to a coarse pixel grid (a quarter of the frame's resolution) with separable
   Gaussian interpolation matrices, which also blur like an elastomer
   (``D = Ay @ depth @ Ax.T``), and take the slopes from the matrices' analytic derivatives;
2. shade the normals ``(-gx, -gy, 1)`` with three grazing lights 120 degrees apart, one per
   colour channel, as a DIGIT's three LEDs light the gel from the sides;
3. add a term in depth (a flat face pressed uniformly has no slopes, only a brighter gel;
   it rises over the gel's whole ~2 mm indentation range), upsample the change bilinearly to the frame and add it to the bundled real
   no-contact DIGIT frame plus seeded noise drawn from a precomputed bank.

The result is plausible, not calibrated against a real sensor (docs/sim.md compares it with a
real frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..assets import load_digit_frame

#: Raw DIGIT frame shape (H, W, 3), portrait, BGR.
DIGIT_SHAPE = (320, 240, 3)


def _interp_matrices(n_out: int, n_in: int, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Row-normalised Gaussian weights mapping ``n_in`` taxels to ``n_out`` pixels, and their
    derivative per pixel, both ``(n_out, n_in)`` float32; ``sigma`` in taxel pitches."""
    centres = (np.arange(n_out) + 0.5) * n_in / n_out - 0.5
    diff = centres[:, None] - np.arange(n_in)[None, :]
    w = np.exp(-0.5 * (diff / sigma) ** 2)
    total = w.sum(axis=1, keepdims=True)
    a = w / total
    # d/dpixel of w/sum(w); d(centre)/d(pixel) = n_in / n_out.
    dw = -diff / sigma**2 * w * (n_in / n_out)
    da = (dw * total - w * dw.sum(axis=1, keepdims=True)) / total**2
    # Far tails would make float32 denormals downstream, which slow every product ~50x; the
    # zeros also let render() work on the contact's window only.
    a[a < 1e-3 * a.max()] = 0.0
    da[np.abs(da) < 1e-3 * np.abs(da).max()] = 0.0
    return a.astype(np.float32), da.astype(np.float32)


def _reach(a: np.ndarray, da: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Per taxel: first pixel and one past the last pixel its (nonzero) weights touch.
    support = (a != 0) | (da != 0)
    first = support.argmax(axis=0)
    last = support.shape[0] - support[::-1].argmax(axis=0)
    return first, last


@dataclass
class DigitShader:
    """Shades a taxel depth grid into a raw DIGIT frame.

    Attributes:
        grid: Taxel grid ``(rows along the finger, columns across)``.
        pitch: Taxel pitch (m); sets the slope scale.
        blur: Gel blur, 1 sigma in taxel pitches.
        gain: Contrast of the slope shading (1 = Lambertian change).
        flat_gain: Largest brightening of a pressed area (grey levels), the flat-contact term
            ``flat_gain * tanh(depth / flat_depth)``: about linear in depth up to half of
            ``flat_depth`` and still rising at 2 mm, so a plate pressed over the whole gel
            does not saturate over the tasks' forces (:mod:`tactile_zoo.sim.gel`).
        flat_depth: Depth scale (m) of the flat-contact term.
        elevation_deg: Elevation of the three lights above the gel plane.
        noise: Standard deviation of the sensor noise (grey levels).
        seed: Seeds the noise bank and its draws.
        noise_bank: Number of precomputed noise frames.
        stride: Frame pixels per shading pixel. The shading runs on a coarser grid and is
            upsampled bilinearly: at the default 4 (80 x 60) the default blur spans 2 shading
            pixels (1 sigma), so a finer grid adds little. Against stride 2 the
            frames differ by one grey level for a squeezed plate, by up to 15 at single
            pixels of a sheared in-hand imprint and by 7 for a sharp-edged 0.5 mm box, at
            about 2/3 of the cost.
    """

    grid: tuple[int, int] = (32, 24)
    pitch: float = 0.02 / 31
    blur: float = 0.8
    gain: float = 5.0
    flat_gain: float = 250.0
    flat_depth: float = 5.0e-4
    elevation_deg: float = 25.0
    noise: float = 1.5
    seed: int = 0
    noise_bank: int = 8
    stride: int = 4
    background: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.background = load_digit_frame().astype(np.float32)
        if self.background.shape != DIGIT_SHAPE:
            raise ValueError(
                f"bundled DIGIT frame: expected {DIGIT_SHAPE}, got {self.background.shape}"
            )
        if self.stride < 1 or DIGIT_SHAPE[0] % self.stride or DIGIT_SHAPE[1] % self.stride:
            raise ValueError(
                f"DigitShader: stride must be a positive divisor of both {DIGIT_SHAPE[0]} and "
                f"{DIGIT_SHAPE[1]}, got {self.stride}"
            )
        h, w = DIGIT_SHAPE[0] // self.stride, DIGIT_SHAPE[1] // self.stride
        self._ay, self._day = _interp_matrices(h, self.grid[0], self.blur)
        self._ax, self._dax = _interp_matrices(w, self.grid[1], self.blur)
        self._row_reach = _reach(self._ay, self._day)
        self._col_reach = _reach(self._ax, self._dax)
        # Slopes: depth change per pixel -> per metre of gel surface.
        px = self.pitch * self.grid[0] / h
        self._day /= px
        self._dax /= px
        el = np.deg2rad(self.elevation_deg)
        # One light per BGR channel: blue, green, red LEDs 120 degrees apart.
        az = np.deg2rad([210.0, 90.0, 330.0])
        self._lights = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full(3, np.sin(el))], axis=1
        ).astype(np.float32)
        # (4, 3): slope terms through the lights at the shading gain, then the flat term.
        self._mix = np.concatenate(
            [np.float32(127.5 * self.gain) * self._lights.T, np.full((1, 3), self.flat_gain)]
        ).astype(np.float32)
        self.reseed(self.seed)

    def reseed(self, seed: int) -> None:
        """Restart the noise draws (and rebuild the bank) from ``seed``."""
        self._rng = np.random.default_rng(seed)
        noise = self._rng.standard_normal((self.noise_bank, *DIGIT_SHAPE), dtype=np.float32)
        noisy = np.clip(self.background + noise * np.float32(self.noise), 0, 255)
        # The bank twice: uint8 frames returned as they are where nothing touches, float32
        # ones to add a contact's change to.
        self._bank_u8 = np.round(noisy).astype(np.uint8)
        self._bank_f32 = noisy

    def render(self, depth: np.ndarray) -> np.ndarray:
        """``depth``: ``(rows, cols)`` gel indentation (m; negative: raised) on the taxel grid,
        row 0 at the top of the image -> ``(320, 240, 3)`` uint8 BGR frame."""
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != tuple(self.grid):
            raise ValueError(f"DigitShader.render: expected depth {self.grid}, got {depth.shape}")
        pick = int(self._rng.integers(self.noise_bank))
        out = self._bank_u8[pick].copy()
        # Sub-nanometre depths change nothing visible but would underflow to denormals.
        # Negative depths are gel raised above its rest surface (the lip around a contact).
        depth = np.where(np.abs(depth) > 1e-9, depth, np.float32(0.0))
        rows, cols = np.nonzero(depth.any(axis=1))[0], np.nonzero(depth.any(axis=0))[0]
        if rows.size == 0:
            return out
        # The pixel window the contact's taxels reach through the blur.
        r0, r1 = self._row_reach[0][rows[0]], self._row_reach[1][rows[-1]]
        c0, c1 = self._col_reach[0][cols[0]], self._col_reach[1][cols[-1]]
        ay, day = self._ay[r0:r1], self._day[r0:r1]
        ax, dax = self._ax[c0:c1], self._dax[c0:c1]
        left = ay @ depth
        gx = left @ dax.T
        gy = (day @ depth) @ ax.T
        flat = (ay @ np.tanh(np.maximum(depth, 0) / np.float32(self.flat_depth))) @ ax.T
        inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
        # Per pixel (n . l - l_z) for each channel's light plus the flat term, as one product
        # (H*W, 4) @ (4, 3) that writes the frame's own (H, W, 3) layout; n = (-gx, -gy, 1)/|.|.
        terms = np.empty((*gx.shape, 4), dtype=np.float32)
        terms[..., 0] = -gx * inv
        terms[..., 1] = -gy * inv
        terms[..., 2] = inv - 1.0
        terms[..., 3] = flat
        change = (terms.reshape(-1, 4) @ self._mix).reshape(*gx.shape, 3)
        y0, y1, x0, x1 = (self.stride * i for i in (r0, r1, c0, c1))
        change = np.asarray(
            cv2.resize(change, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR), np.float32
        )
        # Adding into uint8 saturates at 0 and 255.
        out[y0:y1, x0:x1] = cv2.add(change, self._bank_f32[pick][y0:y1, x0:x1], dtype=cv2.CV_8U)
        return out
