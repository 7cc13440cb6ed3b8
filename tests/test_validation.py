"""Boundary checks: the finiteness test agrees with ``torch.isfinite`` on every input."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from tactile_zoo.validation import check_finite, check_images

_VALUES = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=32),
    st.sampled_from([float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38]),
)


@given(values=st.lists(_VALUES, min_size=1, max_size=64), dtype=st.sampled_from(["f32", "f16"]))
def test_check_finite_raises_exactly_when_an_entry_is_not_finite(
    values: list[float], dtype: str
) -> None:
    x = torch.tensor(values, dtype=torch.float32)
    if dtype == "f16":
        x = x.half()  # large float32 values become infinities: they must be caught too
    bad = int((~torch.isfinite(x)).sum())
    if bad:
        with pytest.raises(ValueError, match=f"got {bad} NaN/inf entries"):
            check_finite(x, "x")
    else:
        check_finite(x, "x")


def test_sums_that_overflow_are_not_mistaken_for_infinities() -> None:
    huge = torch.full((2, 3, 8, 8), 3.0e38)  # every entry finite, the sum is not
    assert not torch.isfinite(huge.sum())
    check_images(huge, "images")
    huge[1, 2, 3, 4] = float("nan")
    with pytest.raises(ValueError, match="images: expected finite values, got 1 NaN/inf"):
        check_images(huge, "images")
