"""Pluggable robot dynamics: the registry and the :class:`Dynamics` interface.

A dynamics model turns the env's normalised actions into motion. It owns, for one
step of every robot of every environment:

* the action -> command map (``A^-1(theta)`` for front-point actions, eq. 22),
* the command delay line, its limits (wheel speeds, accelerations) and its noise,
* the integrator, and
* any state of its own beyond the pose (``extra_state``, e.g. wheel speeds).

Each model lives in its own module with a compiled kernel (numba) and a frozen
:class:`Params` dataclass of its parameters (units and bounds in the fields' metadata,
checked when built, packed into the vector the kernel reads), and registers itself by
name; another package's models come from the ``formation_env.dynamics`` entry-point
group. ``dynamics=<name>`` then works in every shell, and :func:`dynamics_models` lists
the names. See ``docs/extending.md`` for a recipe.
"""

from __future__ import annotations

# The built-in models register themselves on import (submodules: no self-import).
import formation_env.dynamics.point  # noqa: F401,I001
import formation_env.dynamics.unicycle  # noqa: F401
import formation_env.dynamics.unicycle_accel  # noqa: F401
from formation_env.dynamics.base import (
    ENTRY_POINT_GROUP,
    Dynamics,
    dynamics_models,
    get_dynamics,
    register_dynamics,
)
from formation_env.dynamics.params import Params, param

__all__ = [
    "Dynamics",
    "Params",
    "param",
    "register_dynamics",
    "dynamics_models",
    "get_dynamics",
    "ENTRY_POINT_GROUP",
]
