"""Index constants of the compiled kernels' packed vectors, from one list each.

The kernels keep state and parameters in packed float64 vectors and columns (the
task parameters ``T_*``, the episode accumulators ``A_*``, the metrics ``M_*``):
every array argument costs the dispatcher time on each call, so there are few
arrays with named columns rather than many arrays. A :class:`Columns` hands out the
indices of one such vector in declaration order, so a new entry is one line and
the vector's size follows::

    _m = Columns()
    M_ERROR = _m()          # one column
    M_POINT = _m(2)         # two columns (x, y): the first index
    M_SIZE = _m.size        # 3

The constants stay plain module-level ``int`` globals, which numba reads as
compile-time constants and which other modules import by name.
"""

from __future__ import annotations

__all__ = ["Columns"]


class Columns:
    """Consecutive column indices of one packed vector, in declaration order.

    Attributes:
        size: the number of columns declared so far (the vector's length once all
            are declared).
    """

    def __init__(self) -> None:
        self.size = 0

    def __call__(self, width: int = 1) -> int:
        """Declare the next ``width`` columns.

        Args:
            width: how many consecutive columns the entry spans (1 for a scalar,
                2 for an ``(x, y)`` pair).

        Returns:
            The index of the entry's first column.

        Raises:
            ValueError: ``width`` is not a positive integer (nothing is declared).
        """
        if isinstance(width, bool) or not isinstance(width, int) or width < 1:
            raise ValueError(
                f"width must be a positive integer (columns of one entry), got {width!r}"
            )
        start = self.size
        self.size += width
        return start
