"""The compiled kernels' index constants: one list each, consecutive, unique."""

from __future__ import annotations

import pytest

import formation_env.kernel as kernel
from formation_env._columns import Columns


def test_columns_number_entries_in_order_with_widths():
    cols = Columns()
    assert [cols(), cols(2), cols()] == [0, 1, 3]
    assert cols.size == 4


@pytest.mark.parametrize("width", [0, -1, 1.5, True, "2"])
def test_columns_refuse_a_bad_width_and_change_nothing(width):
    cols = Columns()
    cols()
    with pytest.raises(ValueError, match="width must be a positive integer"):
        cols(width)
    assert cols.size == 1


@pytest.mark.parametrize("prefix", ["T_", "A_", "M_"])
def test_each_kernel_vector_is_numbered_0_to_size(prefix):
    values = {
        name: value
        for name, value in vars(kernel).items()
        if name.startswith(prefix) and name != prefix + "SIZE"
    }
    assert sorted(values.values()) == list(range(getattr(kernel, prefix + "SIZE")))


def test_terminated_and_truncated_stay_adjacent():
    # The core reads them as one slice from M_TERMINATED.
    assert kernel.M_TRUNCATED == kernel.M_TERMINATED + 1
