"""BenchMARL tasks (formation_env.benchmarl_task) against the real BenchMARL.

The experiment tests need the ``benchmarl`` extra (its own torchrl pin, see
docs/benchmarl.md) and are skipped where it is not installed; the YAML and import
checks run everywhere.
"""

import json
import subprocess
import sys

import pytest

import formation_env
from formation_env import benchmarl_task
from formation_env.config import make_config


def test_import_is_light():
    code = (
        "import sys, formation_env.benchmarl_task;"
        "print([m for m in ('torch', 'torchrl', 'benchmarl', 'hydra') if m in sys.modules])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("scenario", formation_env.scenarios.CANONICAL)
def test_every_canonical_scenario_ships_a_valid_yaml(scenario):
    path = benchmarl_task.task_config_path(scenario)
    assert path.is_file()
    config = benchmarl_task._read_config(path)
    assert config["max_cycles"] == formation_env.SCENARIOS[scenario].max_cycles
    make_config(scenario=scenario, **config)


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="FormationTsk"):
        benchmarl_task.FormationTsk  # noqa: B018


# --- against BenchMARL -------------------------------------------------------


@pytest.fixture(scope="module")
def bm():
    pytest.importorskip("benchmarl")
    import torch

    torch.set_num_threads(1)
    return benchmarl_task


def test_every_registered_scenario_is_a_task(bm):
    from benchmarl.environments import task_config_registry

    names = {task.name.lower() for task in bm.FormationTask}
    assert names == set(formation_env.SCENARIOS)
    entries = bm.register_tasks()
    assert set(entries) == {f"formation_env/{name}" for name in names}
    assert task_config_registry["formation_env/triangle"] is bm.FormationTask.TRIANGLE
    task = bm.FormationTask.TRIANGLE.get_from_yaml()
    assert isinstance(task, bm.FormationTaskClass)
    assert task.config == {"max_cycles": 2000}
    assert task.env_name() == "formation_env"


def test_specs_match_the_env_and_pass_torchrl_checks(bm):
    from torchrl.envs.utils import check_env_specs

    task = bm.FormationTask.TRIANGLE.get_task(config={"max_cycles": 20})
    env = task.get_env_fun(3, True, 7, "cpu")()
    check_env_specs(env, seed=7)
    assert task.group_map(env) == {"robot": ["robot_0", "robot_1", "robot_2"]}
    assert task.max_steps(env) == 20
    obs = task.observation_spec(env)
    assert set(obs.keys(True, True)) == {("robot", "observation")}
    assert obs["robot", "observation"].shape == (3, env.core.obs_dim)
    info = task.info_spec(env)
    assert ("robot", "info", "formation_episode_success") in info.keys(True, True)
    assert ("robot", "observation") not in info.keys(True, True)
    assert task.action_spec(env)["robot", "action"].shape == (3, 2)
    assert task.state_spec(env) is None and task.action_mask_spec(env) is None
    assert task.supports_continuous_actions() and task.supports_discrete_actions()
    discrete = task.get_env_fun(3, False, 7, "cpu")()
    check_env_specs(discrete, seed=7)
    assert task.action_spec(discrete)["robot", "action"].shape == (3,)


def test_same_seed_same_rollout(bm):
    import torch

    task = bm.FormationTask.PAIR.get_task(config={"max_cycles": 15})

    def rollout():
        torch.manual_seed(0)
        env = task.get_env_fun(2, True, 3, "cpu")()
        return env.rollout(30, break_when_any_done=False)

    first, second = rollout(), rollout()
    for key in (("next", "robot", "observation"), ("next", "robot", "reward")):
        torch.testing.assert_close(first[key], second[key], rtol=0, atol=0)


def test_log_info_reports_the_ended_episodes(bm):
    task = bm.FormationTask.PAIR.get_task(config={"max_cycles": 10})
    env = task.get_env_fun(3, True, 0, "cpu")()
    assert task.log_info(env.rollout(5, break_when_any_done=False)) == {}
    logged = task.log_info(env.rollout(25, break_when_any_done=False))
    outcomes = ("success", "collision", "violation", "trapped")
    assert set(logged) == {f"collection/formation/{o}" for o in outcomes}
    assert all(0.0 <= value <= 1.0 for value in logged.values())


def test_bad_configs_are_refused_with_the_fix(bm):
    with pytest.raises(TypeError, match="max_cycle"):
        bm.FormationTask.PAIR.get_task(config={"max_cycle": 10})
    with pytest.raises(ValueError, match="remove the key"):
        bm.FormationTask.PAIR.get_task(config={"scenario": "triangle"})
    task = bm.FormationTask.PAIR.get_task(config={"max_cycles": 10, "continuous_actions": False})
    with pytest.raises(ValueError, match="continuous_actions"):
        task.get_env_fun(2, False, 0, "cpu")
    task = bm.FormationTask.PAIR.get_task(config={"max_cycles": 10})
    task.config["d"] = -1.0  # changed after construction: refused before any env
    with pytest.raises(ValueError, match="d"):
        task.get_env_fun(2, True, 0, "cpu")


