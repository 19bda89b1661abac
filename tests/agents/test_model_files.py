"""Model files: task checks, checksums, non-finite weights, lying metadata, no pickle."""

from __future__ import annotations

import base64
import builtins
import dataclasses
import io
import json
import pickle
import zipfile

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import model_helpers  # noqa: E402
import torch  # noqa: E402
from model_helpers import edit_meta, rewrite_zip  # noqa: E402

import formation_env  # noqa: E402
from agents.controller import LearnedController, ModelLoadError, load_model  # noqa: E402
from agents.presets import pretrained  # noqa: E402
from agents.runstate import sha256_file  # noqa: E402
from baselines.khatib import KhatibParams  # noqa: E402
from baselines.vector_field import VectorFieldParams  # noqa: E402

torch.set_num_threads(1)


BASE_LAWS = {"vector_field": VectorFieldParams, "khatib": KhatibParams}
"""The parameter classes of the shipped residual models' bases."""

FIELDS_ADDED_LATER = {"degree_normalised": False}
"""Base-law parameters newer than some shipped models, with the default that keeps the
law those models were trained with."""


def copy_model(tmp_path, key=("pair", "ppo"), name="model"):
    return model_helpers.copy_model(tmp_path, key, name)


@pytest.mark.parametrize("key", sorted(pretrained()))
def test_shipped_metadata_records_task_and_checksum(key):
    path = pretrained()[key]
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["sha256"] == sha256_file(path)
    if meta.get("scenarios"):  # a general k-nearest model: a task family
        task = formation_env.vector_env(1, scenario=key[0]).task
        assert (
            key[0] in meta["scenarios"] and meta["observation"]["kind"] == "k_nearest"
        )
        assert (meta["task"]["dt"], meta["task"]["u_max"]) == (task.dt, task.u_max)
        if meta["algo"] == "residual_ppo":
            law = BASE_LAWS[meta["base"]]
            fields = {f.name: f for f in dataclasses.fields(law)}
            assert set(meta["base_params"]) <= set(fields)
            # A field added after the model shipped takes its default, which must
            # leave the trained base law as it was.
            later = set(fields) - set(meta["base_params"])
            assert later <= set(FIELDS_ADDED_LATER), later
            assert all(fields[k].default == FIELDS_ADDED_LATER[k] for k in later)
        return
    task = formation_env.vector_env(1, scenario=meta["scenario"]).task
    record = meta["task"]
    assert (
        record["scenario"] == meta["scenario"] and record["n_agents"] == task.n_agents
    )
    assert (record["dt"], record["u_max"]) == (task.dt, task.u_max)
    assert record["dynamics"] == "unicycle" and record["action_type"] == "front_point"
    if meta["algo"] == "residual_ppo":
        # Every base parameter, so the base is rebuilt exactly (it was {}).
        assert set(meta["base_params"]) >= {"k", "eta", "epsilon", "mu", "eps_n", "d"}


@pytest.mark.parametrize("key", sorted(pretrained()))
def test_every_shipped_model_loads_and_acts(key):
    """On each scenario it is listed for, a shipped model loads and acts in the box."""
    env = formation_env.vector_env(2, scenario=key[0])
    controller = LearnedController(env, pretrained()[key])
    obs, _ = env.reset(seed=0)
    actions = controller.act_batch(obs)
    assert actions.shape == (2, env.n_agents, 2)
    assert np.isfinite(actions).all() and np.abs(actions).max() <= 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(scenario="saddle_trap"), "scenario 'pair' \\(model\\) vs 'saddle_trap'"),
        (dict(scenario="pair", dt=0.02), "dt 0.01 s \\(model\\) vs 0.02 s"),
        (dict(scenario="pair", u_max=0.2), "u_max 0.1 m/s \\(model\\) vs 0.2 m/s"),
        (dict(scenario="pair", d=0.3), "d 0.2 m \\(model\\) vs 0.3 m"),
    ],
)
def test_a_model_of_another_task_is_refused(kwargs, match):
    env = formation_env.vector_env(1, **kwargs)
    path = pretrained()[("pair", "ppo")]
    with pytest.raises(ModelLoadError, match=match + ".*check_task=False"):
        LearnedController(env, path)
    with pytest.warns(RuntimeWarning, match=match):
        LearnedController(env, path, check_task=False)


