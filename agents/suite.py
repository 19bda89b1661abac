"""Multi-scenario training: the mixed env of a run and its evaluation per scenario.

A run with ``scenario="mix"`` trains one k-nearest policy on several scenarios and
team sizes at once (:class:`agents.vec_env.MixedFormationVecEnv`). Its
``scenarios`` entries are ``"name:teams"`` (``teams`` environments of that scenario
in the batch; ``"name"`` alone means :data:`DEFAULT_TEAMS`). Each part's episodes keep
the scenario's length in seconds at the training ``dt``.

Evaluations run every scenario on its own seeds (episode ``k`` of a scenario seeded
``seed + k``, as the benchmark does) and report the mean rates over scenarios, the
worst distance ratio, and each scenario's summary under ``per_scenario``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = [
    "MIX",
    "DEFAULT_TEAMS",
    "parse_scenarios",
    "make_env",
    "evaluate_suite",
    "evaluate_config",
    "scenario_task",
    "training_env",
]

MIX = "mix"
"""The ``scenario`` value of a multi-scenario run."""

DEFAULT_TEAMS = 8
"""Teams of a ``scenarios`` entry given without ``:teams``."""

_DEFAULT_DT = 0.01  # [s] the scenarios' dt, to which their max_cycles refer


def parse_scenarios(entries: list[str]) -> list[tuple[str, int]]:
    """``["triangle:32", "crowd10"]`` -> ``[("triangle", 32), ("crowd10", 8)]``.

    Raises:
        ValueError: an unknown scenario, a bad team count, a repeated name or no entry.
    """
    from formation_env.scenarios import SCENARIOS

    if not entries:
        raise ValueError(
            "scenario 'mix' needs --scenarios NAME[:TEAMS] ... (e.g. triangle:32)"
        )
    out: list[tuple[str, int]] = []
    for entry in entries:
        name, _, teams = str(entry).partition(":")
        if name not in SCENARIOS:
            raise ValueError(
                f"scenarios: unknown scenario {name!r}; known: {sorted(SCENARIOS)}"
            )
        if not teams:
            count = DEFAULT_TEAMS
        elif teams.isdigit() and int(teams) >= 1:
            count = int(teams)
        else:
            raise ValueError(f"scenarios: {entry!r} needs a team count >= 1 after ':'")
        if name in (n for n, _ in out):
            raise ValueError(f"scenarios: {name!r} is listed twice")
        out.append((name, count))
    return out


def scenario_task(name: str) -> Any:
    """The ``TaskInfo`` of a scenario at its defaults (what evaluations run)."""
    import formation_env

    return formation_env.vector_env(1, scenario=name).task


def _part_kwargs(name: str, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Training kwargs of one part: the episode's length in seconds kept at ``dt``."""
    kwargs = dict(env_kwargs)
    if "max_cycles" not in kwargs:
        default = scenario_task(name).max_cycles
        dt = float(kwargs.get("dt", _DEFAULT_DT))
        kwargs["max_cycles"] = max(1, int(round(default * _DEFAULT_DT / dt)))
    return kwargs


def make_env(cfg: Any, base_factory: Callable[[Any], Any] | None) -> Any:
    """The mixed training env of a ``mix`` run.

    Args:
        cfg: the :class:`agents.train_config.TrainConfig`.
        base_factory: ``f(task) -> base controller`` for residual PPO, else ``None``.

    Returns:
        A :class:`~agents.vec_env.MixedFormationVecEnv`.
    """
    from agents.vec_env import FormationVecEnv, MixedFormationVecEnv

    parts = []
    for name, teams in parse_scenarios(cfg.scenarios):
        task = scenario_task(name)
        parts.append(
            FormationVecEnv(
                teams,
                base=base_factory(task) if base_factory else None,
                residual_scale=cfg.residual_scale,
                k_neighbours=cfg.k_neighbours,
                obstacle_slots=cfg.obstacle_slots,
                scenario=name,
                **_part_kwargs(name, cfg.env_kwargs),
            )
        )
    return MixedFormationVecEnv(parts)


def _aggregate(per: dict[str, dict[str, Any]], seed: int) -> dict[str, Any]:
    rows = list(per.values())
    ttf = [r["time_to_formation_s"] for r in rows if r["time_to_formation_s"]]
    out = {
        "episodes": int(sum(r["episodes"] for r in rows)),
        "min_distance_ratio": float(min(r["min_distance_ratio"] for r in rows)),
        "final_error_m": float(np.median([r["final_error_m"] for r in rows])),
        "time_to_formation_s": float(np.median(ttf)) if ttf else None,
    }
    for key in ("success_rate", "collision_rate", "violation_rate", "trapped_rate"):
        out[key] = float(np.mean([r[key] for r in rows]))
    out["worst_success_rate"] = float(min(r["success_rate"] for r in rows))
    out["seeds"] = [seed, seed + rows[0]["episodes"] - 1]
    out["per_scenario"] = per
    return out


def evaluate_suite(
    names: list[str],
    factory: Callable[[Any], Any],
    episodes: int,
    seed: int,
) -> dict[str, Any]:
    """Evaluate a controller factory on each scenario with the scenarios' defaults.

    Args:
        names: scenario names.
        factory: ``f(env) -> controller`` (called per scenario).
        episodes: episodes per scenario.
        seed: episode ``k`` of every scenario is seeded ``seed + k``.

    Returns:
        The mean rates over scenarios, ``worst_success_rate`` and ``per_scenario``.
    """
    from agents.evaluation import evaluate

    per = {}
    for name in names:
        summary = evaluate(factory, episodes, seed, scenario=name)
        summary.pop("seeds", None)
        per[name] = summary
    return _aggregate(per, seed)


def training_env(cfg: Any) -> tuple[Any, Any]:
    """The training env of a run and the residual's base controller (or ``None``).

    Args:
        cfg: the :class:`agents.train_config.TrainConfig`: one scenario's
            :class:`~agents.vec_env.FormationVecEnv` of ``num_teams`` teams with the
            training ``env_kwargs``, or the mixed env of a ``mix`` run; a residual
            ``algo`` adds the ``vector_field`` base of the first scenario.

    Returns:
        ``(env, base)``.
    """
    from agents.vec_env import FormationVecEnv

    factory = cfg.base_factory()
    if cfg.scenario == MIX:
        env = make_env(cfg, factory)
        return env, env.parts[0].base
    base = factory(scenario_task(cfg.scenario)) if factory else None
    env = FormationVecEnv(
        cfg.num_teams,
        base=base,
        residual_scale=cfg.residual_scale,
        k_neighbours=cfg.k_neighbours,
        obstacle_slots=cfg.obstacle_slots,
        scenario=cfg.scenario,
        **cfg.env_kwargs,
    )
    return env, base


def evaluate_config(
    cfg: Any, factory: Callable[[Any], Any], episodes: int, seed: int
) -> dict[str, Any]:
    """Evaluate ``factory(env) -> controller`` on the run's scenario(s).

    Args:
        cfg: the :class:`agents.train_config.TrainConfig` (its ``scenario``, or the
            scenarios of ``mix``); the scenarios' default env settings are used.
        factory: ``f(env) -> controller``.
        episodes: episodes (per scenario).
        seed: episode ``k`` is seeded ``seed + k``.
    """
    from agents.evaluation import evaluate

    if cfg.scenario == MIX:
        return evaluate_suite(cfg.scenario_names, factory, episodes, seed)
    return evaluate(factory, episodes, seed, scenario=cfg.scenario)
