"""The policy network of ``formation-train``: one description for training and loading.

:func:`policy_spec` says which network a model has: the feature extractor of
:mod:`agents.features` and its keyword arguments, the tanh MLP widths of the policy
(``pi``) and value (``vf``) heads, the initial log standard deviation, and the input
size. Training builds its SB3 ``PPO`` from :meth:`PolicySpec.policy_kwargs`; the safe
loader (:mod:`agents.controller`) rebuilds the same network from a model file's
metadata with :meth:`PolicySpec.build`, after comparing the zip's tensors with
:meth:`PolicySpec.shapes`. One description, so the two cannot drift apart.

The spec is data (names and numbers, no classes): it can be compared with what a zip's
readable ``policy_kwargs`` claim before anything is built.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.model_file import knn_obstacle_slots, knn_slots
from agents.residual import BASE_DIM

__all__ = [
    "EXTRACTORS",
    "MAX_LAYERS",
    "MAX_WIDTH",
    "PolicySpec",
    "SafePolicyModel",
    "policy_spec",
    "zip_spec",
]

EXTRACTORS = {"formation": "FormationFeatures", "neighbour_set": "NeighbourSetFeatures"}
"""Extractor kinds and their class names in :mod:`agents.features`."""

ACTION_DIM = 2
"""Policy outputs per robot: the front point's normalised velocity ``(ax, ay)``."""

MAX_WIDTH = 4_096
"""Widest layer (``net_arch`` or features per slot) the safe loader builds."""

MAX_LAYERS = 16
"""Most hidden layers per network the safe loader builds."""


