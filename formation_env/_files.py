"""File hashes and JSON values: the one definition the whole tree imports.

``formation_env`` (the benchmark's records and model hashes) and ``agents`` (model
files, checkpoints) both hash files and keep JSON; each fact lives here once. Only
the standard library and numpy are imported.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["sha256_file", "json_safe", "check_json"]


def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, as 64 lowercase hex digits (read in 1 MiB blocks).

    Args:
        path: the file.

    Raises:
        OSError: the file cannot be read.
    """
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON values: what ``json.dumps(..., allow_nan=False)`` takes.

    numpy scalars and arrays become Python numbers and lists, a mapping's keys become
    strings, tuples become lists, a number that is not finite (NaN, inf: "no value",
    e.g. the settling time of an episode that never settled) becomes ``None``, and any
    other object its ``repr`` (a record for people, never read back as that object).

    Args:
        value: any value.

    Returns:
        A value made of ``dict``, ``list``, ``str``, ``int``, ``float``, ``bool`` and
        ``None`` only.
    """
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if value is None or isinstance(value, (int, str)):
        return value
    return repr(value)


def _first_non_finite(value: Any) -> Any:
    """The first NaN or inf inside ``value`` (nested dicts and lists), else ``None``."""
    if isinstance(value, float) and not math.isfinite(value):
        return value
    if isinstance(value, dict):
        items = value.values()
    elif isinstance(value, (list, tuple)):
        items = value
    else:
        return None
    return next((b for v in items if (b := _first_non_finite(v)) is not None), None)


def check_json(what: str, value: Any) -> None:
    """Refuse what a JSON file could not hold exactly (NaN, inf, other objects).

    Unlike :func:`json_safe`, which turns such values into ``None`` or text for a
    record, this is for settings that must be read back as given.

    Args:
        what: what ``value`` is, for the message (plural, e.g. "env keyword
            arguments").
        value: the value to check.

    Raises:
        ValueError: naming the value and the fix.
    """
    culprit = _first_non_finite(value)
    if culprit is not None:
        raise ValueError(
            f"{what} hold {culprit!r}; give finite numbers (JSON has no NaN or inf)"
        )
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{what} must be JSON values, got {value!r} ({error})"
        ) from None