def test_get_from_yaml_reads_a_given_file(bm, tmp_path):
    path = tmp_path / "pair.yaml"
    path.write_text("max_cycles: 33\nterminate_on_collision: false\n")
    task = bm.FormationTask.PAIR.get_from_yaml(str(path))
    assert task.config == {"max_cycles": 33, "terminate_on_collision": False}
    path.write_text("- not a mapping\n")
    with pytest.raises(ValueError, match="not a mapping"):
        bm.FormationTask.PAIR.get_from_yaml(str(path))


# Tiny on-policy settings: 4 teams x 100 steps per batch, 25-step episodes, two
# iterations, an evaluation after each.
_TINY = {
    "max_n_iters": 2,
    "max_n_frames": None,
    "on_policy_collected_frames_per_batch": 400,
    "on_policy_n_envs_per_worker": 4,
    "on_policy_n_minibatch_iters": 2,
    "on_policy_minibatch_size": 100,
    # QMIX and IQL (the discrete-action algorithms) are off-policy
    "off_policy_collected_frames_per_batch": 400,
    "off_policy_n_envs_per_worker": 4,
    "off_policy_n_optimizer_steps": 2,
    "off_policy_train_batch_size": 64,
    "off_policy_memory_size": 2000,
    "off_policy_init_random_frames": 0,
    "evaluation": True,
    "evaluation_interval": 400,
    "evaluation_episodes": 2,
    "render": False,
    "loggers": [],
    "create_json": True,
    "checkpoint_interval": 0,
    "checkpoint_at_end": False,
}


def _experiment(algorithm: str, save_folder, seed: int = 0):
    from benchmarl.algorithms import IppoConfig, IqlConfig, MappoConfig, QmixConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    config = ExperimentConfig.get_from_yaml()
    for key, value in _TINY.items():
        setattr(config, key, value)
    save_folder.mkdir(parents=True, exist_ok=True)
    config.save_folder = str(save_folder)
    algorithm_config = {"mappo": MappoConfig, "ippo": IppoConfig, "qmix": QmixConfig,
                        "iql": IqlConfig}[algorithm]  # fmt: skip
    task = benchmarl_task.FormationTask.PAIR.get_from_yaml()
    task.config["max_cycles"] = 25
    model = MlpConfig.get_from_yaml()
    model.num_cells = [16]
    return Experiment(
        task=task,
        algorithm_config=algorithm_config.get_from_yaml(),
        model_config=model,
        critic_model_config=model,
        seed=seed,
        config=config,
    )


def _marl_eval_json(folder):
    files = sorted(folder.rglob("*.json"))
    assert len(files) == 1, files
    return json.loads(files[0].read_text())


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["mappo", "ippo", "qmix", "iql"])
def test_tiny_experiment_writes_marl_eval_json(bm, tmp_path, algorithm):
    experiment = _experiment(algorithm, tmp_path)
    experiment.run()
    assert experiment.total_frames == 800
    data = _marl_eval_json(tmp_path)
    run = data["formation_env"]["pair"][algorithm]["seed_0"]
    assert {"step_1", "step_2", "absolute_metrics"} <= set(run)
    for step in ("step_1", "step_2"):
        returns = run[step]["return"]
        # Two evaluation episodes, each a finite return.
        assert len(returns) == 2 and all(abs(r) < 1e9 for r in returns)
    assert [run[step]["step_count"] for step in ("step_1", "step_2")] == [400, 800]
    assert "return" in run["absolute_metrics"]


@pytest.mark.slow
def test_same_seed_same_experiment(bm, tmp_path):
    runs = []
    for folder in ("first", "second"):
        _experiment("ippo", tmp_path / folder, seed=3).run()
        runs.append(_marl_eval_json(tmp_path / folder)["formation_env"]["pair"])
    first, second = (run["ippo"]["seed_3"] for run in runs)
    for step in ("step_1", "step_2"):
        assert first[step]["return"] == second[step]["return"]


@pytest.mark.slow
def test_hydra_command_runs_a_task(bm, tmp_path):
    def hydra_value(value):
        return "null" if value is None else str(value).replace("'", "")

    overrides = [f"experiment.{k}={hydra_value(v)}" for k, v in _TINY.items()]
    command = [
        sys.executable,
        "-m",
        "formation_env.benchmarl_task",
        "task=formation_env/pair",
        "algorithm=ippo",
        "task.max_cycles=25",
        "model.num_cells=[16]",
        "critic_model.num_cells=[16]",
        *overrides,
        f"hydra.run.dir={tmp_path}",
    ]
    subprocess.run(command, check=True, cwd=tmp_path, timeout=600)
    data = _marl_eval_json(tmp_path)
    assert set(data["formation_env"]["pair"]["ippo"]["seed_0"]) >= {"step_1"}
