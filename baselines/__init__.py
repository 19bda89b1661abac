"""Analytic controllers for formation-env, and the paper reproduced.

Pure laws on arrays (batch-first, physical units, no env, no randomness):

- :mod:`baselines.vector_field`: the paper's attractive node plus scaled unstable focus,
  eqs. (9), (10), (22), with Prop. 2's ``epsilon``;
- :mod:`baselines.khatib`: artificial potential fields with Khatib's repulsion, eqs.
  (3)-(8), as the true gradient or as printed in (8);
- :mod:`baselines.cbf`: a barrier-certificate safety filter over the attractive law.

:mod:`baselines.controllers` wraps them as ``formation_env`` controllers and
:mod:`baselines.presets` names the presets the benchmark loads (``vector_field``,
``vector_field_eps0``, ``khatib``, ``cbf``). :mod:`baselines.paper` holds the two-robot
analysis, the Filippov integrator and the ``formation-paper`` command.
"""

from baselines.cbf import CBFParams, cbf_control
from baselines.khatib import KhatibParams, khatib_control
from baselines.vector_field import VectorFieldParams, vector_field_control

__all__ = [
    "CBFParams",
    "KhatibParams",
    "VectorFieldParams",
    "cbf_control",
    "khatib_control",
    "vector_field_control",
]