@dataclass(frozen=True)
class PolicySpec:
    """A ``formation-train`` policy network, described (nothing built).

    Attributes:
        extractor: ``"formation"`` (full observation, fixed team size) or
            ``"neighbour_set"`` (k-nearest DeepSets, any team size).
        extractor_kwargs: the extractor's keyword arguments (``n_agents``, ``extra``;
            or ``k``, ``extra``, ``width`` and ``obstacles`` when there are obstacle
            slots), as SB3 stores them in the zip.
        pi: hidden widths of the policy MLP (tanh).
        vf: hidden widths of the value MLP (tanh).
        input_dim: entries per robot the policy reads (observation plus ``extra``).
        log_std_init: initial log standard deviation of the Gaussian
            [log of action units]; only training reads it (a loaded model has its own
            ``log_std`` tensor).
    """

    extractor: str
    extractor_kwargs: dict[str, int]
    pi: tuple[int, ...]
    vf: tuple[int, ...]
    input_dim: int
    log_std_init: float = -0.5

    @property
    def extractor_class(self) -> type:
        """The extractor's class in :mod:`agents.features` (imports torch)."""
        from agents import features

        return getattr(features, EXTRACTORS[self.extractor])

    def spaces(self) -> tuple[Any, Any]:
        """The per-robot observation and action boxes the network is built for."""
        from gymnasium import spaces

        box = spaces.Box(-np.inf, np.inf, (self.input_dim,), np.float32)
        return box, spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    def policy_kwargs(self) -> dict[str, Any]:
        """SB3's ``policy_kwargs`` of this network (``PPO("MlpPolicy", ...)``)."""
        from torch import nn

        return {
            "features_extractor_class": self.extractor_class,
            "features_extractor_kwargs": dict(self.extractor_kwargs),
            "net_arch": {"pi": list(self.pi), "vf": list(self.vf)},
            "activation_fn": nn.Tanh,
            "log_std_init": self.log_std_init,
        }

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor of SB3's ``ActorCriticPolicy`` of this network, by name.

        Builds the extractor alone (small: its widths are the spec's), never the MLPs,
        so a zip's tensors can be checked before a large network is allocated.
        """
        extractor = self.extractor_class(self.spaces()[0], **self.extractor_kwargs)
        shapes = {"log_std": (ACTION_DIM,)}
        for prefix in (
            "features_extractor",
            "pi_features_extractor",
            "vf_features_extractor",
        ):
            for name, tensor in extractor.state_dict().items():
                shapes[f"{prefix}.{name}"] = tuple(tensor.shape)
        features = extractor.features_dim
        for net, widths in (("policy_net", self.pi), ("value_net", self.vf)):
            inputs = features
            for i, width in enumerate(widths):  # Linear, Tanh, Linear, Tanh, ...
                shapes[f"mlp_extractor.{net}.{2 * i}.weight"] = (width, inputs)
                shapes[f"mlp_extractor.{net}.{2 * i}.bias"] = (width,)
                inputs = width
        last_pi = self.pi[-1] if self.pi else features
        last_vf = self.vf[-1] if self.vf else features
        shapes |= {
            "action_net.weight": (ACTION_DIM, last_pi),
            "action_net.bias": (ACTION_DIM,),
        }
        shapes |= {"value_net.weight": (1, last_vf), "value_net.bias": (1,)}
        return shapes

    def build(self, device: str = "cpu") -> Any:
        """A fresh SB3 ``ActorCriticPolicy`` of this network, in eval mode."""
        from stable_baselines3.common.policies import ActorCriticPolicy

        observation_space, action_space = self.spaces()
        kwargs = self.policy_kwargs()
        kwargs.pop("log_std_init")  # a loaded policy's log_std comes from its file
        policy = ActorCriticPolicy(
            observation_space, action_space, lambda _: 0.0, **kwargs
        )
        policy.to(device)
        policy.set_training_mode(False)
        return policy


class SafePolicyModel:
    """The policy of an SB3 PPO zip, rebuilt without unpickling anything.

    Has what acting needs: ``policy`` (an SB3 ``ActorCriticPolicy`` in eval mode),
    ``observation_space``, ``action_space``, ``num_timesteps`` and ``predict``.
    """

    def __init__(self, policy: Any, num_timesteps: int | None) -> None:
        self.policy = policy
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space
        self.num_timesteps = num_timesteps

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` of the policy."""
        return self.policy.predict(observation, state, episode_start, deterministic)


def _widths(net_arch: Any) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``(pi, vf)`` hidden widths of a ``net_arch`` (a list, or ``{"pi", "vf"}``)."""
    if isinstance(net_arch, dict) and set(net_arch) == {"pi", "vf"}:
        pi, vf = net_arch["pi"], net_arch["vf"]
    else:
        pi = vf = net_arch
    for widths in (pi, vf):
        if not isinstance(widths, (list, tuple)) or not all(
            type(w) is int and w >= 1 for w in widths
        ):
            raise ValueError(
                f"net_arch {net_arch!r} is not a list of positive layer widths (or "
                f"{{'pi': [...], 'vf': [...]}}); pass e.g. [64, 64]"
            )
    return tuple(pi), tuple(vf)


def _extractor(
    k: int | None, obstacles: int, n_agents: Any, extra: int, width: Any
) -> tuple[str, dict[str, int], int]:
    """The extractor kind, its kwargs and the observation size it reads."""
    from formation_env.neighbours import knn_layout
    from formation_env.observation import ObsLayout

    if k is None:
        if type(n_agents) is not int or n_agents < 2:
            raise ValueError(
                f"a full-observation policy needs the team size n_agents >= 2, got "
                f"{n_agents!r}; pass policy_spec(cfg, n_agents=env.n_agents)"
            )
        kwargs = {"n_agents": n_agents, "extra": extra}
        return "formation", kwargs, ObsLayout(n_agents).size
    if type(width) is not int or width < 1:
        raise ValueError(
            f"features width {width!r} is not a positive integer; pass "
            f"features_width=64 (the default)"
        )
    kwargs = {"k": int(k), "extra": extra, "width": width}
    kwargs |= {"obstacles": int(obstacles)} if obstacles else {}
    return "neighbour_set", kwargs, knn_layout(int(k), obstacles=int(obstacles)).size


def policy_spec(
    source: Any,
    *,
    n_agents: int | None = None,
    net_arch: Any = None,
    features_width: int | None = None,
) -> PolicySpec:
    """The network of a training config or of a model file's metadata.

    Args:
        source: a training config (``agents.train.TrainConfig``: its ``algo``,
            ``k_neighbours``, ``obstacle_slots``, ``features_width``, ``net_arch`` and
            ``log_std_init``), or a model file's metadata (a dict of
            :mod:`agents.model_file`'s schema: ``algo``, ``observation``,
            ``n_agents`` and ``obs_dim``).
        n_agents: team size ``n`` of a full-observation config's env (metadata names
            its own; a k-nearest network does not depend on it).
        net_arch: hidden widths, overriding the config's; required with metadata,
            which does not hold them (the safe loader passes the zip's readable
            ``policy_kwargs``).
        features_width: features per neighbour slot, overriding the config's;
            required with the metadata of a k-nearest model, as ``net_arch``.

    Returns:
        The :class:`PolicySpec`.

    Raises:
        ValueError: a value is missing or malformed, naming it and the fix.
    """
    if isinstance(source, dict):
        return _from_metadata(source, net_arch, features_width)
    algo = getattr(source, "algo", None)
    if algo not in ("ppo", "residual_ppo"):
        raise ValueError(f"algo must be 'ppo' or 'residual_ppo', got {algo!r}")
    extra = BASE_DIM if algo == "residual_ppo" else 0
    width = source.features_width if features_width is None else features_width
    kind, kwargs, obs_dim = _extractor(
        source.k_neighbours, source.obstacle_slots or 0, n_agents, extra, width
    )
    pi, vf = _widths(source.net_arch if net_arch is None else net_arch)
    return PolicySpec(kind, kwargs, pi, vf, obs_dim + extra, float(source.log_std_init))


def _from_metadata(
    metadata: dict[str, Any], net_arch: Any, features_width: int | None
) -> PolicySpec:
    """:func:`policy_spec` of a model file's metadata (already schema-checked)."""
    if net_arch is None:
        raise ValueError(
            "a model's metadata does not hold its hidden widths; pass net_arch (the "
            "zip's policy_kwargs['net_arch'])"
        )
    extra = BASE_DIM if metadata.get("algo") == "residual_ppo" else 0
    k = knn_slots(metadata)
    kind, kwargs, _ = _extractor(
        k, knn_obstacle_slots(metadata), metadata.get("n_agents"), extra, features_width
    )
    pi, vf = _widths(net_arch)
    # The metadata's obs_dim, not the layout's: a mismatch is the extractor's error.
    return PolicySpec(kind, kwargs, pi, vf, int(metadata["obs_dim"]) + extra)


