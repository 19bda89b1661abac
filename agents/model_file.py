"""The model file's metadata: its schema, and the one place that writes and reads it.

A model is a pair of files written by ``formation-train``: ``<name>.zip`` (the SB3
model) and ``<name>.json`` beside it, the metadata. A model file is data: the metadata
may hold only the fields of :data:`SCHEMA`, each of its type and within its bounds,
and anything else is refused with a :class:`ModelLoadError` that names the field and
the fix. Two kinds of field:

- fields that loading acts on (``algo``, the task it was made for, the network's
  input size, a residual model's bound and base controller, the zip's SHA-256);
- records (training settings, evaluations, timings, versions): JSON of the stated
  type, kept for people and never acted on.

A residual model names its base controller and that controller's parameters. The
name resolves only among installed entry points and combinators, never as
``module:attr``, and every parameter must be one the controller declares, with a
finite value of its type (:func:`formation_env.policy.check_params`); the base is
built through :func:`formation_env.policy.load_named`.

Format versions: 3 adds k-nearest models (``observation``, ``scenarios``, ``tasks``);
2 adds ``task`` and ``sha256``; 1 and 2 are still read.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "ALGOS",
    "FAMILY_KEYS",
    "FORMAT",
    "SCHEMA",
    "ModelLoadError",
    "NoPretrainedModel",
    "check_metadata",
    "knn_obstacle_slots",
    "knn_slots",
    "metadata_path",
    "model_zip",
    "read_metadata",
    "task_record",
    "write_metadata",
]

FORMAT = 3
"""Version of the metadata this package writes (1 to 3 are read)."""

ALGOS = ("ppo", "residual_ppo")
"""Algorithms of a model file."""

FAMILY_KEYS = ("dynamics", "action_type", "dt", "u_max", "d", "ell")
"""What a k-nearest model's ``task`` record holds (it is not tied to a scenario)."""

MAX_METADATA_BYTES = 16 * 2**20
"""Largest metadata file read [bytes] (the shipped ones are below 50 kB)."""

MAX_AGENTS = 10_000
"""Largest team size a model may name."""

MAX_INPUTS = 100_000
"""Largest observation size (``obs_dim``) a model may name."""

MAX_SLOTS = 1_024
"""Most neighbour or obstacle slots of a k-nearest model."""

FIX = (
    "train one with `formation-train --scenario <name> --algo <ppo|residual_ppo>` (it "
    "writes model.zip and model.json into the run folder) or pass "
    "model=<path to such a .zip>"
)
"""How to get a usable model, appended to loading errors."""


class ModelLoadError(ValueError):
    """A model file is missing, corrupt, or does not fit the task."""


class NoPretrainedModel(ModelLoadError, LookupError):
    """No model ships for this scenario.

    A ``LookupError`` too, so the benchmark lists the controller as not available for
    the scenario instead of failed.
    """


def metadata_path(model_path: str | os.PathLike) -> Path:
    """The ``.json`` metadata file that belongs to a model ``.zip``."""
    return Path(model_path).with_suffix(".json")


def model_zip(source: str | os.PathLike) -> Path | None:
    """The model ``.zip`` a path names, with or without its suffix (``None``: none).

    Args:
        source: ``<name>.zip`` (it need not exist) or ``<name>`` where
            ``<name>.zip`` exists.
    """
    path = Path(source)
    if path.suffix == ".zip":
        return path
    candidate = path.with_name(path.name + ".zip")
    return candidate if candidate.is_file() else None


def task_record(task: Any) -> dict[str, Any]:
    """What a model depends on in a task (JSON), compared on loading.

    Args:
        task: a ``TaskInfo``.

    Returns:
        scenario, team size, observation size and layout (``name: [start, stop]``),
        dynamics, action type, ``dt`` [s], ``u_max`` [m/s], ``d`` [m], ``ell`` [m].
    """
    layout = getattr(task, "layout", None)
    slices = getattr(layout, "slices", {}) or {}
    return {
        "scenario": task.scenario,
        "n_agents": int(task.n_agents),
        "obs_dim": int(task.obs_dim),
        "obs_layout": {name: [s.start, s.stop] for name, s in slices.items()},
        "dynamics": task.dynamics,
        "action_type": task.action_type,
        "dt": float(task.dt),
        "u_max": float(task.u_max),
        "d": float(task.d),
        "ell": float(task.ell),
    }


def knn_slots(metadata: dict[str, Any]) -> int | None:
    """The neighbour slots ``K`` of a k-nearest model, ``None`` for a full-layout one."""
    obs = metadata.get("observation")
    if isinstance(obs, dict) and obs.get("kind") == "k_nearest":
        return obs.get("k")
    return None


def knn_obstacle_slots(metadata: dict[str, Any]) -> int:
    """The obstacle slots a k-nearest model reads (0: none, or a full-layout model)."""
    obs = metadata.get("observation")
    if isinstance(obs, dict) and obs.get("kind") == "k_nearest":
        return int(obs.get("obstacles") or 0)
    return 0


# --- the schema: one check per field, each returning why a value is refused --------