def test_a_changed_zip_fails_its_checksum(tmp_path):
    path = copy_model(tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    task = formation_env.vector_env(1, scenario="pair").task
    with pytest.raises(
        ModelLoadError, match="does not match the SHA-256 in model.json"
    ):
        LearnedController(task, path)


def test_nan_weights_are_refused(tmp_path):
    path = copy_model(tmp_path)
    with zipfile.ZipFile(path) as archive:
        state = torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    key = next(k for k in state if k.endswith("weight"))
    state[key][0, 0] = float("nan")
    buffer = io.BytesIO()
    torch.save(state, buffer)
    rewrite_zip(path, "policy.pth", buffer.getvalue())
    task = formation_env.vector_env(1, scenario="pair").task
    for safe in (True, False):
        with pytest.raises(ModelLoadError, match=f"NaN or inf weights \\({key}\\)"):
            LearnedController(task, path, safe=safe)


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(algo="dqn"), "algo = 'dqn', not one of"),
        (dict(algo=None), "algo = None, not one of"),
        # A ppo model whose metadata claims residual_ppo (this used to end in
        # "TypeError: argument of type 'NoneType' is not iterable").
        (dict(algo="residual_ppo"), "residual_scale = None"),
        (
            dict(algo="residual_ppo", residual_scale=0.5, base=None),
            "base = None; a residual model needs its bound and base",
        ),
        (
            dict(
                algo="residual_ppo",
                residual_scale=0.5,
                base="vector_field",
                base_params={},
            ),
            "metadata does not belong to this model",
        ),
        (dict(n_agents="2"), "n_agents = '2', not null or an integer in"),
        (dict(task=[1, 2]), "task = \\[1, 2\\], not null or a task record"),
    ],
)
def test_metadata_that_lies_gets_a_clear_error(tmp_path, changes, match):
    path = copy_model(tmp_path)
    edit_meta(path, **changes)
    task = formation_env.vector_env(1, scenario="pair").task
    with pytest.raises(ModelLoadError, match=match):
        LearnedController(task, path)


def test_a_residual_model_claimed_to_be_ppo_is_refused(tmp_path):
    path = copy_model(tmp_path, ("triangle", "residual_ppo"))
    edit_meta(path, algo="ppo")
    task = formation_env.vector_env(1, scenario="triangle").task
    with pytest.raises(ModelLoadError, match="is a ppo model with a base"):
        LearnedController(task, path)
    # Without the base fields, the network itself gives the lie away.
    edit_meta(path, algo="ppo", base=None, base_params=None, residual_scale=None)
    with pytest.raises(ModelLoadError, match="metadata does not belong to this model"):
        LearnedController(task, path)


class _Payload:
    def __reduce__(self):
        return (exec, ("import builtins; builtins._formation_pwned = True",))


def test_safe_loading_never_unpickles(tmp_path):
    path = copy_model(tmp_path)
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    evil = base64.b64encode(pickle.dumps(_Payload())).decode()
    for key in ("policy_class", "observation_space", "lr_schedule", "_last_obs"):
        data[key][":serialized:"] = evil
    rewrite_zip(path, "data", json.dumps(data).encode())
    env = formation_env.vector_env(2, scenario="pair")
    obs, _ = env.reset(seed=0)
    controller = LearnedController(env, path)
    assert not hasattr(builtins, "_formation_pwned")
    reference = LearnedController(env, pretrained()[("pair", "ppo")], safe=False)
    np.testing.assert_array_equal(controller.act_batch(obs), reference.act_batch(obs))
    model, meta = load_model(path)
    assert meta["algo"] == "ppo" and model.num_timesteps == data["num_timesteps"]
