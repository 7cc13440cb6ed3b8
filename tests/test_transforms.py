from __future__ import annotations

from functools import cache
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import torchvision.transforms.v2.functional as TF
from hypothesis import given
from hypothesis import strategies as st

import tactile_zoo as tz
from tactile_zoo.assets import load_digit_frame
from tactile_zoo.protocols import InputSpec
from tactile_zoo.transforms import (
    BackgroundSubtraction,
    CenterCropAspect,
    FrameStack,
    TactilePipeline,
    ToFloat,
    ToPortrait,
    background_contact_message,
    estimate_background,
    for_encoder,
)

T3_MEAN = (0.42094, 0.44041, 0.44151)
T3_STD = (0.14661, 0.08972, 0.09041)

# Hand-made specs matching helper A's Sparsh and T3 encoders, so these tests stand alone.
SPARSH_SPEC = InputSpec(
    channels=6,
    size=(320, 240),
    value_range=(0.0, 1.0),
    needs_background=True,
    frame_stride=4,
    color_order="RGB",
    portrait=True,
    crop_aspect=4 / 3,
)
SPARSH_224_SPEC = InputSpec(
    channels=6, size=(224, 224), frame_stride=4, portrait=True, crop_aspect=4 / 3
)
T3_SPEC = InputSpec(
    channels=3,
    size=(224, 224),
    mean=T3_MEAN,
    std=T3_STD,
    needs_background=False,
    color_order="RGB",
    resize_shorter=256,
)
UNIT_TINY = {"ch": 32, "ch_mult": (1, 2), "num_res_blocks": 1, "attn_resolutions": ()}


@cache
def _spec(name: str) -> InputSpec:
    if name == "sparsh_like":
        return SPARSH_SPEC
    if name == "sparsh_224_like":
        return SPARSH_224_SPEC
    if name == "t3_like":
        return T3_SPEC
    if name == "unit":
        return tz.create_encoder("unit", **UNIT_TINY).input_spec
    if name == "unit_pm1":
        return tz.create_encoder("unit", input_range=(-1, 1), **UNIT_TINY).input_spec
    return tz.create_encoder(name).input_spec


SPEC_NAMES = ["sparsh_like", "sparsh_224_like", "t3_like", "unit", "unit_pm1", "sarl", "resnet18"]


