"""The general (k-nearest) models on any task of their family.

A shipped general model loads by name and on any env its task family covers: a team
size without a scenario, a scenario a user registers, the scale scenarios. It is
refused, with the reason, where it truly cannot act; and the benchmark's learned
columns use it wherever no scenario's own model ships.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from agents.controller import (  # noqa: E402
    ModelLoadError,
    NoPretrainedModel,
    family_problems,
    max_dt,
)
from agents.model_file import read_metadata  # noqa: E402
from agents.presets import (  # noqa: E402
    PRETRAINED_DIR,
    ppo,
    pretrained_path,
    residual_ppo,
    resolve_model,
    shipped,
)
from formation_env.scenarios import SCENARIOS, Scenario  # noqa: E402

GENERAL = {"ppo": "mix_ppo", "residual_ppo": "mix_residual_ppo"}
FACTORIES = {"ppo": ppo, "residual_ppo": residual_ppo}


def _quiet(factory, *args, **kwargs):
    """Build a controller with every warning an error (a fitting model warns not)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return factory(*args, **kwargs)


def _wide_square() -> Scenario:
    """The scenario of docs/extending.md ("A scenario")."""
    return Scenario(
        "wide_square_general",
        "Four robots into a square of side 2 d",
        4,
        shape="polygon",
        d=0.2,
        spacing_factor=2.0,
        max_cycles=1500,
        spawn_radius=0.6,
    )


def _model_name(controller) -> str:
    return resolve_model(controller.params["model"]).stem


@pytest.mark.parametrize("algo", sorted(GENERAL))
def test_a_team_without_a_scenario_gets_the_general_model(algo):
    env = formation_env.parallel_env(n_agents=7)
    controller = _quiet(FACTORIES[algo], env)
    assert _model_name(controller) == GENERAL[algo]
    assert controller.k_neighbours == 6 and controller.algo == algo
    obs, _ = env.reset(seed=3)
    actions = controller.act(obs)
    assert set(actions) == set(env.agents)
    stacked = np.stack(list(actions.values()))
    assert stacked.shape == (7, 2) and np.isfinite(stacked).all()
    assert np.abs(stacked).max() <= 1.0


def test_a_registered_scenario_and_crowd64_get_the_general_model(monkeypatch):
    scenario = _wide_square()
    monkeypatch.setitem(SCENARIOS, scenario.name, scenario)
    for name, n in ((scenario.name, 4), ("crowd64", 64), ("crowd100", 100)):
        env = formation_env.vector_env(2, scenario=name)
        controller = _quiet(residual_ppo, env)
        assert _model_name(controller) == "mix_residual_ppo"
        obs, _ = env.reset(seed=0)
        assert controller.act_batch(obs).shape == (2, n, 2)
        assert pretrained_path(name, "ppo").stem == "mix_ppo"


def test_a_scenarios_own_model_wins_over_the_general_one():
    assert pretrained_path("triangle", "residual_ppo").stem == "triangle_residual_ppo"
    # hexagon's own is a k-nearest model over a base with epsilon = 4.5 (its metadata).
    assert pretrained_path("hexagon", "residual_ppo").stem == "hexagon_residual_ppo"
    hexagon = residual_ppo(formation_env.vector_env(1, scenario="hexagon"))
    assert hexagon.k_neighbours == 6 and hexagon.base.law_params.epsilon == 4.5
    # crowd10's own runs over Khatib's potentials with a wider reach (its metadata).
    assert pretrained_path("crowd10", "residual_ppo").stem == "crowd10_residual_ppo"
    crowd = residual_ppo(formation_env.vector_env(1, scenario="crowd10"))
    assert crowd.base.name == "khatib" and crowd.base.law_params.d == 0.25
    # crowd30's over a narrower, weaker one: live there, but inside d (docs/training.md).
    assert pretrained_path("crowd30", "residual_ppo").stem == "crowd30_residual_ppo"
    crowd = residual_ppo(formation_env.vector_env(1, scenario="crowd30"))
    assert crowd.base.name == "khatib" and crowd.base.law_params.d == 0.22
    assert crowd.base.law_params.eta == 3000.0
    # The scale scenarios have none of their own: the general model.
    assert pretrained_path("crowd100", "residual_ppo").stem == "mix_residual_ppo"
    assert pretrained_path("pair", "ppo").stem == "pair_ppo"
    # No own model for square: the general one, which was trained on it too.
    assert pretrained_path("square", "residual_ppo").stem == "mix_residual_ppo"
    assert pretrained_path(None, "ppo").stem == "mix_ppo"


@pytest.mark.parametrize("name", sorted(shipped()))
def test_every_shipped_model_loads_by_name(name):
    meta = read_metadata(PRETRAINED_DIR / f"{name}.zip")
    scenario = meta["scenario"] if meta["scenario"] != "mix" else "hexagon"
    env = formation_env.vector_env(1, scenario=scenario)
    controller = _quiet(FACTORIES[meta["algo"]], env, model=name)
    assert controller.params["model"] == str(PRETRAINED_DIR / f"{name}.zip")
    # The .zip suffix is accepted too, and a path that exists wins over a name.
    assert resolve_model(f"{name}.zip") == PRETRAINED_DIR / f"{name}.zip"


def test_a_wrong_name_lists_the_shipped_ones_and_a_wrong_algo_names_its_controller():
    env = formation_env.vector_env(1, n_agents=5)
    with pytest.raises(ModelLoadError, match="no shipped model of that name.*mix_ppo"):
        residual_ppo(env, model="mix_residual")
    with pytest.raises(ModelLoadError, match="is a ppo model, not residual_ppo"):
        residual_ppo(env, model="mix_ppo")


