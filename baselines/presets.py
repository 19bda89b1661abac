"""Controller presets: the factories behind the ``formation_env.controllers`` names.

Each factory is called as ``factory(env_or_task, **params)``: ``env_or_task`` is an env
of ``formation_env`` (any shell) or its ``TaskInfo``, and ``params`` override fields of
the preset's parameter dataclass by name (an unknown name raises ``ValueError`` listing
the valid ones).

Presets (parameter dataclass in brackets):

- ``vector_field``: the paper's Exp. 2, ``k = 0.2, eta = 1, epsilon = 6, mu = 0.1,
  eps_n = 1e-4`` (VectorFieldParams).
- ``vector_field_eps0``: Exp. 1, as above with ``epsilon = 0``; keeps the saddle
  (VectorFieldParams).
- ``vector_field_normalised``: Exp. 2's gains with ``k`` divided by each robot's graph
  degree (``degree_normalised=True``): the two-robot boundary condition for any degree
  (``docs/paper_findings.md``, section 5) (VectorFieldParams).
- ``khatib``: true gradient of eqs. (3) + (6), ``k = 0.2`` and Fig. 1's ``eta = 1000``
  rescaled to the task (KhatibParams).
- ``khatib_printed``: as ``khatib`` with the repulsion printed in eq. (8).
- ``cbf``: attractive node + barrier-certificate QP, ``gamma = 2`` (CBFParams).
"""

from __future__ import annotations

from typing import Any

from baselines.cbf import CBFParams
from baselines.controllers import (
    CBFController,
    KhatibController,
    VectorFieldController,
    make_params,
)
from baselines.khatib import KhatibParams
from baselines.vector_field import VectorFieldParams

__all__ = [
    "PRESETS",
    "cbf",
    "khatib",
    "khatib_printed",
    "vector_field",
    "vector_field_eps0",
    "vector_field_normalised",
]

PRESETS: dict[str, Any] = {
    "vector_field": VectorFieldParams(k=0.2, eta=1.0, epsilon=6.0, mu=0.1, eps_n=1e-4),
    "vector_field_eps0": VectorFieldParams(
        k=0.2, eta=1.0, epsilon=0.0, mu=0.1, eps_n=1e-4
    ),
    "vector_field_normalised": VectorFieldParams(
        k=0.2, eta=1.0, epsilon=6.0, mu=0.1, eps_n=1e-4, degree_normalised=True
    ),
    "khatib": KhatibParams(k=0.2, eta=1000.0, variant="gradient"),
    "khatib_printed": KhatibParams(k=0.2, eta=1000.0, variant="printed"),
    "cbf": CBFParams(k=0.2, gamma=2.0, mu=0.1, eps_n=1e-4),
}
"""Parameters of every preset."""


def vector_field(env_or_task: Any, **params: Any) -> VectorFieldController:
    """The paper's discontinuous vector field with Exp. 2's gains (``epsilon = 6``).

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: overrides of :class:`~baselines.vector_field.VectorFieldParams`
            fields.

    Returns:
        The controller.
    """
    p = make_params(VectorFieldParams, PRESETS["vector_field"], **params)
    return VectorFieldController(env_or_task, p, "vector_field")


def vector_field_eps0(env_or_task: Any, **params: Any) -> VectorFieldController:
    """The continuous vector field of Exp. 1 (``epsilon = 0``).

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: overrides of :class:`~baselines.vector_field.VectorFieldParams`
            fields.

    Returns:
        The controller.
    """
    p = make_params(VectorFieldParams, PRESETS["vector_field_eps0"], **params)
    return VectorFieldController(env_or_task, p, "vector_field_eps0")


def vector_field_normalised(env_or_task: Any, **params: Any) -> VectorFieldController:
    """The vector field of Exp. 2 with ``k`` divided by each robot's graph degree.

    Each robot's attraction is its mean edge error times ``k`` instead of the sum, so
    however many neighbours pull it, the repulsion's jump holds the circle ``r = d``
    whenever ``k E <= eta epsilon d`` (``E``: the largest edge error), as for two
    robots. On a two-robot team it is ``vector_field``.

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: overrides of :class:`~baselines.vector_field.VectorFieldParams`
            fields.

    Returns:
        The controller.
    """
    p = make_params(VectorFieldParams, PRESETS["vector_field_normalised"], **params)
    return VectorFieldController(env_or_task, p, "vector_field_normalised")


def khatib(env_or_task: Any, **params: Any) -> KhatibController:
    """Khatib's potential field (true gradient of (6)); ``variant="printed"`` gives (8).

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: overrides of :class:`~baselines.khatib.KhatibParams` fields.

    Returns:
        The controller.
    """
    p = make_params(KhatibParams, PRESETS["khatib"], **params)
    return KhatibController(env_or_task, p, "khatib")


def khatib_printed(env_or_task: Any, **params: Any) -> KhatibController:
    """Khatib's law with the repulsive term exactly as printed in eq. (8).

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: overrides of :class:`~baselines.khatib.KhatibParams` fields.

    Returns:
        The controller.
    """
    p = make_params(KhatibParams, PRESETS["khatib_printed"], **params)
    return KhatibController(env_or_task, p, "khatib_printed")


def cbf(env_or_task: Any, **params: Any) -> CBFController:
    """Barrier-certificate safety filter over the paper's attractive law.

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: overrides of :class:`~baselines.cbf.CBFParams` fields.

    Returns:
        The controller.
    """
    p = make_params(CBFParams, PRESETS["cbf"], **params)
    return CBFController(env_or_task, p, "cbf")


# An opt-in row: on teams up to six robots it acts as `vector_field` does (the same
# law for pairs), and its point shows on the crowds (docs/paper_findings.md, section
# 5), so the standard suite keeps one vector-field column;
# `formation-bench --controllers vector_field_normalised` runs it.
vector_field_normalised.standard_suite = False
