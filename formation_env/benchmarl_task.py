"""BenchMARL tasks: every registered scenario as a task of the ``formation_env`` env.

BenchMARL (TorchRL's MARL benchmark: MAPPO, IPPO, MASAC, QMIX, ...) describes an
environment by a ``Task`` enum, one entry per task, whose ``TaskClass`` builds a TorchRL
env and reports its specs. Here:

* :data:`FormationTask` - the enum, one entry per scenario of
  ``formation_env.SCENARIOS`` (``FormationTask.PAIR``, ``FormationTask.TRIANGLE``, ...);
  ``FormationTask.TRIANGLE.get_from_yaml()`` loads the task's YAML shipped in
  ``formation_env/conf/task/formation_env/triangle.yaml``;
* :data:`FormationTaskClass` - its ``TaskClass``: :func:`formation_env.torchrl_env`
  (batched, so BenchMARL does not wrap it in a ``SerialEnv``), continuous or discrete actions,
  group ``"robot"``, the ``("robot", "info")`` entries as BenchMARL's info spec;
* :func:`register_tasks` - adds the tasks to BenchMARL's registry
  (``formation_env/<scenario>``), which its Hydra loader reads;
* :func:`main` - BenchMARL's ``run.py`` with these tasks: ``python -m
  formation_env.benchmarl_task task=formation_env/triangle algorithm=mappo``.

Importing this module loads neither benchmarl nor torch: the two classes are built on
first access (module ``__getattr__``), and the env package is imported only inside
the task's methods (BenchMARL users hit circular imports when a task module imports
its env at import time). Install with ``pip install "formation-env[benchmarl]"``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

__all__ = [
    "ENV_NAME",
    "CONF_DIR",
    "FormationTask",
    "FormationTaskClass",
    "task_config_path",
    "register_tasks",
    "main",
]

ENV_NAME = "formation_env"
"""The environment's name in BenchMARL: tasks are ``formation_env/<scenario>``."""

CONF_DIR = Path(__file__).parent / "conf"
"""The Hydra config folder shipped with the package (``task/formation_env/*.yaml``)."""

_CLASSES: dict[str, Any] = {}
"""``FormationTask`` and ``FormationTaskClass``, filled on first access."""

# Declared, not bound: module ``__getattr__`` builds them on first access.
FormationTask: Any
FormationTaskClass: Any