Check = Callable[[Any], "str | None"]
"""A field's check: ``None`` for a valid value, else why it is refused."""


def _integer(low: int, high: int) -> Check:
    def check(value: Any) -> str | None:
        if type(value) is not int or not low <= value <= high:
            return f"an integer in [{low}, {high}]"
        return None

    return check


def _real(low: float = 0.0, *, above: bool = False) -> Check:
    """A finite real number ``>= low`` (``> low`` when ``above``); no bool or text."""

    def check(value: Any) -> str | None:
        ok = type(value) in (int, float) and math.isfinite(value)
        if not ok or value < low or (above and value == low):
            return f"a finite number {'>' if above else '>='} {low:g}"
        return None

    return check


def _text(value: Any) -> str | None:
    return None if isinstance(value, str) and len(value) <= 100_000 else "a string"


def _sha256(value: Any) -> str | None:
    ok = isinstance(value, str) and re.fullmatch(r"[0-9a-f]{64}", value)
    return None if ok else "a SHA-256 (64 lowercase hex digits)"


def _one_of(*choices: str) -> Check:
    def check(value: Any) -> str | None:
        ok = isinstance(value, str) and value in choices
        return None if ok else f"one of {list(choices)}"

    return check


def _record(kind: type) -> Check:
    """A record for people: JSON of this type, never acted on."""

    def check(value: Any) -> str | None:
        return None if isinstance(value, kind) else f"a JSON {kind.__name__}"

    return check


def _nullable(check: Check) -> Check:
    def nullable(value: Any) -> str | None:
        if value is None:
            return None
        why = check(value)
        return None if why is None else f"null or {why}"

    return nullable


def _fields(value: Any, checks: dict[str, Check], what: str) -> str | None:
    """A JSON object with no field outside ``checks``, each field valid."""
    if not isinstance(value, dict):
        return f"{what} (a JSON object)"
    unknown = sorted(set(value) - set(checks), key=str)
    if unknown:
        return f"{what} with fields among {sorted(checks)}, not {unknown}"
    for key, item in value.items():
        why = checks[key](item)
        if why is not None:
            return f"{what} whose {key} is {why}, not {item!r}"
    return None


def _strings(value: Any) -> str | None:
    ok = isinstance(value, (list, tuple)) and len(value) <= MAX_SLOTS
    if ok and all(_text(item) is None for item in value):
        return None
    return "a list of scenario names"


def _observation(value: Any) -> str | None:
    what = "{'kind': 'k_nearest', 'k': K, 'obstacles': M}"
    checks = {
        "kind": _one_of("k_nearest"),
        "k": _integer(1, MAX_SLOTS),
        "obstacles": _integer(0, MAX_SLOTS),
    }
    why = _fields(value, checks, what)
    if why is None and not {"kind", "k"} <= set(value):
        return what
    return why


def _layout(value: Any) -> str | None:
    """``obs_layout``: ``{field: [start, stop]}`` within the observation."""
    span = _integer(0, MAX_INPUTS)
    if not isinstance(value, dict):
        return "{field: [start, stop]}"
    for name, pair in value.items():
        ok = isinstance(pair, list) and len(pair) == 2
        if not ok or any(span(i) for i in pair) or pair[0] > pair[1]:
            return f"{{field: [start, stop]}} (field {name!r} has {pair!r})"
    return None


_FAMILY: dict[str, Check] = {
    "dynamics": _text,
    "action_type": _text,
    "dt": _real(above=True),
    "u_max": _real(above=True),
    "d": _real(above=True),
    "ell": _real(),
}
_TASK: dict[str, Check] = {
    "scenario": _nullable(_text),
    "n_agents": _integer(1, MAX_AGENTS),
    "obs_dim": _integer(1, MAX_INPUTS),
    "obs_layout": _layout,
} | _FAMILY


def _task(value: Any) -> str | None:
    return _fields(value, _TASK, "a task record")


def _tasks(value: Any) -> str | None:
    if not isinstance(value, dict) or len(value) > MAX_SLOTS:
        return "{scenario: task family} (a JSON object)"
    for name, family in value.items():
        why = _fields(family, _FAMILY, f"a task family (scenario {name!r})")
        if why is not None:
            return why
    return None


def _params(value: Any) -> str | None:
    scalar = (str, int, float, bool, type(None))
    if isinstance(value, dict) and all(isinstance(v, scalar) for v in value.values()):
        return None
    return "{parameter: JSON number, string, bool or null}"