@pytest.mark.parametrize(
    "kwargs, reason",
    [
        (dict(dynamics="point"), r"dynamics 'unicycle' \(model\) vs 'point' \(env\)"),
        (dict(d=0.3), r"d 0\.19799 to 0\.2 m \(model\) vs 0\.3 m \(env\)"),
        (
            dict(continuous_actions=False),
            r"actions are discrete \(continuous_actions=False\).*build the env with "
            r"continuous_actions=True",
        ),
        (dict(dt=0.1), r"dt 0\.1 s \(env\) is coarser than the 0\.05 s.*dt <= 0\.05"),
    ],
)
def test_what_the_model_cannot_take_is_refused_with_the_reason(kwargs, reason):
    env = formation_env.vector_env(1, n_agents=5, **kwargs)
    for algo in GENERAL:
        # By default: nothing shipped covers it, which the benchmark shows as
        # "not available" (a LookupError), with the reason.
        with pytest.raises(NoPretrainedModel, match=f"mix_{algo}: .*{reason}") as info:
            FACTORIES[algo](env)
        assert isinstance(info.value, LookupError)
    # Asked for by name: refused the same way; check_task=False overrides it, but
    # nothing makes a policy of continuous actions drive a discrete env.
    with pytest.raises(ModelLoadError, match=reason):
        residual_ppo(env, model="mix_residual_ppo")
    if "continuous_actions" in kwargs:
        with pytest.raises(ModelLoadError, match="cannot act on this env: .*" + reason):
            residual_ppo(env, model="mix_residual_ppo", check_task=False)
        return
    with pytest.warns(RuntimeWarning, match=reason):
        residual_ppo(env, model="mix_residual_ppo", check_task=False)


def test_dt_is_a_bound_not_an_equality():
    meta = read_metadata(PRETRAINED_DIR / "mix_residual_ppo.zip")
    assert meta["train_config"]["env_kwargs"]["dt"] == 0.05 and max_dt(meta) == 0.05
    for dt in (0.005, 0.01, 0.05):
        env = formation_env.vector_env(1, n_agents=3, dt=dt)
        assert family_problems(meta, env.task) == []
        _quiet(residual_ppo, env)
    # A bad training record never widens the bound: the families' dt remains.
    broken = meta | {"train_config": {"env_kwargs": {"dt": "fast"}}}
    assert max_dt(broken) == 0.01


def test_obstacles_need_a_model_that_observes_them():
    env = formation_env.vector_env(
        1, n_agents=5, obstacles=[[1.5, 0.0, 0.1]], goal=[3.0, 0.0]
    )
    meta = read_metadata(PRETRAINED_DIR / "mix_residual_ppo.zip")
    assert family_problems(meta, env.task) == []
    _quiet(residual_ppo, env)
    blind = meta | {"observation": {"kind": "k_nearest", "k": 6, "obstacles": 0}}
    (problem,) = family_problems(blind, env.task)
    assert "1 obstacles, which the model does not observe" in problem
    assert "--obstacle-slots" in problem
    # Without obstacles, the model's obstacle slots are padding: it fits.
    assert family_problems(blind, formation_env.vector_env(1, n_agents=5).task) == []


def test_the_general_model_is_deterministic_on_a_new_team_size():
    def rollout(seed: int) -> np.ndarray:
        env = formation_env.vector_env(2, n_agents=9)
        controller = residual_ppo(env)
        obs, _ = env.reset(seed=seed)
        actions = []
        for _ in range(15):
            action = controller.act_batch(obs)
            actions.append(action)
            obs, *_ = env.step(action)
        return np.stack(actions)

    first = rollout(11)
    np.testing.assert_array_equal(first, rollout(11))
    assert not np.array_equal(first, rollout(12))


def test_the_benchmark_gives_a_learned_row_on_a_registered_scenario(
    tmp_path, monkeypatch
):
    from formation_env.bench.cli import main

    scenario = _wide_square()
    monkeypatch.setitem(SCENARIOS, scenario.name, scenario)
    out = tmp_path / "bench"
    argv = ["--controllers", "residual_ppo", "--scenarios", scenario.name]
    argv += ["--episodes", "1", "--env", "max_cycles=40", "--out", str(out)]
    argv += ["--workers", "1", "--no-plots", "--no-progress"]
    assert main(argv) == 0
    (row,) = json.loads((out / "summary.json").read_text())["rows"]
    assert (row["controller"], row["scenario"]) == ("residual_ppo", scenario.name)
    assert row["status"] == "ok" and row["episodes"] == 1 and row["n_agents"] == 4
    assert row["params"]["model"].endswith("mix_residual_ppo.zip")


# ------------------------------------------------- formation-train --help and its docs
def test_train_help_gives_each_option_one_line(capsys, monkeypatch):
    from agents.train import main

    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    options = text.split("\noptions:\n", 1)[1].splitlines()
    # A line of help text alone follows only an option too long to share its line.
    for before, line in zip(options, options[1:], strict=False):
        if line.startswith(" " * 30):
            assert before.lstrip().startswith("--") and "  " not in before.strip(), line
    assert len(text.splitlines()) < 80
    assert "mix residual_ppo" not in text and "docs/training.md" in text


def test_the_docs_hold_the_generated_options_and_presets_tables():
    from pathlib import Path

    from agents.train import PRESETS, options_markdown, presets_markdown

    page = (Path(__file__).parents[2] / "docs" / "training.md").read_text()
    assert options_markdown() in page and presets_markdown() in page
    presets = presets_markdown()
    for scenario, algo in PRESETS:
        assert f"`{scenario} {algo}`" in presets.splitlines()[0]
    assert "`--total-timesteps` | `2000000` | `6000000` | `1000000`" in presets
