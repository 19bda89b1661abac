"""A TorchRL ``EnvBase`` over the batched core: :func:`formation_env.torchrl_env`.

Built as VMAS's TorchRL env is, so MARL code written for it (BenchMARL, TorchRL's
multi-agent tutorials) runs unchanged: batch size ``(num_envs,)`` and one agent group,
``"robot"`` (the group TorchRL's ``PettingZooWrapper`` gives the same robots), with

* ``("robot", "observation")`` ``(num_envs, n, obs_dim)`` float32;
* ``("robot", "action")`` ``(num_envs, n, 2)`` in ``[-1, 1]``;
* ``("robot", "reward")`` ``(num_envs, n, 1)``;
* ``("robot", "info", key)`` ``(num_envs, n)`` float32 for every key of a robot's
  ``parallel_env`` info (the flat convention of :mod:`formation_env.envs.infos`: the
  instant's metrics, the robot's own, and ``formation_episode_*``);
* ``"done"``, ``"terminated"``, ``"truncated"`` ``(num_envs, 1)``: the team's.

The env does not reset by itself: TorchRL resets finished environments through a
``"_reset"`` mask (``rollout``, collectors), which resets only those (environment
``b`` of ``set_seed(s)`` then ``reset()`` follows ``parallel_env`` reset with ``s + b``).
torch, tensordict and torchrl are imported only here (``pip install
"formation-env[torchrl]"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.actions import N_DISCRETE
from formation_env.autoreset import AutoresetMode
from formation_env.envs.infos import batched_episode, episode_info_keys
from formation_env.envs.vector import FormationVectorEnv
from formation_env.schema import AGENT_INFO_KEYS, STEP_INFO_KEYS

__all__ = ["torchrl_env"]

GROUP = "robot"
"""The one agent group (TorchRL's default name for agents ``robot_<i>``)."""
INFO_KEYS = STEP_INFO_KEYS + AGENT_INFO_KEYS + episode_info_keys()
"""The keys under ``("robot", "info")`` with the built-in metrics only; an env's own
``info_keys`` add the metrics registered when it was made."""


def _imports() -> tuple[Any, Any, Any]:
    try:
        import tensordict
        import torch
        import torchrl.data
        import torchrl.envs
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError(
            'formation_env.torchrl_env needs torchrl: pip install "formation-env[torchrl]"'
        ) from error
    return torch, tensordict, torchrl


def torchrl_env(num_envs: int, device: str = "cpu", **kwargs: Any):
    """Create a TorchRL ``EnvBase`` of ``num_envs`` teams over the batched core.

    Args:
        num_envs: batch size ``B``.
        device: torch device of the returned tensors. The physics always runs on
            the CPU (the compiled numba core): ``device="cuda"`` moves each step's
            tensors to the GPU and back, it does not simulate there.
        **kwargs: environment keyword arguments, as :func:`formation_env.parallel_env`
            takes them (for example ``scenario="triangle"``).

    Returns:
        a ``torchrl.envs.EnvBase`` with batch size ``(num_envs,)`` (see the module
        docstring for its specs).

    Raises:
        ImportError: torchrl is not installed.
        TypeError: an unknown keyword.
        ValueError: a bad value.

    Example:
        >>> import formation_env
        >>> env = formation_env.torchrl_env(4, scenario="pair", max_cycles=10)
        >>> env.rollout(20, break_when_any_done=False)["next", "robot", "reward"].shape
        torch.Size([4, 20, 2, 1])
    """
    _imports()
    return _env_class()(num_envs, device=device, **kwargs)


_CLASS: Any = None


def _env_class() -> type:
    """The env class, defined on first use so that torchrl loads only when asked."""
    global _CLASS
    if _CLASS is None:
        _CLASS = _define()
    return _CLASS


_LIB: dict[str, Any] = {}
"""torch, TensorDict and the spec classes, filled on first use by :func:`_define`."""


def _define() -> type:
    """Import torchrl and build the env class from :class:`_FormationTorchRL`."""
    torch, tensordict, torchrl = _imports()
    from torchrl.data import Bounded, Categorical, Composite, Unbounded

    _LIB.update(
        torch=torch,
        TensorDict=tensordict.TensorDict,
        Bounded=Bounded,
        Categorical=Categorical,
        Composite=Composite,
        Unbounded=Unbounded,
    )
    return type(
        "FormationTorchRLEnv",
        (_FormationTorchRL, torchrl.envs.EnvBase),
        {"__module__": __name__, "__doc__": _FormationTorchRL.__doc__},
    )


class _FormationTorchRL:
    """``num_envs`` formation-control teams as a TorchRL env (grouped specs).

    The methods of the env class; :func:`_define` combines them with TorchRL's
    ``EnvBase`` once torchrl is imported.
    """

    def __init__(self, num_envs: int, device: str = "cpu", **kwargs: Any) -> None:
        torch = _LIB["torch"]
        # TorchRL resets finished environments itself, through a "_reset" mask.
        self.core = FormationVectorEnv(
            num_envs, autoreset=AutoresetMode.DISABLED, **kwargs
        )
        super().__init__(
            device=device,
            batch_size=torch.Size([self.core.num_envs]),
            allow_done_after_reset=False,
        )
        core = self.core
        self.agent_names = list(core.task.agents)
        self.group_map = {GROUP: self.agent_names}
        self._seed: int | None = None
        self._started = False
        self.info_keys = core.info_keys + AGENT_INFO_KEYS + episode_info_keys()
        """The keys under ``("robot", "info")``: those of a robot's ``parallel_env``
        info (registered metrics included)."""
        self._term = np.zeros(core.num_envs, dtype=bool)
        self._trunc = np.zeros(core.num_envs, dtype=bool)
        self._make_specs()

    @property
    def n_agents(self) -> int:
        """Robots per team (TorchRL's multi-agent tutorials read ``env.n_agents``)."""
        return self.core.n_agents

    @property
    def task(self) -> Any:
        """The :class:`~formation_env.task.TaskInfo` (what controllers are built from)."""
        return self.core.task

    def _make_specs(self) -> None:
        lib = _LIB
        Composite, Unbounded = lib["Composite"], lib["Unbounded"]
        B, n, obs_dim = self.core.num_envs, self.core.n_agents, self.core.obs_dim
        dev = self.device

        def group(**leaves: Any) -> Any:
            return Composite({GROUP: Composite(leaves, shape=(B, n))}, shape=(B,))

        info = Composite(
            {key: Unbounded(shape=(B, n), device=dev) for key in self.info_keys},
            shape=(B, n),
        )
        self.observation_spec = group(
            observation=Unbounded(shape=(B, n, obs_dim), device=dev), info=info
        )
        if self.core.task.continuous_actions:
            action = lib["Bounded"](-1.0, 1.0, shape=(B, n, 2), device=dev)
        else:  # an index per robot, as VMAS's categorical actions
            action = lib["Categorical"](
                N_DISCRETE, shape=(B, n), dtype=lib["torch"].int64, device=dev
            )
        self.action_spec = group(action=action)
        self.reward_spec = group(reward=Unbounded(shape=(B, n, 1), device=dev))
        flag = {"shape": (B, 1), "dtype": lib["torch"].bool, "device": dev}
        self.done_spec = Composite(
            {
                key: lib["Categorical"](2, **flag)
                for key in ("done", "terminated", "truncated")
            },
            shape=(B,),
        )

    def _set_seed(self, seed: int | None) -> None:
        # Consumed by the next full reset: environment b gets seed + b.
        self._seed = None if seed is None else int(seed)

    def _tensor(self, array: np.ndarray, dtype: Any = None) -> Any:
        # A copy: the core hands out its own arrays and may write into them at the
        # next (partial) reset, while TorchRL keeps tensors in its buffers.
        return _LIB["torch"].tensor(array, dtype=dtype, device=self.device)

    def _group(self, obs: np.ndarray, infos: dict[str, Any]) -> Any:
        B, n = obs.shape[0], obs.shape[1]
        values = dict(infos)
        values.update(batched_episode(infos, B))
        keys = self.info_keys
        stacked = np.empty((len(keys), B, n), dtype=np.float32)
        for k, key in enumerate(keys):
            value = np.asarray(values[key])
            stacked[k] = value if value.ndim == 2 else value[:, None]
        # ``stacked`` is fresh, so no copy: one tensor, unbound into views.
        tensor = _LIB["torch"].from_numpy(stacked).to(self.device)
        info = dict(zip(keys, tensor.unbind(0), strict=True))
        return _LIB["TensorDict"](
            {"observation": self._tensor(obs), "info": info},
            batch_size=(B, n),
            device=self.device,
        )

    def _flags(self) -> dict[str, Any]:
        term = self._tensor(self._term[:, None])
        trunc = self._tensor(self._trunc[:, None])
        return {"done": term | trunc, "terminated": term, "truncated": trunc}

    def _reset(self, tensordict: Any = None, **kwargs: Any) -> Any:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy().astype(bool)
        if mask is not None and self._started and not mask.any():
            # TorchRL's convention: an all-False "_reset" resets nothing.
            obs, infos = self.core.observations, self.core.current_infos()
        elif mask is None or mask.all() or not self._started:
            obs, infos = self.core.reset(seed=self._seed)
            self._seed = None
            self._term[:] = self._trunc[:] = False
            self._started = True
        else:
            obs, infos = self.core.reset(options={"reset_mask": mask})
            self._term[mask] = self._trunc[mask] = False
        return _LIB["TensorDict"](
            {GROUP: self._group(obs, infos), **self._flags()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: Any) -> Any:
        action = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        obs, rewards, term, trunc, infos = self.core.step(action)
        # Frozen (finished, not yet reset) environments keep their last flags.
        running = ~self.core.done | term[:, 0] | trunc[:, 0]
        self._term = np.where(running, term[:, 0], self._term)
        self._trunc = np.where(running, trunc[:, 0], self._trunc)
        group = self._group(obs, infos)
        group.set("reward", self._tensor(rewards[..., None], _LIB["torch"].float32))
        return _LIB["TensorDict"](
            {GROUP: group, **self._flags()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def render(self, env_index: int = 0) -> np.ndarray:
        """An ``(H, W, 3)`` uint8 frame of environment ``env_index``."""
        return self.core.render(env_index=env_index)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Release the renderers."""
        self.core.close()
        super().close(raise_if_closed=raise_if_closed)