SCHEMA: dict[str, Check] = {
    # What loading acts on.
    "format": _integer(1, FORMAT),
    "algo": _one_of(*ALGOS),
    "scenario": _nullable(_text),
    "n_agents": _nullable(_integer(1, MAX_AGENTS)),
    "obs_dim": _integer(1, MAX_INPUTS),
    "observation": _nullable(_observation),
    "scenarios": _nullable(_strings),
    "task": _nullable(_task),
    "tasks": _nullable(_tasks),
    "residual_scale": _nullable(_real(above=True)),
    "base": _nullable(_text),
    "base_params": _nullable(_params),
    "sha256": _nullable(_sha256),
    "timesteps": _nullable(_integer(0, 2**62)),
    # Records: provenance, evaluations and timings, never acted on.
    "train_config": _record(dict),
    "command": _nullable(_text),
    "init_from_sha256": _nullable(_sha256),
    "versions": _record(dict),
    "validation": _nullable(_record(dict)),
    "evaluation": _record(dict),
    "evaluation_vector_field": _record(dict),
    "history": _record(list),
    "distill": _record(dict),
    "curriculum": _nullable(_text),
    "total_timesteps": _integer(0, 2**62),
    "train_wall_time_s": _real(),
    "env_steps_per_s": _real(),
    "learn_wall_time_s_this_session": _real(),
    "env_time_s": _real(),
    "env_share": _real(),
    "base_controller_share": _real(),
    "eval_time_s": _real(),
}
"""Every field a model's metadata may hold, with its check (type and bounds)."""


def _residual_fields(metadata: dict[str, Any]) -> str | None:
    """A residual model's bound and base; a plain model has neither."""
    from formation_env.policy import EntryPointError, check_params

    if metadata["algo"] != "residual_ppo":
        extra = metadata.get("base") is not None or metadata.get("base_params")
        if extra or metadata.get("residual_scale") is not None:
            return "is a ppo model with a base or residual_scale (residual_ppo only)"
        return None
    for key in ("residual_scale", "base", "base_params"):
        if metadata.get(key) is None:
            return f"has {key} = None; a residual model needs its bound and base"
    try:
        check_params(metadata["base"], metadata["base_params"])
    except (ValueError, EntryPointError) as error:
        return f"names a base controller that cannot be used: {error}"
    return None


def _layout_fields(metadata: dict[str, Any]) -> str | None:
    """A full-layout model names its team size, a k-nearest one its scenarios."""
    if "obs_dim" not in metadata:
        return "has no obs_dim (the policy's input size)"
    if metadata.get("observation") is not None:
        if metadata.get("scenarios") is None:
            return "has no list of the scenarios it covers ('scenarios')"
    elif metadata.get("n_agents") is None:
        return "has n_agents = None; a full-observation model names its team size"
    return None


def check_metadata(metadata: Any, source: str) -> dict[str, Any]:
    """Refuse metadata outside the schema (see the module docstring).

    Args:
        metadata: the parsed ``.json``.
        source: where it came from, for the message.

    Returns:
        ``metadata``, unchanged.

    Raises:
        ModelLoadError: not an object, a missing ``algo``, a field not in
            :data:`SCHEMA` or one that fails its check, an unusable base controller.
    """

    def bad(why: str) -> ModelLoadError:
        return ModelLoadError(
            f"model metadata {source} {why}; the file is corrupt or not written by "
            f"formation-train; restore it or {FIX}"
        )

    if not isinstance(metadata, dict) or "algo" not in metadata:
        raise bad("is not a formation-train metadata object (no 'algo' key)")
    unknown = sorted(set(metadata) - set(SCHEMA), key=str)
    if unknown:
        raise bad(f"has fields {unknown} that no model file holds")
    for key, value in metadata.items():
        why = SCHEMA[key](value)
        if why is not None:
            raise bad(f"has {key} = {_short(value)}, not {why}")
    why = _layout_fields(metadata) or _residual_fields(metadata)
    if why is not None:
        raise bad(why)
    return metadata


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


def read_metadata(model_path: str | os.PathLike) -> dict[str, Any]:
    """Read and check the metadata beside a model ``.zip``.

    Args:
        model_path: the model's ``.zip``.

    Returns:
        The metadata.

    Raises:
        ModelLoadError: missing, larger than :data:`MAX_METADATA_BYTES`, not JSON, or
            outside the schema, naming the file and the fix.
    """
    meta_file = metadata_path(model_path)
    if not meta_file.is_file():
        raise ModelLoadError(
            f"model {model_path} has no metadata file {meta_file} beside it "
            f"(formation-train writes both); copy the .json that came with the "
            f"model, or {FIX}"
        )
    try:
        if meta_file.stat().st_size > MAX_METADATA_BYTES:
            raise ValueError(f"larger than {MAX_METADATA_BYTES} bytes")
        metadata = json.loads(meta_file.read_bytes())
    except (ValueError, OSError, RecursionError) as error:
        raise ModelLoadError(
            f"cannot read model metadata {meta_file}: {type(error).__name__}: "
            f"{str(error)[:200]}; the file is corrupt or not written by "
            f"formation-train; restore it or {FIX}"
        ) from None
    return check_metadata(metadata, str(meta_file))


def write_metadata(model_path: str | os.PathLike, metadata: dict[str, Any]) -> Path:
    """Check metadata against the schema and write it beside a model, atomically.

    Args:
        model_path: the model's ``.zip`` (the ``.json`` goes beside it).
        metadata: the fields of :data:`SCHEMA`.

    Returns:
        The path of the ``.json``.

    Raises:
        ModelLoadError: the metadata is outside the schema (nothing is written).
    """
    from agents.runstate import atomic_write

    target = metadata_path(model_path)
    check_metadata(metadata, f"for {target}")
    return atomic_write(target, json.dumps(metadata, indent=2) + "\n")
