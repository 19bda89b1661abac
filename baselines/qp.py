"""The small QP fallback of the barrier filters: one robot's problem through DAQP.

``daqp`` (from the ``baselines`` extra) is imported only when a problem needs it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["daqp_qp"]


def daqp_qp(
    u_nom: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> tuple[NDArray[np.float64], int]:
    """``min ||u - u_nom||^2`` s.t. ``a u <= b`` for one robot, by DAQP.

    The fallback of the closed-form barrier QP (``baselines.cbf``) for the rare rows
    it does not settle: more than two active constraints or degenerate geometry.

    Args:
        u_nom: ``(2,)`` [m/s] the nominal front-point velocity.
        a: ``(m, 2)`` constraint rows.
        b: ``(m,)`` [m^2/s] their bounds.

    Returns:
        ``(u, how)``: the solution and 3 when DAQP solved the problem; when it is
        infeasible, the solution with the bounds raised to ``max(b, 0)`` (the
        standing-still velocity is then feasible) and 4, or zeros and 4.
    """
    import daqp  # imported lazily: only degenerate or conflicting problems need it

    h = np.eye(2)
    lower = np.full(b.shape, -1e30)
    sense = np.zeros(b.shape, np.int32)
    # DAQP needs writable C-contiguous buffers; the batch arrays may be broadcast views.
    a = np.array(a, np.float64, order="C")
    b = np.array(b, np.float64)
    f = -np.array(u_nom, np.float64)
    x, _, flag, _ = daqp.solve(h, f, a, b, lower, sense)
    if flag == 1:
        return np.asarray(x, np.float64), 3
    x, _, flag, _ = daqp.solve(h, f, a, np.maximum(b, 0.0), lower, sense)
    if flag == 1:
        return np.asarray(x, np.float64), 4
    return np.zeros(2), 4