@pytest.fixture()
def digit(digit_frames: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Six generated DIGIT contact frames ``(6, 320, 240, 3)`` and the tacto background, BGR uint8."""
    frames, background = digit_frames
    assert frames.shape == (6, 320, 240, 3) and background.shape == (320, 240, 3)
    return frames, background


def _unnormalise(x: torch.Tensor, spec: InputSpec) -> torch.Tensor:
    if spec.mean is None:
        return x
    mean = torch.tensor(spec.mean).view(1, -1, 1, 1)
    std = torch.tensor(spec.std).view(1, -1, 1, 1)
    return x * std + mean


# --------------------------------------------------------------------------- single steps


def test_background_subtraction_of_a_frame_with_itself_is_grey(digit) -> None:
    frames, _ = digit
    for frame in frames:
        out = BackgroundSubtraction("BGR", "RGB")(frame, frame.astype(np.float32))
        assert out.shape == (1, 3, 320, 240)
        assert torch.equal(out, torch.full_like(out, 0.5))
    pipe = for_encoder(SPARSH_SPEC, color_order="BGR")
    out = pipe(frames, background=frames[0])
    assert torch.equal(out[0], torch.full((6, 320, 240), 0.5))


def test_background_subtraction_never_wraps_uint8(digit) -> None:
    frames, background = digit
    darker = (frames[0] // 2).astype(np.uint8)
    out = BackgroundSubtraction("BGR", "BGR")(darker, background.astype(np.float32))
    reference = np.clip((darker.astype(np.int32) - background.astype(np.int32)) / 255 + 0.5, 0, 1)
    reference = torch.from_numpy(reference).permute(2, 0, 1)[None].float()
    assert (out - reference).abs().max() < 1e-6
    darker_px = torch.from_numpy(darker < background).permute(2, 0, 1)[None]
    assert darker_px.float().mean() > 0.9
    assert (out[darker_px] < 0.5).all()
    # The wrapping uint8 difference would put those pixels near white.
    wrapped = torch.from_numpy((darker - background).astype(np.float32) / 255).permute(2, 0, 1)
    assert wrapped[None][darker_px].mean() > 0.5


def test_background_is_the_mean_of_the_first_n_frames(digit) -> None:
    frames, _ = digit
    bg = estimate_background(frames, num_frames=4)
    assert bg.dtype == np.float32 and bg.shape == (320, 240, 3)
    np.testing.assert_allclose(bg, frames[:4].astype(np.float64).mean(0), atol=1e-4)
    pipe = for_encoder(SPARSH_SPEC, num_background_frames=50)
    np.testing.assert_allclose(pipe.estimate_background(frames), frames.mean(0), atol=1e-4)


def test_colour_order_is_swapped_only_when_needed() -> None:
    frame = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    frame[..., 0] = 255  # blue in BGR
    rgb = ToFloat("BGR", "RGB")(frame)
    assert rgb[:, 2].eq(1).all() and rgb[:, 0].eq(0).all()
    same = ToFloat("RGB", "RGB")(frame)
    assert same[:, 0].eq(1).all()
    diff = BackgroundSubtraction("BGR", "RGB")(frame, np.zeros((4, 4, 3), np.float32))
    assert diff[:, 2].eq(1).all() and diff[:, 0].eq(0.5).all()


def test_rejects_non_uint8_and_bad_shapes() -> None:
    to_float = ToFloat("RGB", "RGB")
    with pytest.raises(TypeError, match="uint8"):
        to_float(np.zeros((4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        to_float(np.zeros((4, 4), dtype=np.uint8))
    pipe = for_encoder(SPARSH_SPEC)
    with pytest.raises(ValueError, match="background="):
        pipe(np.zeros((320, 240, 3), np.uint8))
    with pytest.raises(ValueError, match=r"background: expected shape \(320, 240, 3\)"):
        pipe(np.zeros((320, 240, 3), np.uint8), background=np.zeros((240, 320, 3)))
    with pytest.raises(ValueError, match="cannot come from RGB sensor frames"):
        TactilePipeline(InputSpec(channels=6, size=(8, 8)))
    with pytest.raises(TypeError, match="InputSpec"):
        for_encoder(object())  # type: ignore[arg-type]


def test_frame_stack_orders_current_first_and_clips_at_the_start() -> None:
    x = torch.arange(6, dtype=torch.float32).view(6, 1, 1, 1)
    out = FrameStack(4)(x)
    assert out[:, 0].flatten().tolist() == [0, 1, 2, 3, 4, 5]
    assert out[:, 1].flatten().tolist() == [0, 0, 0, 0, 0, 1]


def test_portrait_and_aspect_crop() -> None:
    landscape = torch.rand(2, 3, 240, 320)
    portrait = ToPortrait()(landscape)
    assert portrait.shape == (2, 3, 320, 240)
    assert torch.equal(ToPortrait()(portrait), portrait)
    tall = torch.rand(1, 3, 400, 240)
    cropped = CenterCropAspect(4 / 3)(tall)
    assert cropped.shape == (1, 3, 320, 240)
    assert torch.equal(cropped, tall[:, :, 40:360])
    wide = torch.rand(1, 3, 320, 300)
    assert torch.equal(CenterCropAspect(4 / 3)(wide), wide[:, :, :, 30:270])


# --------------------------------------------------------------------------- per-encoder specs


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_output_shapes_and_ranges_match_each_spec(digit, name: str) -> None:
    frames, background = digit
    spec = _spec(name)
    pipe = for_encoder(spec, color_order="BGR")
    out = pipe.process_sequence(frames, background=background)
    assert out.shape == (6, spec.channels, *spec.size) and out.dtype == torch.float32
    raw = _unnormalise(out, spec)
    low, high = spec.value_range
    assert raw.min() >= low - 1e-5 and raw.max() <= high + 1e-5
    assert raw.std() > 1e-3  # the contact frames carry signal
    if spec.needs_background:
        # A frame minus itself is mid-range grey in every spec.
        grey = _unnormalise(pipe(background, background=background), spec)
        assert torch.allclose(grey, torch.full_like(grey, (low + high) / 2), atol=1e-6)


def test_sparsh_like_stacks_t_and_t_minus_stride(digit) -> None:
    frames, background = digit
    pipe = for_encoder(SPARSH_SPEC, color_order="BGR")
    seq = pipe.process_sequence(frames, background=background)
    single = pipe(frames, background=background)  # each frame stacked with itself
    assert torch.equal(single[:, :3], single[:, 3:])
    for t in range(6):
        assert torch.equal(seq[t, :3], single[t, :3])
        assert torch.equal(seq[t, 3:], single[max(t - 4, 0), :3])
    # Landscape recordings are rotated back to portrait before anything else.
    rotated = np.ascontiguousarray(np.rot90(frames, k=-1, axes=(1, 2)))
    rotated_bg = np.ascontiguousarray(np.rot90(background, k=-1))
    assert rotated.shape == (6, 240, 320, 3)
    out = pipe.process_sequence(rotated, background=rotated_bg)
    assert torch.allclose(out, seq, atol=1e-6)


def test_t3_like_matches_torchvision_resize_and_crop(digit) -> None:
    frames, _ = digit
    out = for_encoder(T3_SPEC, color_order="BGR")(frames)
    rgb = torch.from_numpy(frames[..., ::-1].copy()).permute(0, 3, 1, 2).float() / 255
    ref = TF.center_crop(TF.resize(rgb, [256], antialias=True), [224, 224])
    ref = TF.normalize(ref, list(T3_MEAN), list(T3_STD))
    assert out.shape == (6, 3, 224, 224)
    assert (out - ref).abs().max() < 1e-4
    # T3 sees raw frames: a background, if given, changes nothing.
    assert torch.equal(for_encoder(T3_SPEC)(frames, background=frames[0]), out)


def test_unit_keeps_bgr_and_range(digit) -> None:
    frames, background = digit
    spec = _spec("unit")
    assert spec.color_order == "BGR" and spec.size == (128, 160)
    out = for_encoder(spec, color_order="BGR")(frames[:1], background=background)
    out_rgb_src = for_encoder(spec, color_order="RGB")(
        frames[:1, ..., ::-1].copy(), background=background[..., ::-1].copy()
    )
    assert torch.equal(out, out_rgb_src)
    pm1 = for_encoder(_spec("unit_pm1"), color_order="BGR")(frames[:1], background=background)
    assert torch.allclose(pm1, out * 2 - 1, atol=1e-6)


# --------------------------------------------------------------------------- sequence access


@pytest.mark.parametrize("name", ["sparsh_like", "t3_like", "resnet18"])
def test_sequence_stream_and_random_access_agree(digit, tmp_path: Path, name: str) -> None:
    frames, background = digit
    pipe = for_encoder(_spec(name), color_order="BGR")
    bg = background.astype(np.float32)
    seq = pipe.process_sequence(frames, background=bg)

    stream = pipe.stream(background=bg)
    assert stream.ready
    streamed = torch.cat([stream(f) for f in frames])
    torch.testing.assert_close(streamed, seq, atol=1e-6, rtol=0)

    with h5py.File(tmp_path / "ep.hdf5", "w") as f:
        f.create_dataset("tactile", data=frames)
    order = [5, 0, 3, 3, 1]
    with h5py.File(tmp_path / "ep.hdf5", "r") as f:
        from_h5 = pipe.process_at(f["tactile"], order, background=bg)
    torch.testing.assert_close(from_h5, seq[order], atol=1e-6, rtol=0)
    torch.testing.assert_close(pipe.process_at(frames, 4, bg), seq[4:5], atol=1e-6, rtol=0)
    at = pipe.process_at(torch.from_numpy(frames), np.array([2, 5]), bg)
    torch.testing.assert_close(at, seq[[2, 5]], atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match=r"in \[0, 6\)"):
        pipe.process_at(frames, [6], bg)


def test_stream_accumulates_blanks_and_resets(digit) -> None:
    frames, background = digit
    pipe = for_encoder(SPARSH_SPEC, color_order="BGR", num_background_frames=2)
    sequence = np.concatenate([background[None], frames])
    expected = pipe.process_sequence(sequence)  # background = mean of its first two frames
    np.testing.assert_allclose(
        pipe.estimate_background(sequence), sequence[:2].astype(np.float64).mean(0), atol=1e-4
    )
    stream = pipe.stream()
    assert not stream.ready
    with pytest.raises(ValueError, match="add_blank"):
        stream(frames[0])
    assert not stream.add_blank(sequence[0])
    assert stream.add_blank(sequence[1])
    assert stream.add_blank(frames[3])  # ignored: the background is complete
    np.testing.assert_allclose(stream.background, pipe.estimate_background(sequence))
    out = torch.cat([stream(f) for f in sequence])
    assert torch.allclose(out, expected, atol=1e-6)
    stream.reset()
    assert not stream.ready and stream.num_blank == 0
    stream.add_blank(sequence[0])
    stream.add_blank(sequence[1])
    first = stream(sequence[4])
    assert torch.equal(first[:, :3], first[:, 3:])  # history restarted: stacked with itself


@given(batch=st.integers(1, 4), name=st.sampled_from(SPEC_NAMES))
def test_batched_call_shapes(batch: int, name: str) -> None:
    spec = _spec(name)
    frames = np.random.default_rng(batch).integers(0, 256, (batch, 40, 30, 3), dtype=np.uint8)
    out = for_encoder(spec)(frames, background=frames[0])
    assert out.shape == (batch, spec.channels, *spec.size)
    if spec.needs_background:
        assert torch.allclose(out[0], for_encoder(spec)(frames[0], background=frames[0])[0])


def test_pipeline_from_spec_on_the_bundled_digit_frame() -> None:
    enc = tz.create_encoder("resnet18")
    frame = load_digit_frame()
    assert frame.shape == (320, 240, 3) and frame.dtype == np.uint8
    background = estimate_background(frame[None])
    x = for_encoder(enc, color_order="BGR")(frame, background=background)
    assert x.shape == (1, 3, 224, 224) and x.dtype == torch.float32
    unnormalised = _unnormalise(x, enc.input_spec)
    assert unnormalised.min() >= -1e-5 and unnormalised.max() <= 1 + 1e-5
    assert torch.allclose(unnormalised, torch.full_like(unnormalised, 0.5), atol=1e-6)


# --------------------------------------------------------------------------- background warnings

BG_SPEC = InputSpec(channels=3, size=(16, 16), needs_background=True, color_order="RGB")


def _frames(t: int) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (t, 20, 16, 3), dtype=np.uint8)


def test_contact_in_the_background_frames_warns_once_naming_the_setting(
    caplog: pytest.LogCaptureFixture,
) -> None:
    pipeline = TactilePipeline(BG_SPEC, num_background_frames=10)
    gripper = np.zeros(30, dtype=bool)
    gripper[6:20] = True
    with caplog.at_level("WARNING", logger="tactile_zoo.transforms"):
        pipeline.process_sequence(_frames(30), gripper_closed=gripper, name="ep3.hdf5 left")
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1
    assert warnings[0].startswith("ep3.hdf5 left: the gripper is closed from frame 6")
    assert "num_background_frames=10" in warnings[0] and "at most 6" in warnings[0]


def test_blank_background_frames_or_a_given_background_do_not_warn(
    caplog: pytest.LogCaptureFixture,
) -> None:
    pipeline = TactilePipeline(BG_SPEC, num_background_frames=10)
    gripper = np.zeros(30, dtype=bool)
    gripper[10:20] = True  # closes right after the background frames
    with caplog.at_level("WARNING", logger="tactile_zoo.transforms"):
        pipeline.process_sequence(_frames(30), gripper_closed=gripper)
        gripper[0] = True  # an explicit background is not estimated from the sequence
        pipeline.process_sequence(_frames(30), np.zeros((20, 16, 3)), gripper_closed=gripper)
    assert not [r for r in caplog.records if r.levelname == "WARNING"]
    with pytest.raises(ValueError, match=r"one flag per frame, shape \(30,\)"):
        pipeline.process_sequence(_frames(30), gripper_closed=gripper[:5])


@given(st.integers(1, 40), st.integers(0, 40), st.integers(1, 50))
def test_background_contact_message_finds_the_first_closed_frame(
    t: int, first_closed: int, n: int
) -> None:
    gripper = np.arange(t) >= first_closed
    message = background_contact_message(gripper, n, "where")
    expected = first_closed < min(t, n)
    assert (message is not None) == expected
    if expected:
        assert f"from frame {first_closed} on" in message
