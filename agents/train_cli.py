"""The command line of ``formation-train`` (``agents.train:main``).

Every option is a field of :class:`agents.train_config.TrainConfig`, its help the
first clause of the field's docstring; unset options take the preset of the scenario
and algo (:data:`agents.train_config.TRAIN_PRESETS`). :func:`options_markdown` and
:func:`presets_markdown` generate the tables of docs/training.md from the same
dataclass.

The parser is argparse's, generated from the dataclass, not tyro's: tyro's usage
line is ``[OPTIONS]`` (the docs check reads every flag from the usage line), its
help is a box per group (not one line per option), every option takes the
dataclass default (an unset option must take the *preset's* value, so a second
parse would be needed), ``--target-kl`` reads ``{None}|FLOAT`` and
``--env-kwargs`` a JSON object needs a custom constructor.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import re
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from agents.curriculum import CURRICULA, run_curriculum, stage_configs
from agents.runstate import sha256_file
from agents.train_config import TRAIN_PRESETS, TrainConfig, make_train_config
from agents.train_meta import export_model
from agents.trainer import RunResult, train

__all__ = ["main", "options_markdown", "presets_markdown"]


def _field_docs() -> dict[str, str]:
    """Attribute docstrings of :class:`TrainConfig` (the CLI's help texts)."""
    try:
        tree = ast.parse(inspect.getsource(TrainConfig))
    except (OSError, TypeError):  # source unavailable (frozen install)
        return {}
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _preset_values() -> dict[str, TrainConfig]:
    """The configuration each preset runs, labelled; the CLI default comes first."""
    default = f"{TrainConfig.scenario} {TrainConfig.algo}"
    out = {default: make_train_config(TrainConfig.scenario, TrainConfig.algo)}
    for scenario, algo in TRAIN_PRESETS:
        out.setdefault(f"{scenario} {algo}", make_train_config(scenario, algo))
    # Any scenario without a preset (its algo only changes `algo`).
    other = next(
        name for name in _scenario_names() if (name, "ppo") not in TRAIN_PRESETS
    )
    out["other scenarios"] = make_train_config(other, "ppo")
    return out


def _scenario_names() -> list[str]:
    from formation_env.scenarios import SCENARIOS

    return list(SCENARIOS)


def _show(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (dict, list)) else repr(value)


_METAVARS = {
    "scenario": "NAME",
    "base": "NAME",
    "scenarios": "NAME[:TEAMS]",
    "distill_from": "SOURCE",
    "out": "DIR",
    "run_name": "NAME",
    "init_from": "ZIP",
}

_SHORT = {
    "scenarios": "mix only: the scenarios as NAME[:TEAMS] entries",
    "total_timesteps": "Training budget [robot-steps] (0: the DAgger fit only)",
    "features_width": "k-nearest: DeepSets features per neighbour slot",
    "distill_from": "DAgger from this teacher first (.zip or name)",
    "distill_rounds": "DAgger rounds after the teacher's own rollouts",
    "obstacle_slots": "k-nearest: obstacle slots the policy reads (0 or 4)",
    "resume": "Continue the run folder's latest checkpoint",
    "init_from": "Start from this model's weights (same scenario, algo)",
    "env_kwargs": "Training env keyword arguments, e.g. '{\"dt\": 0.05}'",
    "log_std_init": "Initial log std of the Gaussian policy [log action units]",
    "residual_scale": "residual_ppo only: residual bound per component [u_max]",
    "base": "residual_ppo only: the base controller by name",
    "base_params": "residual_ppo only: the base's parameters (JSON)",
}
"""One-line summaries where a field's first clause is longer than a help line (the
full text, with units, is the field's docstring in :class:`TrainConfig`)."""

_CLAUSE_END = re.compile(r"(?<!e\.g)\. |; ")


def _summary(name: str, doc: str) -> str:
    """An option's help summary: its doc's first clause, or its entry in _SHORT."""
    if name in _SHORT:
        return _SHORT[name]
    text = doc.replace("``", "")
    for _ in range(2):  # parentheses, nested ones too
        text = re.sub(r"\s*\([^()]*\)", "", text)
    return _CLAUSE_END.split(text)[0].rstrip(".")


def _help_for(name: str, doc: str, runs: dict[str, TrainConfig]) -> str:
    """An option's one-line help: its summary and the default all presets share."""
    values = [getattr(cfg, name) for cfg in runs.values()]
    shown = _show(values[0])
    if any(v != values[0] for v in values) or len(shown) > 16:
        tail = "[per preset]"
    else:
        tail = f"[{shown}]"
    return f"{_summary(name, doc)} {tail}".replace("%", "%%")  # argparse formats %


def _preset_diff(cfg: TrainConfig) -> dict[str, Any]:
    defaults = asdict(TrainConfig())
    return {
        k: v
        for k, v in asdict(cfg).items()
        if k not in ("scenario", "algo") and defaults[k] != v
    }


def presets_markdown() -> str:
    """The presets as a markdown table (docs/training.md, "Options and presets").

    Returns:
        One row per option that some preset sets, one column per preset (the bare
        command's first); a blank cell is ``TrainConfig``'s default, beside it.
    """
    runs = _preset_values()
    diffs = {label: _preset_diff(cfg) for label, cfg in runs.items()}
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    rows = [n for n in names if any(n in d for d in diffs.values())]
    defaults = asdict(TrainConfig())
    head = ["option", "default", *(f"`{label}`" for label in runs)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in rows:
        cells = [f"`--{name.replace('_', '-')}`", f"`{_show(defaults[name])}`"]
        cells += [f"`{_show(d[name])}`" if name in d else "" for d in diffs.values()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def options_markdown() -> str:
    """Every option of ``formation-train`` as a markdown table (docs/training.md).

    Returns:
        One row per :class:`TrainConfig` field: the flag, its full docstring (with
        units) and ``TrainConfig``'s default (the presets' values: :func:`presets_markdown`).
    """
    docs = _field_docs()
    defaults = asdict(TrainConfig())
    lines = ["| option | meaning | default |", "|---|---|---|"]
    for name in (f.name for f in dataclasses.fields(TrainConfig)):
        text = docs.get(name, "").replace("``", "`").replace("|", "\\|")
        flag = f"`--{name.replace('_', '-')}`"
        if isinstance(defaults[name], bool):
            flag += f", `--no-{name.replace('_', '-')}`"
        lines.append(f"| {flag} | {text} | `{_show(defaults[name])}` |")
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    runs = _preset_values()
    parser = argparse.ArgumentParser(
        prog="formation-train",
        description=(
            "Train PPO or residual PPO (parameter sharing over robots) on a "
            "formation_env scenario. Unset options take the preset of the scenario "
            "and algo ([per preset]: the presets differ; their table and each "
            "option's full text with units are in docs/training.md). Budgets and "
            "intervals are in robot-steps."
        ),
        formatter_class=lambda prog: argparse.HelpFormatter(prog, max_help_position=30),
        argument_default=argparse.SUPPRESS,
    )
    docs = _field_docs()
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = _help_for(f.name, docs.get(f.name, ""), runs)
        kind = {int: "N", float: "X"}.get(type(default), "TEXT")
        named = {"help": help_text, "metavar": _METAVARS.get(f.name, kind)}
        if isinstance(default, bool):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, help=help_text
            )
        elif isinstance(default, dict):
            parser.add_argument(flag, type=json.loads, **(named | {"metavar": "JSON"}))
        elif f.name == "scenarios":
            parser.add_argument(flag, type=str, nargs="+", **named)
        elif isinstance(default, list):
            parser.add_argument(flag, type=int, nargs="+", **(named | {"metavar": "N"}))
        elif f.name == "k_neighbours":
            parser.add_argument(flag, type=int, **(named | {"metavar": "K"}))
        elif f.name == "target_kl":
            parser.add_argument(flag, type=float, **(named | {"metavar": "X"}))
        elif f.name in ("run_name", "init_from", "distill_from"):
            parser.add_argument(flag, type=str, **named)
        else:
            parser.add_argument(flag, type=type(default), **named)
    parser.add_argument(
        "--curriculum",
        metavar="NAME",
        help="Run a curriculum's stages (" + ", ".join(_curricula()) + ")",
    )
    parser.add_argument(
        "--export",
        metavar="FOLDER",
        help="Copy the model to FOLDER/<scenario>_<algo>.zip/.json",
    )
    return parser


_CURRICULUM_COMMON = (
    "out",
    "seed",
    "progress_bar",
    "tensorboard",
    "torch_threads",
    "verbose",
)


def _run_from_args(args: dict[str, Any]) -> tuple[TrainConfig, RunResult]:
    """One run, or every stage of ``--curriculum`` (the last stage's result)."""
    curriculum = args.pop("curriculum", None)
    scenario = args.pop("scenario", TrainConfig.scenario)
    algo = args.pop("algo", TrainConfig.algo)
    if curriculum is None:
        cfg = make_train_config(scenario, algo, **args)
        return cfg, train(cfg)
    other = sorted(set(args) - set(_CURRICULUM_COMMON))
    if other:
        raise ValueError(
            f"--curriculum sets every stage's options itself; drop "
            f"{', '.join('--' + o.replace('_', '-') for o in other)} (only "
            f"{', '.join('--' + c.replace('_', '-') for c in _CURRICULUM_COMMON)} "
            f"apply)"
        )
    last = stage_configs(curriculum, **args)[-1]
    return last, run_curriculum(curriculum, **args)


def _curricula() -> list[str]:
    return sorted(CURRICULA)


def _dagger_time(meta: dict) -> str:
    """``", after a DAgger fit of N s"`` for a distilled model, else ``""``."""
    seconds = (meta.get("distill") or {}).get("wall_time_s")
    return "" if seconds is None else f", after a DAgger fit of {seconds:.0f} s"


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point of ``formation-train``."""
    args = vars(_parser().parse_args(argv))
    export = args.pop("export", None)
    try:
        cfg, result = _run_from_args(args)
    except (FileExistsError, FileNotFoundError, ValueError) as error:
        print(f"formation-train: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    meta = result.metadata
    # The comparison row: a residual run's own base, else the paper's field.
    ev, vf = meta["evaluation"], meta["evaluation_vector_field"]
    versus = meta.get("base") or "vector_field"
    print(
        f"{cfg.scenario} {cfg.algo}: success {ev['success_rate']:.1%}, collisions "
        f"{ev['collision_rate']:.1%}, violations {ev['violation_rate']:.1%} on seeds "
        f"{ev['seeds']} ({versus}: {vf['success_rate']:.1%} / "
        f"{vf['collision_rate']:.1%}); trained {meta['total_timesteps']} robot-steps "
        f"in {meta['train_wall_time_s']:.0f} s ({meta['env_steps_per_s']:.0f} "
        f"robot-steps/s) "
        f"(env share {meta['env_share']:.1%}){_dagger_time(meta)}; model "
        f"{result.model_path}"
    )
    if export:
        from agents.model_file import write_metadata

        dest = Path(export)
        dest.mkdir(parents=True, exist_ok=True)
        stem = dest / f"{cfg.scenario}_{cfg.algo}"
        export_model(result.model_path, stem.with_suffix(".zip"))
        # The output folder is a local path; a shipped model should not carry it.
        exported = dict(
            meta,
            train_config=dict(meta["train_config"], out="runs"),
            sha256=sha256_file(stem.with_suffix(".zip")),
        )
        write_metadata(stem.with_suffix(".zip"), exported)
        print(f"exported to {stem.with_suffix('.zip')}")
    return 0