def _readable(data: dict[str, Any], key: str, field: str) -> str:
    """A readable attribute SB3 writes next to a pickled entry (never unpickled)."""
    entry = data.get(key)
    if not isinstance(entry, dict) or field not in entry:
        raise ValueError(f"the zip's data has no readable {key}.{field}")
    return str(entry[field])


def _bounded(net_arch: Any) -> None:
    """Refuse a ``net_arch`` wider or deeper than the safe loader builds."""
    if isinstance(net_arch, dict) and set(net_arch) == {"pi", "vf"}:
        pi, vf = net_arch["pi"], net_arch["vf"]
    else:
        pi = vf = net_arch
    for widths in (pi, vf):
        ok = isinstance(widths, list) and len(widths) <= MAX_LAYERS
        if not ok or not all(type(w) is int and 1 <= w <= MAX_WIDTH for w in widths):
            raise ValueError(
                f"its net_arch {net_arch!r} is not at most {MAX_LAYERS} layers of 1 to "
                f"{MAX_WIDTH} units; not a formation-train network"
            )


def zip_spec(data: dict[str, Any], metadata: dict[str, Any]) -> PolicySpec:
    """The network an SB3 zip's readable data claim, checked against its metadata.

    Reads only the readable copies SB3 writes beside its pickles (nothing is
    unpickled), bounds every width by :data:`MAX_WIDTH` and :data:`MAX_LAYERS`, and
    compares the extractor with the one :func:`policy_spec` gives for the metadata.

    Args:
        data: the zip's ``data`` member, parsed JSON.
        metadata: the model's metadata (schema-checked).

    Returns:
        The :class:`PolicySpec` of the metadata, with the zip's widths.

    Raises:
        ValueError: a network that is not ``formation-train``'s, too large, or not
            the one the metadata describes.
    """
    kwargs = ast.literal_eval(
        _readable(data, "policy_kwargs", "features_extractor_kwargs")
    )
    net_arch = ast.literal_eval(_readable(data, "policy_kwargs", "net_arch"))
    extractor = _readable(data, "policy_kwargs", "features_extractor_class")
    activation = _readable(data, "policy_kwargs", "activation_fn")
    k = knn_slots(metadata)
    kind = "formation" if k is None else "neighbour_set"
    if EXTRACTORS[kind] not in extractor or "Tanh" not in activation:
        raise ValueError(
            f"network ({extractor}, {activation}) is not formation-train's; load it "
            f"with safe=False only if you trust the file"
        )
    width = kwargs.get("width") if isinstance(kwargs, dict) else None
    if k is not None and (type(width) is not int or not 1 <= width <= MAX_WIDTH):
        raise ValueError(f"its features width {width!r} is not 1 to {MAX_WIDTH}")
    _bounded(net_arch)
    spec = policy_spec(metadata, net_arch=net_arch, features_width=width)
    if kwargs != spec.extractor_kwargs:
        extra = spec.extractor_kwargs["extra"]
        raise ValueError(
            f"its network takes {kwargs}, but the metadata says a {metadata['algo']} "
            f"model for {metadata.get('n_agents')} robots (extra inputs {extra}); the "
            f"metadata does not belong to this model"
        )
    return spec
