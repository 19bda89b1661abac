"""Checks of single values: numbers, choices, seeds, actions and initial poses.

The one place that says what a real number, a bounded quantity, an integer, a seed or
an action array is. :mod:`formation_env.config` checks the env's keyword arguments with
these, each dynamics model's ``Params`` its own fields, and every shell its actions
(``real_array``, ``check_actions``). Each check either returns the value in a canonical
form (Python ``float``/``int``, float64 arrays) or raises ``ValueError`` naming the
value and the fix; none changes anything.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from formation_env.scenarios import MAX_LENGTH

__all__ = [
    "is_real",
    "number",
    "bounded",
    "choice",
    "integer",
    "validate_seed",
    "real_array",
    "check_actions",
    "check_initial_state",
    "MAX_WEIGHT",
]

MAX_WEIGHT = 1e9
"""Bound of each reward weight and noise level (rewards stay finite when summed)."""


def is_real(value: Any) -> bool:
    """A real number that is not a bool (``True`` is no duration) nor a string."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def number(name: str, value: Any) -> float:
    """``value`` as a Python float if it is a real number, else refuse it.

    Raises:
        ValueError: naming ``name``, the value and its type (strings and bools get a
            hint).
    """
    if not is_real(value):
        hint = ""
        if isinstance(value, str):
            hint = f"; write {name}={value.strip()} (a number, not a string)"
        elif isinstance(value, (bool, np.bool_)):
            hint = "; booleans are not numbers here"
        raise ValueError(
            f"{name} must be a real number, got {name} = {value!r} "
            f"({type(value).__name__}){hint}"
        )
    return float(value)


def bounded(
    name: str, value: Any, positive: bool, upper: float, unit: str = ""
) -> float:
    """A finite number in ``(0, upper]`` (or ``[0, upper]``) with its unit in errors.

    Args:
        name: the keyword's name, for the message.
        value: the value given.
        positive: refuse 0 (else 0 is allowed).
        upper: the largest value allowed, in ``unit``.
        unit: the unit as printed after a number (``" m/s"``; ``""`` for none).

    Raises:
        ValueError: not a real number, not finite, or out of bounds.
    """
    x = number(name, value)
    low_ok = x > 0 if positive else x >= 0
    if not (math.isfinite(x) and low_ok and x <= upper):
        what = "positive" if positive else ">= 0"
        raise ValueError(
            f"{name} must be {what} and finite, at most {upper:g}{unit}, got "
            f"{name} = {value!r}"
        )
    return x


def choice(name: str, value: Any, options: tuple) -> Any:
    """``value`` if it is one of ``options`` (never a bool), else refuse it."""
    try:
        known = value in options
    except TypeError:  # unhashable or uncomparable: certainly not an option
        known = False
    if not known or isinstance(value, (bool, np.bool_)):
        raise ValueError(
            f"{name} must be one of {list(options)}, got {name} = {value!r}"
        )
    return value


def integer(name: str, value: Any, low: int, high: int | None = None) -> int:
    """``value`` as a Python int in ``[low, high]`` (no bools, no floats)."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, np.integer))
        or value < low
        or (high is not None and value > high)
    ):
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be an integer {bound}, got {name} = {value!r}")
    return int(value)


def validate_seed(seed: Any, num_envs: int = 1) -> list[int] | None:
    """Check a ``reset`` seed and expand it to one seed per environment.

    Only integers are seeds: ``5.0``, ``True`` and ``"5"`` are refused alike (a float
    or a string would have to be rounded or parsed, and a bool is no seed).

    Args:
        seed: ``None``, a non-negative integer ``s`` (environment ``b`` gets ``s + b``)
            or a sequence of ``num_envs`` non-negative integers.
        num_envs: number of environments.

    Returns:
        ``None`` for ``None``, else ``num_envs`` Python ints.

    Raises:
        ValueError: anything else, naming the value and the fix. Nothing is changed,
            so a core that calls this before touching its generators keeps a failed
            ``reset`` side-effect free.
    """
    if seed is None:
        return None
    fix = f"pass a non-negative int, or a list of {num_envs} of them"

    def one(value: Any, what: str) -> int:
        if (
            isinstance(value, (bool, np.bool_))
            or not isinstance(value, (int, np.integer))
            or value < 0
        ):
            raise ValueError(
                f"{what} must be a non-negative integer, got {value!r} "
                f"({type(value).__name__}); {fix}"
            )
        return int(value)

    if isinstance(seed, (int, np.integer, bool, np.bool_, float, np.floating, str)):
        first = one(seed, "seed")
        if first + num_envs - 1 >= 2**63:
            raise ValueError(f"seed {seed} + {num_envs - 1} exceeds 2**63 - 1; {fix}")
        return [first + b for b in range(num_envs)]
    if isinstance(seed, np.ndarray) and seed.ndim != 1:
        raise ValueError(f"seed array must be 1-D, got shape {seed.shape}; {fix}")
    try:
        seeds = list(seed)
    except TypeError:
        raise ValueError(
            f"seed must be an integer or a sequence, got {seed!r}; {fix}"
        ) from None
    if len(seeds) != num_envs:
        raise ValueError(f"seed must hold {num_envs} seeds, got {len(seeds)}; {fix}")
    return [one(s, f"seed[{b}]") for b, s in enumerate(seeds)]


def _real_items(items: list | tuple) -> bool:
    """No bool, string or other non-number inside a (nested) list of actions."""
    for item in items:
        if isinstance(item, np.ndarray):
            if item.dtype.kind not in "fiu":
                return False
        elif isinstance(item, (list, tuple)):
            if not _real_items(item):
                return False
        elif isinstance(item, (bool, np.bool_)) or not isinstance(
            item, (int, float, np.integer, np.floating)
        ):
            return False
    return True


def real_array(value: Any, what: str = "actions") -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers only, else refuse it.

    The one conversion every shell applies to actions: ints and floats (Python or
    numpy) pass; bools, strings, complex numbers, ragged nests and other objects are
    refused alike, in every shell (``np.asarray(..., dtype=float)`` would silently
    parse ``"0.5"`` and take ``True`` as 1).

    Raises:
        ValueError: naming ``what`` and the value.
    """
    if type(value) is np.ndarray and value.dtype.kind in "fiu":
        return value.astype(np.float64, copy=False)  # the usual call: nothing to parse
    if isinstance(value, (list, tuple)) and not _real_items(value):
        # numpy would promote [True, 0.5] to floats: look at the items themselves.
        raise ValueError(
            f"{what} must be real numbers (int or float), got {value!r}; bools, "
            f"strings and objects are not actions"
        )
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged
        raise ValueError(
            f"{what} must be real numbers, got {value!r} ({error})"
        ) from None
    if arr.dtype.kind == "c":
        raise ValueError(
            f"{what} must be real numbers, got complex values; pass the real part "
            f"(np.real(...)) if that is what you meant"
        )
    if arr.dtype.kind not in "fiu":
        raise ValueError(
            f"{what} must be real numbers (int or float), got dtype {arr.dtype} "
            f"({value!r}); bools, strings and objects are not actions"
        )
    return arr.astype(np.float64, copy=False)


