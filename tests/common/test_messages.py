"""NDArray payload checks: every bad array is a ValueError, whatever numpy would raise."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.messages import NDArray


def test_round_trip_keeps_values_dtype_and_shape() -> None:
    a = np.arange(6, dtype=np.int64).reshape(2, 3)
    back = NDArray.of(a, dtype=np.int64).to_numpy()
    assert back.dtype == np.int64 and back.shape == (2, 3)
    np.testing.assert_array_equal(back, a)


@pytest.mark.parametrize("dtype", ["zz", "", "[('a', '<f8')]"])
def test_unknown_dtype_strings_are_value_errors(dtype: str) -> None:
    with pytest.raises(ValueError, match="not a numpy dtype"):
        NDArray(data=b"\x00" * 8, dtype=dtype, shape=(1,)).to_numpy()


@pytest.mark.parametrize("dtype", ["|V8", "<M8[s]", "<c16", "|S8"])
def test_non_numeric_dtypes_are_value_errors(dtype: str) -> None:
    with pytest.raises(ValueError, match="not numeric"):
        NDArray(data=b"\x00" * 16, dtype=dtype, shape=(1,)).to_numpy()


def test_bytes_that_disagree_with_the_shape_are_value_errors() -> None:
    with pytest.raises(ValueError, match="elements but shape"):
        NDArray(data=b"\x00" * 16, dtype="<f8", shape=(3,)).to_numpy()
