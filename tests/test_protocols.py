from __future__ import annotations

import pytest

from tactile_zoo.protocols import InputSpec


def test_input_spec_is_frozen_and_serialisable() -> None:
    spec = InputSpec(channels=3, size=(224, 224), mean=(0.5,) * 3, std=(0.5,) * 3)
    with pytest.raises(AttributeError):
        spec.channels = 6  # type: ignore[misc]
    assert spec.to_dict()["size"] == [224, 224]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"channels": 0, "size": (1, 1)}, "channels"),
        ({"channels": 3, "size": (0, 4)}, "size"),
        ({"channels": 3, "size": (4, 4), "value_range": (1.0, 0.0)}, "value_range"),
        ({"channels": 3, "size": (4, 4), "mean": (0.5,), "std": (0.5,)}, "3 values"),
        ({"channels": 1, "size": (4, 4), "mean": (0.5,), "std": None}, "both"),
        ({"channels": 1, "size": (4, 4), "mean": (0.5,), "std": (0.0,)}, "positive"),
        ({"channels": 3, "size": (4, 4), "frame_stride": 0}, "frame_stride"),
        ({"channels": 3, "size": (4, 4), "color_order": "GRB"}, "color_order"),
        ({"channels": 3, "size": (4, 4), "crop_aspect": 0.0}, "crop_aspect"),
        ({"channels": 3, "size": (224, 224), "resize_shorter": 200}, "resize_shorter"),
    ],
)
def test_input_spec_rejects_inconsistent_values(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        InputSpec(**kwargs)