def check_actions(
    actions: Any, num_envs: int, n_agents: int, names: list[str] | None = None
) -> np.ndarray:
    """Check an action array without changing anything; return it as float64.

    Args:
        actions: ``(num_envs, n_agents, 2)`` real numbers (``(n_agents, 2)`` when
            ``num_envs == 1``).
        num_envs: number of environments.
        n_agents: robots per environment.
        names: agent names for messages (default ``robot_<i>``).

    Returns:
        A float64 array ``(num_envs, n_agents, 2)`` (a view of the input if it was one).

    Raises:
        ValueError: complex, non-numeric, wrong shape, NaN or inf, naming the
            environment and robot.
    """
    arr = real_array(actions, "actions")
    expected = (num_envs, n_agents, 2)
    if arr.shape == (n_agents, 2) and num_envs == 1:
        arr = arr[None]
    if arr.shape != expected:
        raise ValueError(
            f"actions must have shape {expected} (num_envs, n_agents, 2), got "
            f"{arr.shape}"
        )
    if not np.isfinite(np.add.reduce(arr, axis=None)):
        finite = np.isfinite(arr)
        if not finite.all():
            b, i = np.argwhere(~finite.all(axis=-1))[0]
            name = names[i] if names is not None else f"robot_{i}"
            raise ValueError(
                f"action of {name} (environment {b}) is not finite: "
                f"{arr[b, i].tolist()}; actions must be finite numbers in [-1, 1]"
            )
    return arr


def check_initial_state(
    initial: Any, num_envs: int, n_agents: int, point: bool, body_diameter: float
) -> np.ndarray:
    """Check ``reset(options={"initial_state": ...})`` poses; change nothing.

    Args:
        initial: ``(n, 3)`` ``[x, y, theta]`` [m, m, rad] (``(n, 2)`` for point robots),
            or one per environment ``(num_envs, n, 3)``.
        num_envs: number of environments.
        n_agents: robots per environment.
        point: point robots (no heading).
        body_diameter: [m] bodies closer than this overlap.

    Returns:
        ``(num_envs, n, 3)`` float64 poses (heading 0 for point robots).

    Raises:
        ValueError: not real numbers, wrong shape, non-finite, beyond
            :data:`MAX_LENGTH` (positions) or ``1e6`` rad (headings), or overlapping
            bodies, naming the robots.
    """
    arr = np.asarray(initial) if not isinstance(initial, np.ndarray) else initial
    if arr.dtype.kind == "O" or arr.dtype.kind not in "fiu":
        try:
            arr = np.array(initial, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"initial_state must be real numbers [m, m, rad], got {initial!r}"
            ) from None
    if arr.dtype.kind == "c":
        raise ValueError("initial_state must be real numbers, got complex values")
    arr = arr.astype(np.float64)
    width = 2 if point else 3
    if arr.shape == (n_agents, width):
        arr = np.broadcast_to(arr, (num_envs, n_agents, width))
    if arr.shape != (num_envs, n_agents, width):
        what = "[x, y]" if point else "[x, y, theta]"
        raise ValueError(
            f"initial_state must have shape ({n_agents}, {width}) ({what} per robot) "
            f"or ({num_envs}, {n_agents}, {width}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("initial_state holds NaN or inf; give finite poses")
    if np.abs(arr[..., :2]).max() > MAX_LENGTH:
        raise ValueError(
            f"initial_state positions must lie within +-{MAX_LENGTH:g} m, got "
            f"{np.abs(arr[..., :2]).max():.3g} m"
        )
    if not point and np.abs(arr[..., 2]).max() > 1e6:
        raise ValueError("initial_state headings must be within +-1e6 rad")
    poses = np.zeros((num_envs, n_agents, 3))
    poses[..., :width] = arr
    centres = poses[..., :2]
    gaps = np.linalg.norm(centres[:, :, None] - centres[:, None], axis=-1)
    gaps[:, np.arange(n_agents), np.arange(n_agents)] = np.inf
    if (gaps < body_diameter).any():
        b, i, j = np.argwhere(gaps < body_diameter)[0]
        raise ValueError(
            f"initial_state places robot_{i} and robot_{j} {gaps[b, i, j]:.4g} m apart, "
            f"closer than the body diameter {body_diameter:.4g} m (they overlap); move "
            f"them apart"
        )
    return poses