def __getattr__(name: str) -> Any:
    if name in ("FormationTask", "FormationTaskClass"):
        if not _CLASSES:
            _define()
        return _CLASSES[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _benchmarl() -> Any:
    try:
        import benchmarl.environments as environments
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError(
            'formation_env.benchmarl_task needs benchmarl: pip install "formation-env[benchmarl]"'
        ) from error
    return environments


def task_config_path(scenario: str) -> Path:
    """The YAML config file of a scenario's task (it may not exist).

    Args:
        scenario: a scenario name, for example ``"triangle"``.

    Returns:
        ``formation_env/conf/task/formation_env/<scenario>.yaml`` in the package.
    """
    return CONF_DIR / "task" / ENV_NAME / f"{scenario}.yaml"


def _read_config(path: Path) -> dict[str, Any]:
    import yaml

    with open(path) as file:
        config = yaml.safe_load(file) or {}
    if not isinstance(config, dict):
        raise ValueError(
            f"task config {path} holds a {type(config).__name__}, not a mapping of "
            f"formation_env keyword arguments: write one `key: value` per line"
        )
    config.pop("defaults", None)  # Hydra's schema list, as BenchMARL drops it too
    return config


def _check_config(scenario: str, config: dict[str, Any]) -> None:
    """Refuse a config that ``formation_env`` would refuse, before any env exists."""
    from formation_env.config import make_config

    if "scenario" in config:
        raise ValueError(
            f"task config of {scenario!r} sets scenario={config['scenario']!r}: the "
            f"task's name is its scenario, so remove the key (or pick the task "
            f"formation_env/{config['scenario']})"
        )
    make_config(scenario=scenario, **config)


def _base_env(env: Any) -> Any:
    # BenchMARL hands the task its env inside TransformedEnv layers.
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


class _TaskMethods:
    """The methods of :data:`FormationTaskClass`.

    :func:`_define` combines them with BenchMARL's ``TaskClass`` once benchmarl is
    imported.
    """

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        _check_config(name.lower(), dict(config or {}))
        super().__init__(name=name, config=config)

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Any:
        """A function of no arguments that builds the task's TorchRL env.

        Args:
            num_envs: teams stepped together (the env's batch size).
            continuous_actions: front-point velocities in ``[-1, 1]`` (scaled by
                ``u_max`` [m/s]) when true; else the env's discrete set, an index
                0..8 per robot (``formation_env.actions.DISCRETE_ACTIONS``), for
                QMIX, VDN, IQL and the other discrete-action algorithms.
            seed: seed of the first reset (team ``b`` gets ``seed + b``), or ``None``.
            device: torch device of the env's tensors.

        Raises:
            ValueError: the config is bad (``continuous_actions`` is BenchMARL's to
                choose, not the task config's).
        """
        scenario, config = self.name.lower(), dict(self.config)
        _check_config(scenario, config)
        if "continuous_actions" in config:
            raise ValueError(
                f"task {ENV_NAME}/{scenario}: remove the key 'continuous_actions' from "
                f"the task config; BenchMARL picks the action kind from the algorithm "
                f"(experiment.prefer_continuous_actions)"
            )
        config["continuous_actions"] = bool(continuous_actions)

        def make_env() -> Any:
            from formation_env.envs.torchrl_env import torchrl_env

            env = torchrl_env(num_envs, device=device, scenario=scenario, **config)
            if seed is not None:
                env.set_seed(seed)
            return env

        return make_env

    def supports_continuous_actions(self) -> bool:
        """``True``: actions are continuous front-point velocities."""
        return True

    def supports_discrete_actions(self) -> bool:
        """``True``: the env's discrete set of nine front-point velocities."""
        return True

    def has_render(self, env: Any) -> bool:
        """``False``: no frames for BenchMARL's evaluation videos.

        Those need torchvision's video writer; render with ``formation_env``'s own
        renderer instead.
        """
        return False

    def max_steps(self, env: Any) -> int:
        """The episode length ``max_cycles`` [steps] of the task's env."""
        return int(_base_env(env).core.task.max_cycles)

    def group_map(self, env: Any) -> dict[str, list[str]]:
        """One group, ``"robot"``: ``robot_0 ... robot_{n-1}``."""
        return dict(_base_env(env).group_map)

    def observation_spec(self, env: Any) -> Any:
        """The env's unbatched observation spec, its ``(group, "info")`` removed."""
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            if "info" in spec[group].keys():
                del spec[(group, "info")]
        return spec

    def info_spec(self, env: Any) -> Any:
        """The ``(group, "info")`` entries: a robot's ``parallel_env`` info."""
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            del spec[(group, "observation")]
        return spec

    def state_spec(self, env: Any) -> None:
        """``None``: centralised critics read the robots' observations."""
        return None

    def action_mask_spec(self, env: Any) -> None:
        """``None``: every action is allowed."""
        return None

    def action_spec(self, env: Any) -> Any:
        """The env's unbatched action spec (``("robot", "action")`` in ``[-1, 1]``)."""
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        """``"formation_env"``, the folder of the tasks' YAML configs."""
        return ENV_NAME

    @staticmethod
    def log_info(batch: Any) -> dict[str, float]:
        """Team outcomes of the episodes that ended in a collected batch.

        Returns:
            ``collection/formation/<outcome>`` -> fraction of ended episodes, for
            success, collision, violation and trapped; empty if none ended.
        """
        from formation_env.envs.torchrl_env import GROUP

        done = batch.get(("next", "done")).squeeze(-1)
        if not bool(done.any()):
            return {}
        info = batch.get(("next", GROUP, "info"))
        # Episode fields are the team's, repeated per robot: robot 0 stands for all.
        return {
            f"collection/formation/{outcome}": float(
                info.get(f"formation_episode_{outcome}")[done][:, 0].mean()
            )
            for outcome in ("success", "collision", "violation", "trapped")
        }


class _EnumMethods:
    """The methods of :data:`FormationTask` (an enum of BenchMARL's ``Task``)."""

    @staticmethod
    def associated_class() -> type:
        """:data:`FormationTaskClass`."""
        return _CLASSES["FormationTaskClass"]

    def get_from_yaml(self, path: str | None = None) -> Any:
        """The task with its config loaded from YAML.

        Args:
            path: a YAML file of ``formation_env`` keyword arguments; ``None`` reads
                the one shipped with the package (:func:`task_config_path`), or no
                keyword for a scenario registered without one.

        Returns:
            a :data:`FormationTaskClass` instance.

        Raises:
            FileNotFoundError: ``path`` does not exist.
            ValueError: the config is bad (the message names the key).
        """
        scenario = self.name.lower()
        if path is None:
            default = task_config_path(scenario)
            config = _read_config(default) if default.exists() else {}
        else:
            config = _read_config(Path(path))
        return self.get_task(config=config)


def _define() -> None:
    """Import benchmarl and build the task class and the task enum."""
    environments = _benchmarl()
    from formation_env.scenarios import SCENARIOS

    task_class = type(
        "FormationTaskClass",
        (_TaskMethods, environments.TaskClass),
        {"__module__": __name__, "__doc__": _TaskMethods.__doc__},
    )
    _CLASSES["FormationTaskClass"] = task_class

    class _Base(_EnumMethods, environments.Task):
        pass

    # BenchMARL's Task numbers its members itself, so every value is None.
    members = [(name.upper(), None) for name in SCENARIOS]
    _CLASSES["FormationTask"] = _Base("FormationTask", members, module=__name__)


def register_tasks() -> dict[str, Any]:
    """Add every task to BenchMARL's ``task_config_registry``.

    BenchMARL's Hydra loader finds a task by ``"<env>/<task>"`` in that registry;
    this adds ``formation_env/<scenario>`` for every member of :data:`FormationTask`.
    Calling it again changes nothing.

    Returns:
        the added entries: ``"formation_env/<scenario>"`` -> enum member.
    """
    environments = _benchmarl()
    task_enum = __getattr__("FormationTask")
    entries = {f"{ENV_NAME}/{task.name.lower()}": task for task in task_enum}
    environments.task_config_registry.update(entries)
    return entries


def main(argv: list[str] | None = None) -> None:
    """BenchMARL's Hydra entry point (``benchmarl/run.py``) with these tasks.

    ``python -m formation_env.benchmarl_task task=formation_env/pair algorithm=mappo``
    composes BenchMARL's own ``config.yaml`` (experiment, algorithm, model) with this
    package's task folder on Hydra's search path, then runs the experiment; every
    Hydra override BenchMARL documents works (``experiment.max_n_frames=...``,
    ``task.max_cycles=...``, ``-m`` sweeps).

    Args:
        argv: Hydra overrides; ``None`` reads them from ``sys.argv``.
    """
    import hydra
    from benchmarl.hydra_config import load_experiment_from_hydra
    from hydra.core.hydra_config import HydraConfig

    register_tasks()

    @hydra.main(
        version_base=None, config_path="pkg://benchmarl.conf", config_name="config"
    )
    def run(cfg: Any) -> None:
        task_name = HydraConfig.get().runtime.choices.task
        load_experiment_from_hydra(cfg, task_name=task_name).run()

    overrides = sys.argv[1:] if argv is None else list(argv)
    # Hydra reads sys.argv; the search-path entry makes task=formation_env/... resolve.
    sys.argv = [sys.argv[0], f"hydra.searchpath=[file://{CONF_DIR}]", *overrides]
    run()


if __name__ == "__main__":
    # Run through the package's module, not this __main__ copy, so the registered
    # classes are the ones `import formation_env.benchmarl_task` gives.
    from formation_env.benchmarl_task import main as _main

    _main()
