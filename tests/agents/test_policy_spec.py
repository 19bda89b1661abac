"""One policy description for training and the safe loader (agents.policy_spec)."""

from __future__ import annotations

import ast
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from agents.controller import load_model
from agents.policy_spec import policy_spec
from agents.train import TrainConfig

PRETRAINED = Path(__file__).resolve().parents[2] / "agents" / "pretrained"


def _zip_kwargs(name: str) -> dict:
    with zipfile.ZipFile(PRETRAINED / f"{name}.zip") as archive:
        data = json.loads(archive.read("data"))
    kwargs = data["policy_kwargs"]
    return {
        "extractor": kwargs["features_extractor_class"],
        # SB3 writes these readable copies as JSON or as their repr.
        "kwargs": ast.literal_eval(str(kwargs["features_extractor_kwargs"])),
        "net_arch": ast.literal_eval(str(kwargs["net_arch"])),
    }


@pytest.mark.parametrize(
    "name, cfg, n_agents",
    [
        ("mix_ppo", {"k_neighbours": 6, "obstacle_slots": 4, "features_width": 32}, 0),
        (
            "mix_residual_ppo",
            {
                "algo": "residual_ppo",
                "k_neighbours": 6,
                "obstacle_slots": 4,
                "features_width": 32,
            },
            0,
        ),
        ("triangle_residual_ppo", {"algo": "residual_ppo"}, 3),
        ("pair_ppo", {}, 2),
    ],
)
def test_a_config_and_its_model_file_describe_the_shipped_network(name, cfg, n_agents):
    meta = json.loads((PRETRAINED / f"{name}.json").read_text())
    shipped = _zip_kwargs(name)
    from_cfg = policy_spec(TrainConfig(**cfg), n_agents=n_agents or None)
    width = shipped["kwargs"].get("width")
    from_meta = policy_spec(meta, net_arch=shipped["net_arch"], features_width=width)
    assert from_cfg.extractor_kwargs == shipped["kwargs"] == from_meta.extractor_kwargs
    assert from_cfg.pi == from_meta.pi == tuple(shipped["net_arch"]["pi"])
    assert from_cfg.vf == from_meta.vf == tuple(shipped["net_arch"]["vf"])
    assert from_cfg.input_dim == from_meta.input_dim
    assert from_cfg.extractor_class.__name__ in shipped["extractor"]
    model, _ = load_model(PRETRAINED / f"{name}.zip")
    state = model.policy.state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == from_cfg.shapes()


def test_training_builds_the_spec_network_with_its_log_std():
    from stable_baselines3 import PPO

    from agents.vec_env import FormationVecEnv

    cfg = TrainConfig(k_neighbours=4, features_width=8, net_arch=[16], log_std_init=-1)
    spec = policy_spec(cfg)
    env = FormationVecEnv(2, k_neighbours=4, scenario="triangle")
    model = PPO(
        "MlpPolicy", env, policy_kwargs=spec.policy_kwargs(), n_steps=8, batch_size=48
    )
    state = model.policy.state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == spec.shapes()
    assert torch.allclose(state["log_std"], torch.full((2,), -1.0))
    assert env.observation_space.shape == (spec.input_dim,)
    built = spec.build()
    assert not built.training
    assert np.all(built.log_std.detach().numpy() == 0.0)  # a loaded file sets its own


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"net_arch": [64, 0]}, "net_arch \\[64, 0\\] is not a list of positive"),
        ({"net_arch": "64"}, "net_arch '64'"),
        ({"features_width": 0}, "features width 0"),
    ],
)
def test_a_malformed_network_is_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        policy_spec(TrainConfig(k_neighbours=6), **kwargs)


def test_a_full_observation_network_needs_the_team_size():
    with pytest.raises(ValueError, match="n_agents >= 2, got None"):
        policy_spec(TrainConfig())
    meta = json.loads((PRETRAINED / "pair_ppo.json").read_text())
    with pytest.raises(ValueError, match="pass net_arch"):
        policy_spec(meta)


@pytest.mark.parametrize("name", ["mix_ppo", "mix_residual_ppo"])
def test_a_shipped_general_model_is_its_curriculums_last_stage(name):
    """``formation-train --curriculum NAME`` rebuilds the shipped model's settings.

    Only the teacher's path differs: the shipped copy names the file it was fitted
    to (the model shipped before it, by hash), the curriculum its previous stage.
    """
    import dataclasses

    from agents.curriculum import stage_configs
    from agents.train_config import TrainConfig

    last = dataclasses.asdict(stage_configs(name)[-1])
    meta = json.loads((PRETRAINED / f"{name}.json").read_text())
    assert meta["curriculum"] == name
    shipped = dict(meta["train_config"])
    assert last.pop("distill_from").endswith("model.zip")
    assert shipped.pop("distill_from") == meta["distill"]["teacher"]
    assert len(meta["distill"]["teacher_sha256"]) == 64
    # A setting added after the model was made is not in its record: the curriculum
    # must keep that setting's default, which is what the model was made with.
    defaults = dataclasses.asdict(TrainConfig())
    for key in sorted(set(last) - set(shipped)):
        assert last.pop(key) == defaults[key], key
    assert last == shipped
