"""The trainer's parts: the algorithm registry, the callbacks, the RLlib config path,
the names kept from before the split, and no import circle in ``agents``."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from agents import algorithms  # noqa: E402
from agents.algorithms import Algorithm, algo_names, build_model, split_algo  # noqa: E402
from agents.suite import training_env  # noqa: E402
from agents.train_config import TrainConfig, make_train_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TRAINER = [
    "train",
    "train_config",
    "train_cli",
    "trainer",
    "train_meta",
    "algorithms",
    "callbacks",
    "resume",
    "surgery",
    "curriculum",
    "distill",
    "suite",
    "evaluation",
    "rllib",
]


def _a2c(cfg):
    return {"learning_rate": cfg.learning_rate, "n_steps": 8, "gamma": cfg.gamma}


def _tiny(tmp_path, algo):
    return make_train_config(
        "pair", algo, num_teams=2, out=str(tmp_path), tensorboard=False, verbose=0
    )


def test_algo_names_are_each_algorithm_plain_and_residual():
    assert algo_names() == ["ppo", "residual_ppo"]
    assert split_algo("ppo") == ("ppo", False)
    assert split_algo("residual_ppo") == ("ppo", True)
    cfg = TrainConfig(algo="residual_ppo")
    assert (cfg.algorithm, cfg.residual) == ("ppo", True)


@pytest.mark.parametrize("algo", ["sac", "residual_sac", "residual_", "PPO"])
def test_an_unknown_algo_is_refused_naming_the_known_ones(algo):
    with pytest.raises(ValueError, match="'ppo' or 'residual_ppo'") as error:
        TrainConfig(algo=algo)
    assert repr(algo) in str(error.value)


def test_a_registered_algorithm_trains_plain_and_residual(tmp_path, monkeypatch):
    from stable_baselines3 import A2C

    from agents.residual import BASE_DIM

    monkeypatch.setitem(
        algorithms.ALGORITHMS, "a2c", Algorithm("a2c", "stable_baselines3:A2C", _a2c)
    )
    assert "residual_a2c" in algo_names()
    for algo, extra in (("a2c", 0), ("residual_a2c", BASE_DIM)):
        cfg = _tiny(tmp_path, algo)
        env, base = training_env(cfg)
        model = build_model(cfg, env)
        assert type(model) is A2C and model.n_steps == 8
        assert (base is not None) == cfg.residual and env.extra == extra
        assert model.observation_space.shape == (env.observation_space.shape[0],)
        model.learn(16)  # the residual is the env's: any algorithm steps it
        assert model.num_timesteps >= 16
        env.close()


def test_an_algorithm_of_another_action_space_is_refused(tmp_path, monkeypatch):
    discrete = Algorithm("dqn", "stable_baselines3:DQN", dict, ("Discrete",))
    monkeypatch.setitem(algorithms.ALGORITHMS, "dqn", discrete)
    cfg = _tiny(tmp_path, "dqn")
    env, _ = training_env(cfg)
    with pytest.raises(ValueError, match=r"actions are a Box; pick another --algo"):
        build_model(cfg, env)
    assert not cfg.run_dir.exists()
    env.close()


def test_the_callbacks_are_one_callback_list_of_module_level_classes(tmp_path):
    from stable_baselines3.common.callbacks import CallbackList

    from agents.callbacks import (
        BoundaryCallback,
        TrainingMetricsCallback,
        make_callbacks,
    )

    cfg = _tiny(tmp_path, "ppo")
    env, base = training_env(cfg)
    state = {"next_eval": 5, "next_ckpt": 7, "wall_time_s": 1.0}
    state |= {"env_time_s": 0.0, "base_time_s": 0.0}
    callbacks, boundary = make_callbacks(cfg, env, None, state, base)
    assert isinstance(callbacks, CallbackList)
    kinds = [type(c) for c in callbacks.callbacks]
    assert kinds == [TrainingMetricsCallback, BoundaryCallback]
    assert boundary is callbacks.callbacks[1]
    assert (boundary.next_eval, boundary.next_ckpt) == (5, 7)
    assert boundary.clock.elapsed() >= 1.0 and boundary.write() is None
    env.close()


def test_rllib_takes_the_env_and_settings_of_a_train_config():
    from agents.rllib import env_config, ppo_settings

    cfg = make_train_config("pair", "ppo", env_kwargs={"max_cycles": 50}, seed=3)
    config = env_config(cfg)
    assert config == {"scenario": "pair", "observation": "k_nearest"} | cfg.env_kwargs
    assert config["max_cycles"] == 50 and config["dt"] == 0.05  # the preset's dt
    assert ppo_settings(cfg) == {
        "lr": cfg.learning_rate,
        "gamma": cfg.gamma,
        "num_epochs": cfg.n_epochs,
        "seed": 3,
    }
    knn = make_train_config("pair", "ppo", k_neighbours=1)
    assert env_config(knn)["k_neighbours"] == 1
    with pytest.raises(ValueError, match="one scenario"):
        env_config(make_train_config("mix", "ppo"))


def test_the_names_of_before_the_split_stay_importable():
    from agents import callbacks, surgery, train_config, train_meta

    train = importlib.import_module("agents.train")  # `agents.train` is the function
    assert train.PRESETS is train_config.TRAIN_PRESETS
    assert train.make_config is train_config.make_train_config
    assert train._metadata is train_meta.model_metadata
    assert train._task_fields is train_meta.task_fields
    assert train._load_init_weights is surgery.load_init_weights
    assert train.build_model is build_model
    assert callable(train.main) and callable(train.train)
    assert callbacks.score({"success_rate": 1, "collision_rate": 0.1,
                            "violation_rate": 0.2}) == pytest.approx(0.3)  # fmt: skip


def _imports(path: Path) -> set[str]:
    """Every ``agents`` module ``path`` imports, at any depth (lazy ones too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return {name for name in out if name.startswith("agents.")}


def test_no_import_circle_in_agents():
    files = {f"agents.{p.stem}": p for p in (ROOT / "agents").glob("*.py")}
    graph = {m: _imports(p) & set(files) - {m} for m, p in files.items()}

    def reaches(start: str, goal: str) -> bool:
        seen, todo = set(), [start]
        while todo:
            node = todo.pop()
            if node == goal:
                return True
            if node not in seen:
                seen.add(node)
                todo += graph[node]
        return False

    circles = [(a, b) for a in graph for b in graph[a] if reaches(b, a)]
    assert not circles


def test_the_trainer_modules_stay_small():
    for name in TRAINER:
        path = ROOT / "agents" / f"{name}.py"
        lines = path.read_text().splitlines()
        assert len(lines) <= 600, name
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                assert node.end_lineno - node.lineno + 1 <= 80, (name, node.name)
        importlib.import_module(f"agents.{name}")


def test_a_full_observation_policy_is_refused_where_robots_observe_discs(tmp_path):
    """Its extractor would not read the discs: the error names the k-nearest fix."""
    from agents.train_config import make_train_config
    from agents.trainer import train

    cfg = make_train_config(
        "corridor", "ppo", out=str(tmp_path), total_timesteps=1000, progress_bar=False
    )
    with pytest.raises(ValueError, match="--k-neighbours K --obstacle-slots 4"):
        train(cfg)
    assert not any(tmp_path.iterdir())  # refused before the run folder
